// nglo::Estimator's state, shared by the whole-cloud path (estimator.cpp) and the tiled steps
// (tiled.cpp).
#pragma once

#include <functional>
#include <memory>
#include <mutex>
#include <optional>
#include <vector>

#include "nglo_rt/estimator.hpp"
#include "nglo_rt/gvo.hpp"
#include "nglo_rt/tiled.hpp"
#include "thread_pool.hpp"

namespace nglo {

struct Estimator::Impl {
  EstimatorOptions options;
  int threads = 1;
  std::unique_ptr<GvoRefiner> gvo;
  // One pool serves one call at a time; a concurrent call starts its own for its duration.
  mutable std::mutex pool_mutex;
  std::unique_ptr<detail::ThreadPool> pool;

  // The calling thread's parallel loops run on the pool (or a spare one while another call holds
  // it) and poll `interrupted` while this lives.
  class Scope {
   public:
    Scope(const Impl& impl, const std::function<bool()>& interrupted);

   private:
    std::unique_lock<std::mutex> own_;
    std::unique_ptr<detail::ThreadPool> spare_;
    detail::RunContext context_;
    std::optional<detail::RunScope> scope_;
  };

  // The tiled steps (tiled.cpp), inside a Scope, on checked input.
  TiledPlan plan_tiles(const double* points, std::size_t n, const EstimateOptions& o) const;
  // `scaled`: the tile's rows scaled to unit extent (detail::scaled_to_unit_extent), freed here
  // once indexed.
  TileReport estimate_tile(const TileJob& job, std::vector<double> scaled, float* normals,
                           float* confidence) const;
  // n > o.tile_points: the three steps in turn (docs/design.md, "Tiles").
  EstimateInfo estimate_tiled(const double* points, std::size_t n, const EstimateOptions& o,
                              float* normals, float* confidence) const;
};

namespace detail {

// The checks Estimator::estimate makes of the side options (direction, viewpoints) for n points.
void check_side_options(const EstimateOptions& o, std::size_t n);

}  // namespace detail

}  // namespace nglo
