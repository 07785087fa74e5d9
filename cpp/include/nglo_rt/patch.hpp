// GVO inputs: local patches in their PCA frame and candidate vectors around a direction.
// Training (export/) and inference both build patches with this code, so they cannot drift apart.
#pragma once

#include <cstddef>
#include <cstdint>

#include "nglo_rt/export.h"
#include "nglo_rt/knn.hpp"

namespace nglo {

// For each listed point i (`rows`: `count` indices; every point in order when rows == nullptr,
// then count must equal index.size()), the neighbours of ranks `ranks[0..m)` (strictly
// ascending, ranks[0] = 0: i itself; rank r = the (r+1)-th nearest, so 0..m-1 is the plain
// m-nearest patch and sparser ranks further out widen it without more points), as a float32
// patch (count x m x 3): row j = R (p_j - p_i) / r, where r is the distance to the last of
// them and R the patch's PCA frame. R's rows are the principal axes about the patch
// mean, largest variance first; the third (the patch normal) is turned to the side of sides[i]
// (n x 3, indexed by point; optional: else its largest component is made positive), the first
// so that the patch's third moment along it is >= 0, the second completes a right-handed frame.
// `frames` (count x 9, R row-major) and `radii` (count) are optional outputs.
NGLO_API void build_patches(const KnnIndex& index, const std::size_t* ranks, std::size_t m,
                            const std::int64_t* rows,
                            std::size_t count, const float* sides, int num_threads,
                            float* patches, float* frames, float* radii);

// K unit vectors around each of `count` unit directions (count x 3 float32) in a cap of half-angle
// `spread` (radians, in [0, pi]): the direction itself, then a sunflower spiral, angle
// spread * sqrt(j / (K - 1)) from it, turned about it by an offset drawn from (seed, row).
// Deterministic for a given seed. out: count x K x 3 float32.
NGLO_API void cap_candidates(const float* directions, std::size_t count, std::size_t K,
                             double spread, std::uint64_t seed, int num_threads, float* out);

}  // namespace nglo
