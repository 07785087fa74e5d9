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
  const std::int32_t* neighbours;  // n x k nearest neighbours of each point, self excluded (-1:
  int k;                           // none), ascending; the first 8 link patches
  const float* local_spacing;     // n: each point's distance to its 8th neighbour, normalised
  double spacing;                 // their median
  double noise;                   // median RMS distance of ~128 neighbours from a point's plane
  double surface_noise;           // the same over the 16 nearest (no curvature, no thin parts)
};

// Casts a ray from every point both ways along its normal, finding the surfaces it crosses from
// a voxel occupancy grid (sparse points fill a small tangent disk of cells) and the points near
// the ray (so the two sides of a thin part count twice). Then splits the cloud into patches of
// consistently oriented neighbours, cut into blocks of a few cells (so a wrong part that leaks
// into a right one is voted on apart), and turns round the parts whose votes say inward (at
// least 5, 3x as many as outward), until a pass turns nothing (at most 3 passes); last, in up
// to 3 passes, each point whose votes with those of its k neighbours on its side say inward (at
// least 3, 3x as many as outward), on clouds whose surface noise is below 0.45 spacings (not
// scattered).
// Rays whose two directions agree in parity (holes, open surfaces) abstain, and a cloud where
// fewer than 10 % of the rays decide is left as it is; clouds whose noise exceeds the point
// spacing, and which are scattered, are not checked at all. Deterministic and independent of
// num_threads. Returns how many normals changed side.
// What the check saw: whether the cloud is scattered (surface noise at least 0.45 spacings),
// whether the check ran, the share of rays that decided, and whether that share says the cloud
// has an inside (closed).
struct ParityOutcome {
  bool scattered = false;
  bool checked = false;
  double decided = 0;
  bool closed = false;
};
std::size_t flip_inward_patches(const RayParityInput& in, float* normals, int num_threads,
                                ParityOutcome* outcome = nullptr);

}  // namespace nglo::detail
