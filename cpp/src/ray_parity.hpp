// Region-wise side check by ray parity: a ray leaving a closed surface along the outward normal
// crosses it an even number of times, along the inward one an odd number. NGL's field is too
// smooth for thin parts (legs, ears), which come out inside-out as whole patches; this finds
// those patches and turns them round, using only the points' occupancy, not the field.
#pragma once

#include <cstddef>
#include <cstdint>

namespace nglo::detail {

struct RayParityInput {
  const float* x;                 // n x 3 points, normalised (bounding-box centre 0, extent 1)
  std::size_t n;
  const std::int32_t* neighbours;  // n x k nearest neighbours of each point, self excluded
  int k;
  double spacing;                 // median distance to the k-th neighbour, normalised units
  double noise;                   // median RMS distance of ~128 neighbours from a point's plane
};

// Splits the cloud into patches of consistently oriented neighbours, casts rays from up to 32
// points of each part both ways along its normal through a voxel occupancy grid, and flips
// the parts whose parity votes say inward (at least 5 votes, 3x as many as outward). Patches
// are cut into blocks of a few cells first, so a wrong part that leaks into a right one is
// voted on apart.
// Rays whose two directions agree in parity (thin parts merged in the grid, holes, open
// surfaces) abstain, so open or ambiguous clouds are left as they are; clouds whose noise
// exceeds the point spacing are not checked at all. Deterministic and
// independent of num_threads. Repeats until a pass turns nothing (at most 3 passes); returns
// how many normals changed side.
std::size_t flip_inward_patches(const RayParityInput& in, float* normals, int num_threads);

}  // namespace nglo::detail
