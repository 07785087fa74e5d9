// Tiled estimation of large clouds: the spatial tiles, their overlap margins and the
// reconciliation of the tiles' sides (the pipeline itself is in estimator.cpp).
#pragma once

#include <cstddef>
#include <cstdint>
#include <vector>

#include "nglo_rt/estimator.hpp"
#include "signed_tree.hpp"

namespace nglo::detail {

// The cloud cut into tiles of at most `tile_points` points each (and more than half of that):
// a kd split at the median of the longest bounding-box axis, recursively, tiles in depth-first
// order (lower half first). Deterministic.
struct TilePlan {
  std::vector<std::uint32_t> order;  // point indices, tile by tile
  std::vector<std::size_t> begin;    // tile t owns order[begin[t] .. begin[t + 1])
  std::vector<double> box;           // per tile: lo x y z, hi x y z of its own points
  std::size_t count() const { return begin.size() - 1; }
  std::size_t size(std::size_t t) const { return begin[t + 1] - begin[t]; }
};

// n points (n x 3 float64, finite), n < 2^32, tile_points >= 1.
TilePlan plan_tiles(const double* points, std::size_t n, std::size_t tile_points);

// The points of other tiles within `margin` (per axis) of tile t's box, in tile order then
// order within each tile; owner[k] is the tile that owns point[k].
void tile_margin(const TilePlan& plan, const double* points, std::size_t t, double margin,
                 std::vector<std::uint32_t>& point, std::vector<std::uint32_t>& owner);

// Summed n_a . n_b over the points that tiles a < b both estimated (one tile's margin, the other's
// own points): positive when the two agree as they are. An ordered map keeps sums deterministic.
using TileAgreement = PairWeights;

// A sign per tile (+1 keep, -1 turn round) from a maximum spanning tree of the tile graph
// weighted by |agreement|, grown from the largest tile of each connected group (ties: lowest
// index), which keeps its side; component[t] receives the group of each tile (0, 1, ... in the
// order they were grown).
std::vector<signed char> reconcile_tiles(const TilePlan& plan, const TileAgreement& agreement,
                                         std::vector<std::uint32_t>& component);

// A seed for each tile's fit (k = 1, 2, ...) and for the whole-cloud sample (k = 0), from the
// call's seed.
std::uint64_t tile_seed(std::uint64_t seed, std::uint64_t k);

// A fixed pseudo-random sample of about `wanted` of n points (each point independently, by a
// hash of its index), ascending.
std::vector<std::uint32_t> sample_points(std::size_t n, std::size_t wanted);

}  // namespace nglo::detail
