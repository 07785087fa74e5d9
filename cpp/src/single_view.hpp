// Whether an open cloud is one view of a scene (a range image): seen along one direction it holds
// a single layer of surface, the front one, as each ray of a sensor stops at its first hit.
// Every normal of such a view faces the sensor (a scanner loses hits beyond about 80 degrees of
// incidence), which orients the parts NGL's field gets wrong (thin parts, folds) one by one.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <vector>

#include "nglo_rt/knn.hpp"

namespace nglo::detail {

// Cells of the projection (side kViewCell x the point spacing) holding two layers of surface,
// depths more than kViewGap x the spacing apart with nothing between, as a share of the cells
// holding two or more points. Merged views and closed clouds: 0.2-0.8 (front and back project
// onto the same cells); single range views: at most 0.07 (both layers show only next to
// occluding edges, where the rays leave the projection direction).
constexpr double kViewCell = 2.0;
constexpr double kViewGap = 8.0;
// At most this share of two-layer cells makes an open cloud a single view.
constexpr double kSingleViewLayers = 0.12;

// The median, over up to 4096 evenly spread points, of the mean distance to their 8 nearest.
inline double point_spacing(const KnnIndex& index, int threads) {
  const std::size_t n = index.size(), step = std::max<std::size_t>(1, n / 4096);
  std::vector<std::int64_t> rows;
  for (std::size_t i = 0; i < n; i += step) rows.push_back(std::int64_t(i));
  std::vector<double> mean(rows.size(), 0.0);
  const std::size_t k = std::min<std::size_t>(9, n);
  index.visit_rows(rows.data(), rows.size(), k, threads,
                   [&](std::size_t s, const std::int64_t*, const float* d) {
                     double sum = 0;
                     for (std::size_t j = 1; j < k; ++j) sum += d[j];
                     mean[s] = k > 1 ? sum / double(k - 1) : 0.0;
                   });
  auto mid = mean.begin() + std::ptrdiff_t(mean.size() / 2);
  std::nth_element(mean.begin(), mid, mean.end());
  return *mid;
}

// A point of the index projected along a unit direction: its cell (side `cell`) of the plane
// across the direction, its depth along it, its index.
struct ColumnItem {
  std::int64_t u, v;
  double depth;
  std::size_t i;
};

// The index's points projected along `dir` (unit) onto cells of side `cell`, sorted by cell and
// then by depth; for dir = +z the cells are those of the x and y coordinates.
inline std::vector<ColumnItem> columns(const KnnIndex& index, const double dir[3], double cell) {
  const std::size_t n = index.size();
  // An orthonormal basis (a, b, dir).
  const double* z = dir;
  double a[3] = {0, 0, 0};
  a[std::fabs(z[0]) < 0.9 ? 0 : 1] = 1;
  const double az = a[0] * z[0] + a[1] * z[1] + a[2] * z[2];
  for (int d = 0; d < 3; ++d) a[d] -= az * z[d];
  const double al = std::sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2]);
  for (int d = 0; d < 3; ++d) a[d] /= al;
  const double b[3] = {z[1] * a[2] - z[2] * a[1], z[2] * a[0] - z[0] * a[2],
                       z[0] * a[1] - z[1] * a[0]};
  const double* p = index.centred_points();
  std::vector<ColumnItem> items(n);
  for (std::size_t i = 0; i < n; ++i) {
    const double* q = p + 3 * i;
    const double x = q[0] * a[0] + q[1] * a[1] + q[2] * a[2];
    const double y = q[0] * b[0] + q[1] * b[1] + q[2] * b[2];
    items[i] = {std::int64_t(std::floor(x / cell)), std::int64_t(std::floor(y / cell)),
                q[0] * z[0] + q[1] * z[1] + q[2] * z[2], i};
  }
  std::sort(items.begin(), items.end(), [](const ColumnItem& l, const ColumnItem& r) {
    return l.u != r.u ? l.u < r.u : l.v != r.v ? l.v < r.v : l.depth < r.depth;
  });
  return items;
}

// Calls visit(first, last) for each cell's run of `items` (as columns() sorts them).
template <class Visit>
void for_each_column(const std::vector<ColumnItem>& items, Visit&& visit) {
  for (std::size_t a = 0, n = items.size(); a < n;) {
    std::size_t b = a + 1;
    while (b < n && items[b].u == items[a].u && items[b].v == items[a].v) ++b;
    visit(a, b);
    a = b;
  }
}

// The share of two-layer cells of the index's points projected along `dir` (unit).
inline double two_layer_share(const KnnIndex& index, int threads, const double dir[3]) {
  const double h = point_spacing(index, threads);
  if (!(h > 0) || index.size() < 2) return 1.0;  // no spacing to measure layers by: not a view
  const std::vector<ColumnItem> items = columns(index, dir, kViewCell * h);
  std::size_t filled = 0, layered = 0;
  for_each_column(items, [&](std::size_t a, std::size_t b) {
    bool gap = false;
    for (std::size_t j = a + 1; j < b; ++j)
      gap = gap || items[j].depth - items[j - 1].depth > kViewGap * h;
    filled += b - a >= 2;
    layered += gap;
  });
  return filled ? double(layered) / double(filled) : 1.0;
}

}  // namespace nglo::detail
