// Classical PCA normals: the least-variance axis of each point's k nearest neighbours.
#pragma once

#include <cstddef>
#include <cstdint>

#include "nglo_rt/export.h"
#include "nglo_rt/knn.hpp"

namespace nglo {

// Unit normals (n x 3 float32) of the indexed points from their k nearest neighbours (self
// included). Unoriented: the sign is only made deterministic (the component of largest magnitude
// is positive). Points whose neighbourhood spans no plane (all coincident) get the +z axis.
NGLO_API void pca_normals(const KnnIndex& index, std::size_t k, int num_threads, float* normals);

// PCA normals at the scale that fits best: for each point, of the neighbourhood sizes `ks`
// (ascending, each in [3, n]), the one with the smallest surface variation l0 / (l0 + l1 + l2)
// times 2^(number of larger scales): a smaller scale must be twice as flat per step down to win,
// since small neighbourhoods look flat by chance under noise, large ones lose to curvature and
// edges. Same sign rule as pca_normals. `chosen` (optional, n entries) receives the scale used.
NGLO_API void multiscale_pca_normals(const KnnIndex& index, const std::size_t* ks,
                                     std::size_t n_scales, int num_threads, float* normals,
                                     std::uint8_t* chosen = nullptr);

// One row of multiscale_pca_normals, for callers that already hold point i's neighbours `nb`
// (ascending, at least ks[n_scales - 1] of them; xyz as KnnIndex::centred_points()).
NGLO_API void multiscale_axis(const double* xyz, std::size_t i, const std::int64_t* nb,
                              const std::size_t* ks, std::size_t n_scales, float* normal,
                              std::uint8_t* chosen = nullptr);
NGLO_API void check_scales(const std::size_t* ks, std::size_t n_scales, std::size_t n);

}  // namespace nglo
