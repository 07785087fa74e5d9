// GVO inputs: plane and quadric fits of each point's neighbourhood at several scales, the
// candidate normals the GVO network scores. Training (export/) and inference both compute them
// with this code, so they cannot drift apart.
#pragma once

#include <cstddef>
#include <cstdint>

#include "nglo_rt/export.h"
#include "nglo_rt/knn.hpp"

namespace nglo {

// The neighbourhood sizes: the k nearest points (the point itself included) for each candidate.
constexpr std::size_t kScaleCount = 6;
constexpr std::size_t kScales[kScaleCount] = {16, 32, 64, 128, 256, 512};
// Two candidates per scale, kScaleCount plain fits then kScaleCount guided ones: the least-variance
// axis of the scale's k nearest points weighted by (1 - (d / r_s)^2)^2 (d: distance from the
// point, r_s: to the k-th neighbour), and for the guided fit also by (g_i . g_j)^4 (g: the
// points' guide normals, NGL's; their signs do not matter), which drops the far side of edges.
// Then a jet per jet scale (a subset of kScales): the weighted least-squares quadric
// z = c0 + c1 x + c2 y + c3 x^2 + c4 x y + c5 y^2 over the plain fit's k nearest points and
// weights, in the frame of that plain fit (z along its axis), whose normal at the point is the
// candidate: a curved surface's normal without the bias a plane takes where the neighbourhood
// is one-sided (scan borders, occlusion holes) and with larger, less noisy neighbourhoods than a
// plane allows.
constexpr std::size_t kJetCount = 4;
constexpr std::size_t kJetScale[kJetCount] = {1, 2, 3, 4};  // into kScales: 32, 64, 128, 256
constexpr std::size_t kCandidateCount = 2 * kScaleCount + kJetCount;
// Per candidate c: log(sqrt(l0) / r_s), log(sqrt(l1) / r_s), log(sqrt(l2) / r_s) (weighted
// covariance eigenvalues, ascending, about the weighted mean), log(r_s / r_0), |mean . a_c| / r_s
// (how far the point lies off its plane), log(1 - |a_c . g_i|) (disagreement with the point's
// guide), log of the fit's weight over the plain fit's at that scale (0 for plain fits), then
// log(1 - |a_c . a_t|) for the other candidates t in candidate order. A jet's first three are
// instead log of its weighted rms residual / r_s, log(|(c3, c4 / sqrt 2, c5)| r_s) (curvature) and
// log |(c1, c2)| (its tilt from the plane), its fifth |c0| / r_s (the point off the quadric), its
// seventh 0. All invariant to rotation, translation and scale.
constexpr std::size_t kOwnFeatures = 7;
constexpr std::size_t kScaleFeatures = kOwnFeatures + kCandidateCount - 1;

// For `count` points (rows: indices into the cloud; nullptr = every point, in order), given the
// unit guide normals of every indexed point (index.size() x 3): the unit axis of each
// candidate (count x kCandidateCount x 3, largest component positive) and the features above
// (count x kCandidateCount x kScaleFeatures). Needs a cloud of at least kScales[last] points.
// Deterministic; independent of num_threads.
NGLO_API void scale_fits(const KnnIndex& index, const std::int64_t* rows, std::size_t count,
                         const float* guides, int num_threads, float* axes, float* features);

// One normal per point from weighted candidate axes (count x S x 3 unit; weights count x S,
// >= 0): the dominant axis of sum_s w_s a_s a_s^T (sign-free, so the axes' signs do not matter),
// by three power steps from the sign-aligned weighted mean, rounded to float; then turned to the
// side of `sides` (count x 3; nullptr: the side of candidate 0) by the test turn_to_sides makes,
// so that blending on the side of s and then turning to that of -s or s gives the same bits as
// blending on the latter. out: count x 3 unit.
NGLO_API void blend_axes(const float* axes, const float* weights, std::size_t count, std::size_t S,
                         const float* sides, float* out);

// Negates, in place, each of `count` vectors (count x 3) whose dot product (in float64) with its
// row of `sides` is negative.
NGLO_API void turn_to_sides(float* normals, const float* sides, std::size_t count);

}  // namespace nglo
