// Classical PCA normals: the least-variance axis of each point's k nearest neighbours.
#pragma once

#include <cstddef>

#include "nglo_rt/export.h"
#include "nglo_rt/knn.hpp"

namespace nglo {

// Unit normals (n x 3 float32) of the indexed points from their k nearest neighbours (self
// included). Unoriented: the sign is only made deterministic (the component of largest magnitude
// is positive). Points whose neighbourhood spans no plane (all coincident) get the +z axis.
NGLO_API void pca_normals(const KnnIndex& index, std::size_t k, int num_threads, float* normals);

}  // namespace nglo
