// One side per connected sheet of an open cloud. NGL's field has no inside on an open surface,
// and its sign can change between parts of one sheet (a scanned ear and the head it grows
// from); the outward vote and the ray check cannot see that.
#pragma once

#include <cstddef>
#include <cstdint>
#include <vector>

#include "nglo_rt/knn.hpp"

namespace nglo::detail {

// Splits the cloud into patches of neighbours (among each point's kSheetLinks nearest) whose
// normals agree (n_i . n_j > 0.5), weighs each pair of touching patches by the summed
// n_i . n_j over the neighbour links between them (positive: they agree as they are), and turns
// patches round along a maximum spanning tree of those weights (by |weight|), from the largest
// patch of each connected part, which keeps its side. Deterministic and independent of
// num_threads. Returns the connected part of every point (0, 1, ... by first point) and counts
// the normals it turned in *turned.
std::vector<std::uint32_t> make_sheets_consistent(const KnnIndex& index, int num_threads,
                                                  float* normals, std::size_t* turned);

constexpr int kSheetLinks = 8;

}  // namespace nglo::detail
