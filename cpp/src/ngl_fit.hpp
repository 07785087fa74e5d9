// NGL on a prepared index (the pipeline shares one kd-tree between its stages).
#pragma once

#include "nglo_rt/knn.hpp"
#include "nglo_rt/ngl.hpp"

namespace nglo::detail {

// ngl_normals on the indexed points (ideally scaled by scaled_to_unit_extent), with the loops
// run on the calling thread's RunScope, if any.
NglReport ngl_fit(const KnnIndex& index, const NglOptions& options, int threads, float* normals);

}  // namespace nglo::detail
