// GVO inputs: local patches in their PCA frame and candidate vectors around a direction.
// Training (export/) and inference both build patches with this code, so they cannot drift apart.
#pragma once

#include <cstddef>
#include <cstdint>
#include <memory>
#include <vector>

#include "nglo_rt/export.h"
#include "nglo_rt/knn.hpp"

namespace nglo {

// Multi-scale patches without a large neighbour search: level 0 gives a point's counts[0]
// nearest points of the cloud; level l >= 1 its counts[l] nearest among a fixed pseudo-random
// subsample of about n / factors[l] points (at least 4 counts[l]), so a sparse ring reaches far
// (a 1/64 subsample's 16 nearest span about the cloud's 1000 nearest) at the cost of a small
// search. The patch (count x m x 3, m = sum of counts, level blocks in order, the point itself
// first) is R (p_j - p_i) / r: r the distance to the farthest of them, R the patch's PCA frame
// (rows: principal axes about the patch mean, largest variance first; the third, the patch
// normal, turned to the side of sides[i] (n x 3, optional: else its largest component is made
// positive); the first so that the third moment along it is >= 0; right-handed). `features` (count x m x kPatchFeatures, optional)
// hold each level's points scaled to that level's own unit ball, the distance |p| in the common
// scale and the level id l / (levels - 1): what the GVO encoder reads (the fine core keeps its
// resolution next to the wide ring).
constexpr std::size_t kPatchFeatures = 5;

class NGLO_API PatchBuilder {
 public:
  PatchBuilder(const KnnIndex& cloud, const std::vector<std::size_t>& counts,
               const std::vector<std::size_t>& factors);
  ~PatchBuilder();
  PatchBuilder(const PatchBuilder&) = delete;
  PatchBuilder& operator=(const PatchBuilder&) = delete;
  std::size_t size() const;  // m
  std::size_t cloud_size() const;
  // rows: count point indices; sides (n x 3), features and frames (count x 9, R row-major) are
  // optional.
  void build(const std::int64_t* rows, std::size_t count, const float* sides, int num_threads,
             float* patches, float* features, float* frames) const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

// K unit vectors around each of `count` unit directions (count x 3 float32) in a cap of half-angle
// `spread` (radians, in [0, pi]): the direction itself, then a sunflower spiral, angle
// spread * sqrt(j / (K - 1)) from it, turned about it by an offset drawn from (seed, row).
// Deterministic for a given seed. out: count x K x 3 float32.
NGLO_API void cap_candidates(const float* directions, std::size_t count, std::size_t K,
                             double spread, std::uint64_t seed, int num_threads, float* out);

}  // namespace nglo
