// NGL on a prepared index (the pipeline shares one kd-tree between its stages).
#pragma once

#include <functional>
#include <vector>

#include "nglo_rt/knn.hpp"
#include "nglo_rt/ngl.hpp"

namespace nglo::detail {

// ngl_normals on the indexed points (ideally scaled by scaled_to_unit_extent), with the loops
// run on the calling thread's RunScope, if any.
//
// on_axes, if given, is called once the multi-scale PCA axes exist (index.size() x 3 unit: the
// normals' directions unless options.gradient_axis), before the query pool and the Adam steps;
// it returns how many threads the fit goes on with (the pipeline starts GVO's fits beside it).
using AxesReady = std::function<int(const std::vector<float>& axes)>;
NglReport ngl_fit(const KnnIndex& index, const NglOptions& options, int threads, float* normals,
                  const AxesReady* on_axes = nullptr);

}  // namespace nglo::detail
