// A tiled estimate in three steps, so that one big cloud's tiles can run anywhere (other threads,
// processes or machines; Python's nglo_rt.dask.estimate_tiled): plan on the whole cloud
// (Estimator::plan_tiles), estimate each tile on its own points and margin
// (Estimator::estimate_tile), reconcile the tiles' results into the cloud's normals
// (TileReconciler). Estimator::estimate runs these same steps one after another for a cloud of
// more than tile_points points, so the steps give its result bit for bit (docs/design.md, "Tiles").
#pragma once

#include <cstddef>
#include <cstdint>
#include <memory>
#include <vector>

#include "nglo_rt/estimator.hpp"
#include "nglo_rt/export.h"

namespace nglo {

namespace detail {
struct TiledPlanAccess;  // the library's own access to a plan's contents
}

// What one tile's estimate needs besides its points: a few numbers, to send with them.
struct NGLO_API TileJob {
  std::size_t tile = 0;     // the tile's index in its plan
  std::uint64_t seed = 0;   // its NGL fit's seed (from the call's seed and the index)
  bool sheets = false;      // make its sheets consistent (direction and viewpoint rules, open
                            // clouds under Orient::Auto)
  bool refine = true;       // the plan's estimator had GVO; the tile's must too
};

// What one tile's estimate did (for EstimateInfo; the normals never depend on the seconds).
struct NGLO_API TileReport {
  std::size_t points = 0;        // its own points plus its margin
  std::size_t sheet_turned = 0;  // normals the sheet pass turned round
  double index = 0;              // seconds: scaling and the kd-tree
  double gvo_fits = 0, gvo_network = 0;
  NglSeconds ngl;
};

// The tiles of one cloud and what the whole-cloud sample decided (closed, the outward reference,
// each tile's margin). Copies share their contents (they never change).
class NGLO_API TiledPlan {
 public:
  TiledPlan();
  ~TiledPlan();
  TiledPlan(const TiledPlan&);
  TiledPlan& operator=(const TiledPlan&);

  std::size_t points() const;  // n, the cloud's points
  std::size_t tiles() const;
  TileJob job(std::size_t tile) const;
  std::size_t own_points(std::size_t tile) const;  // the points the tile owns (not its margin)
  // The cloud's rows that `tile` is estimated on, in the order estimate_tile takes them: its own
  // points, then its margin (the other tiles' points within the margin of its box).
  // `points` (n x 3 float64) is the cloud the plan was made on.
  void tile_rows(std::size_t tile, const double* points, std::vector<std::uint32_t>& own,
                 std::vector<std::uint32_t>& margin) const;
  // What the plan decided: tiles, closed, parity_checked, rays_decided and the sample's NGL fit.
  const EstimateInfo& info() const;

  // The plan as bytes (native byte order and sizes: for processes of one architecture) and back;
  // from_bytes checks the layout and every index and throws std::invalid_argument otherwise.
  std::vector<std::uint8_t> to_bytes() const;
  static TiledPlan from_bytes(const std::uint8_t* data, std::size_t size);

  struct Data;

 private:
  std::shared_ptr<const Data> data_;
  friend struct detail::TiledPlanAccess;
};

// Collects the tiles' results, in any order, into the cloud's normals (n x 3 float32, and the
// confidence (n) if not null, both the caller's and kept alive by it until finish), then
// reconciles: the tiles' signs from their overlaps, each group's side from the sample, the one
// side rule. The sums run in tile order whatever order the tiles came in, so the result does not
// depend on it. Not thread-safe: one thread adds.
class NGLO_API TileReconciler {
 public:
  // `points` (n x 3 float64, kept until finish) is the cloud the plan was made on.
  TileReconciler(const TiledPlan& plan, const double* points, float* normals,
                 float* confidence = nullptr);
  ~TileReconciler();
  TileReconciler(const TileReconciler&) = delete;
  TileReconciler& operator=(const TileReconciler&) = delete;

  // Tile `tile`'s normals (m x 3, for the rows tile_rows gives, own then margin) and, when the
  // reconciler writes a confidence, that of its own points. Throws std::invalid_argument for an
  // unknown or repeated tile or a wrong m.
  void add(std::size_t tile, const float* normals, std::size_t m, const float* own_confidence,
           const TileReport& report);
  std::size_t added() const;

  // Once every tile is in: the reconciliation and the side rule, with `estimator`'s threads;
  // `options` must be those of the plan (seed, orient, tile_points; viewpoints for n points).
  // EstimateInfo::seconds.total is the sum of the steps' seconds.
  EstimateInfo finish(const Estimator& estimator, const EstimateOptions& options);

 private:
  struct State;
  std::unique_ptr<State> state_;
};

}  // namespace nglo
