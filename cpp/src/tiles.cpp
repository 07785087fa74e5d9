#include "tiles.hpp"

#include <algorithm>
#include <cmath>
#include <numeric>


namespace nglo::detail {

namespace {

std::uint64_t splitmix64(std::uint64_t x) {
  x += 0x9e3779b97f4a7c15ULL;
  x = (x ^ (x >> 30)) * 0xbf58476d1ce4e5b9ULL;
  x = (x ^ (x >> 27)) * 0x94d049bb133111ebULL;
  return x ^ (x >> 31);
}

void bounds(const double* points, const std::uint32_t* idx, std::size_t m, double* box) {
  for (int d = 0; d < 3; ++d) box[d] = box[3 + d] = points[3 * std::size_t(idx[0]) + d];
  for (std::size_t k = 0; k < m; ++k)
    for (int d = 0; d < 3; ++d) {
      const double v = points[3 * std::size_t(idx[k]) + d];
      box[d] = std::min(box[d], v);
      box[3 + d] = std::max(box[3 + d], v);
    }
}

void split(const double* points, std::uint32_t* idx, std::size_t m, std::size_t base,
           std::size_t limit, TilePlan& plan) {
  if (m <= limit) {
    plan.begin.push_back(base + m);
    return;
  }
  double box[6];
  bounds(points, idx, m, box);
  int axis = 0;
  for (int d = 1; d < 3; ++d)
    if (box[3 + d] - box[d] > box[3 + axis] - box[axis]) axis = d;
  const std::size_t half = m / 2;
  // Ties by index: a strict order, so the split does not depend on the input's arrangement.
  std::nth_element(idx, idx + half, idx + m, [&](std::uint32_t a, std::uint32_t b) {
    const double va = points[3 * std::size_t(a) + axis], vb = points[3 * std::size_t(b) + axis];
    return va < vb || (va == vb && a < b);
  });
  split(points, idx, half, base, limit, plan);
  split(points, idx + half, m - half, base + half, limit, plan);
}

}  // namespace

TilePlan plan_tiles(const double* points, std::size_t n, std::size_t tile_points) {
  TilePlan plan;
  plan.order.resize(n);
  std::iota(plan.order.begin(), plan.order.end(), 0u);
  plan.begin.push_back(0);
  split(points, plan.order.data(), n, 0, std::max<std::size_t>(tile_points, 1), plan);
  plan.box.resize(6 * plan.count());
  for (std::size_t t = 0; t < plan.count(); ++t)
    bounds(points, &plan.order[plan.begin[t]], plan.size(t), &plan.box[6 * t]);
  return plan;
}

void tile_margin(const TilePlan& plan, const double* points, std::size_t t, double margin,
                 std::vector<std::uint32_t>& point, std::vector<std::uint32_t>& owner) {
  point.clear();
  owner.clear();
  double lo[3], hi[3];
  for (int d = 0; d < 3; ++d) {
    lo[d] = plan.box[6 * t + d] - margin;
    hi[d] = plan.box[6 * t + 3 + d] + margin;
  }
  for (std::size_t u = 0; u < plan.count(); ++u) {
    if (u == t) continue;
    const double* b = &plan.box[6 * u];
    bool touches = true;
    for (int d = 0; d < 3; ++d) touches = touches && b[d] <= hi[d] && b[3 + d] >= lo[d];
    if (!touches) continue;
    for (std::size_t k = plan.begin[u]; k < plan.begin[u + 1]; ++k) {
      const std::uint32_t i = plan.order[k];
      const double* p = points + 3 * std::size_t(i);
      bool inside = true;
      for (int d = 0; d < 3; ++d) inside = inside && p[d] >= lo[d] && p[d] <= hi[d];
      if (!inside) continue;
      point.push_back(i);
      owner.push_back(static_cast<std::uint32_t>(u));
    }
  }
}

std::vector<signed char> reconcile_tiles(const TilePlan& plan, const TileAgreement& agreement,
                                         std::vector<std::uint32_t>& component) {
  const std::size_t tiles = plan.count();
  std::vector<std::uint32_t> order(tiles);
  std::iota(order.begin(), order.end(), 0u);
  std::stable_sort(order.begin(), order.end(), [&](std::uint32_t a, std::uint32_t b) {
    return plan.size(a) > plan.size(b);
  });
  return spanning_tree_signs(tiles, agreement, order, /*skip_zero=*/true, &component);
}

std::uint64_t tile_seed(std::uint64_t seed, std::uint64_t k) {
  return k == 0 ? splitmix64(seed ^ 0x5a3b1e7c0d2f4961ULL) : splitmix64(seed + splitmix64(k));
}

std::vector<std::uint32_t> sample_points(std::size_t n, std::size_t wanted) {
  std::vector<std::uint32_t> out;
  if (wanted >= n) {
    out.resize(n);
    std::iota(out.begin(), out.end(), 0u);
    return out;
  }
  const double share = double(wanted) / double(n);
  const auto threshold = static_cast<std::uint64_t>(share * 9007199254740992.0);  // 2^53
  out.reserve(wanted + wanted / 8 + 16);
  for (std::size_t i = 0; i < n; ++i)
    if ((splitmix64(i ^ 0x7f4a7c159e3779b9ULL) >> 11) < threshold)
      out.push_back(static_cast<std::uint32_t>(i));
  return out;
}

}  // namespace nglo::detail
