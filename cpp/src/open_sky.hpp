// Whether the down-facing normals of a cloud are open to the sky. On a closed surface every
// normal that faces down has more of the surface above it: a vertical ray from the point upwards
// starts inside and must leave. Aerial LiDAR of a wood reads as closed to the ray check (rays
// from the ground up meet the crowns, none go down), and NGL's outward side then turns the
// ground to face down, as the bottom of a slab would; but between the trees that ground faces
// down with nothing above it, which no closed surface shows.
#pragma once

#include <cstddef>
#include <vector>

#include "nglo_rt/knn.hpp"
#include "single_view.hpp"

namespace nglo::detail {

// Columns of side kSkyCell x the point spacing; a point is at the top of its column when no point
// of the column lies more than kSkyTolerance x the spacing above it.
constexpr double kSkyCell = 2.0;
constexpr double kSkyTolerance = 2.0;
constexpr double kSkyDown = 0.5;  // clearly down: n_z below -kSkyDown (within 60 deg of -z)

// The share of the clearly down-facing normals (n x 3 unit, of the index's points in order) at
// the top of their column of the xy grid; 0 when under 1 % of the normals face clearly down.
inline double sky_share(const KnnIndex& index, int threads, const float* normals) {
  const std::size_t n = index.size();
  std::size_t down = 0;
  for (std::size_t i = 0; i < n; ++i) down += normals[3 * i + 2] < -kSkyDown;
  if (n < 2 || 100 * down < n) return 0.0;
  const double h = point_spacing(index, threads);
  if (!(h > 0)) return 0.0;
  const double up[3] = {0, 0, 1};
  const std::vector<ColumnItem> items = columns(index, up, kSkyCell * h);
  std::size_t open = 0;
  for_each_column(items, [&](std::size_t a, std::size_t b) {
    const double top = items[b - 1].depth;  // sorted by depth within the column
    for (std::size_t j = a; j < b; ++j)
      open += normals[3 * items[j].i + 2] < -kSkyDown &&
              items[j].depth >= top - kSkyTolerance * h;
  });
  return double(open) / double(down);
}

}  // namespace nglo::detail
