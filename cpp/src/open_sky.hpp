// Whether the down-facing normals of a cloud are open to the sky. On a closed surface every
// normal that faces down has more of the surface above it: a vertical ray from the point upwards
// starts inside and must leave. Aerial LiDAR of a wood reads as closed to the ray check (rays
// from the ground up meet the crowns, none go down), and NGL's outward side then turns the
// ground to face down, as the bottom of a slab would; but between the trees that ground faces
// down with nothing above it, which no closed surface shows.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <vector>

#include "nglo_rt/knn.hpp"
#include "single_view.hpp"

namespace nglo::detail {

// Columns of side kSkyCell x the point spacing; a point is at the top of its column when no point
// of the column lies more than kSkyTolerance x the spacing above it.
constexpr double kSkyCell = 2.0;
constexpr double kSkyTolerance = 2.0;
constexpr double kSkyDown = 0.5;  // clearly down: n_z below -kSkyDown (within 60 deg of -z)

// The clearly down-facing points (normals n x 3 unit, of the index's points in order) at the
// top of their column of the xy grid, ascending, and how many face clearly down; none when
// under 1 % of the normals do. `spacing`: point_spacing of the index.
struct SkyOpen {
  std::vector<std::size_t> points;
  std::size_t down = 0;
};
inline SkyOpen sky_open_points(const KnnIndex& index, double spacing, const float* normals) {
  const std::size_t n = index.size();
  SkyOpen out;
  for (std::size_t i = 0; i < n; ++i) out.down += normals[3 * i + 2] < -kSkyDown;
  if (n < 2 || 100 * out.down < n || !(spacing > 0)) return out;
  const double up[3] = {0, 0, 1};
  const std::vector<ColumnItem> items = columns(index, up, kSkyCell * spacing);
  for_each_column(items, [&](std::size_t a, std::size_t b) {
    const double top = items[b - 1].depth;  // sorted by depth within the column
    for (std::size_t j = a; j < b; ++j)
      if (normals[3 * items[j].i + 2] < -kSkyDown &&
          items[j].depth >= top - kSkyTolerance * spacing)
        out.points.push_back(items[j].i);
  });
  std::sort(out.points.begin(), out.points.end());
  return out;
}

// The share of the clearly down-facing normals at the top of their column; 0 when under 1 % of
// the normals face clearly down.
inline double sky_share(const KnnIndex& index, int threads, const float* normals) {
  if (index.size() < 2) return 0.0;
  const SkyOpen sky = sky_open_points(index, point_spacing(index, threads), normals);
  return sky.points.empty() ? 0.0 : double(sky.points.size()) / double(sky.down);
}

// Cells of an occupancy grid (side kEnclosureCell x the spacing) for the walls horizontal rays
// cross; a ray starts kEnclosureLift cells above its point (off the floor it stands on).
constexpr double kEnclosureCell = 1.25;
constexpr int kEnclosureLift = 2;
constexpr std::size_t kEnclosureRays = 2048;  // points whose rays are cast, at most

// The share of `points` (indices of the index's points) that lie inside walls: from just above
// each (of up to kEnclosureRays, evenly spread), a ray along +x, -x, +y or -y crosses an odd
// number of occupied runs of the grid. The floor of a room or of a street between facades is
// enclosed; the ground around a building is not (every ray crosses its walls twice, or none).
inline double enclosed_share(const KnnIndex& index, double spacing,
                             const std::vector<std::size_t>& points) {
  if (points.empty() || !(spacing > 0)) return 0.0;
  const double cell = kEnclosureCell * spacing;
  const std::size_t n = index.size();
  const double* p = index.centred_points();
  double lo[3] = {p[0], p[1], p[2]}, hi[3] = {p[0], p[1], p[2]};
  for (std::size_t i = 0; i < n; ++i)
    for (int d = 0; d < 3; ++d) {
      lo[d] = std::min(lo[d], p[3 * i + d]);
      hi[d] = std::max(hi[d], p[3 * i + d]);
    }
  std::int64_t dim[3];
  for (int d = 0; d < 3; ++d) dim[d] = std::int64_t(std::floor((hi[d] - lo[d]) / cell)) + 1;
  auto cell_of = [&](const double* q, int d) {
    return std::int64_t(std::floor((q[d] - lo[d]) / cell));
  };
  auto key = [&](std::int64_t x, std::int64_t y, std::int64_t z) {
    return (x * dim[1] + y) * dim[2] + z;
  };
  std::vector<std::int64_t> occupied(n);
  for (std::size_t i = 0; i < n; ++i)
    occupied[i] = key(cell_of(p + 3 * i, 0), cell_of(p + 3 * i, 1), cell_of(p + 3 * i, 2));
  std::sort(occupied.begin(), occupied.end());
  occupied.erase(std::unique(occupied.begin(), occupied.end()), occupied.end());
  auto filled = [&](std::int64_t x, std::int64_t y, std::int64_t z) {
    return std::binary_search(occupied.begin(), occupied.end(), key(x, y, z));
  };
  const std::size_t step = std::max<std::size_t>(1, points.size() / kEnclosureRays);
  std::size_t cast = 0, enclosed = 0;
  for (std::size_t s = 0; s < points.size(); s += step, ++cast) {
    const double* q = p + 3 * points[s];
    const std::int64_t c[3] = {cell_of(q, 0), cell_of(q, 1),
                               std::min(cell_of(q, 2) + kEnclosureLift, dim[2] - 1)};
    auto odd_runs = [&](int axis, int dir) {  // along x (axis 0) or y (1), either way
      std::int64_t x[3] = {c[0], c[1], c[2]};
      bool inside = filled(x[0], x[1], x[2]);
      int runs = 0;
      for (x[axis] += dir; x[axis] >= 0 && x[axis] < dim[axis]; x[axis] += dir) {
        const bool f = filled(x[0], x[1], x[2]);
        runs += f && !inside;
        inside = f;
      }
      return runs % 2 == 1;
    };
    enclosed += odd_runs(0, 1) || odd_runs(0, -1) || odd_runs(1, 1) || odd_runs(1, -1);
  }
  return double(enclosed) / double(cast);
}

}  // namespace nglo::detail
