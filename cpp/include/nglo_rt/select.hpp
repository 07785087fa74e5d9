// From GVO's outputs to a normal: the score-weighted plane and the solve over candidate angles.
#pragma once

#include <cstddef>

#include "nglo_rt/export.h"

namespace nglo {

// Least-variance axis of each of `count` patches (count x m x 3, patch frame) under weights
// (count x m, >= 0) raised to `power`: the normal of the weighted least-squares plane, unit, on
// the +z side (the patch frame's z faces the coarse normal). out: count x 3.
NGLO_API void weighted_plane_normals(const float* patches, const float* weights, std::size_t count,
                                     std::size_t m, double power, float* out);

// Least-squares unit normal n with v_j . n ~ cos(angle_j) per patch (candidates: count x K x 3,
// unit, in a cap so that v_j . n > 0; angles: count x K, radians, clipped to [0, pi/2]). Cos of
// the angle is linear in n, so a few spread candidates determine it. Degenerate systems fall
// back to the best-scored candidate; the result is on the side of candidate 0. out: count x 3.
NGLO_API void solve_from_angles(const float* candidates, const float* angles, std::size_t count,
                                std::size_t K, float* out);

// The candidate with the smallest predicted angle (the published selection). out: count x 3.
NGLO_API void argmin_candidate(const float* candidates, const float* angles, std::size_t count,
                               std::size_t K, float* out);

}  // namespace nglo
