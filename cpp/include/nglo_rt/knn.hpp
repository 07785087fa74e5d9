// k-nearest-neighbour search over a fixed 3-D point set (C++ API of libnglo_rt).
#pragma once

#include <cstddef>
#include <cstdint>
#include <functional>
#include <memory>

#include "nglo_rt/export.h"

namespace nglo {

// The most threads any call accepts (more is refused with std::invalid_argument).
constexpr int kMaxThreads = 256;

// Number of worker threads to use: `requested` if positive, else the hardware concurrency.
// Throws std::invalid_argument above kMaxThreads.
NGLO_API int resolve_threads(int requested);

// The hardware threads of this machine (at least 1).
NGLO_API int hardware_threads();

// A kd-tree over a copy of `points` (n x 3, row-major, float64).
//
// Results are exact and deterministic: neighbours are ordered by (distance, index), except that
// in a self query (`query_self`) each point is listed first in its own row, even when other
// points coincide with it. Distances are Euclidean. Throws std::invalid_argument on bad input.
class NGLO_API KnnIndex {
 public:
  KnnIndex(const double* points, std::size_t n);
  ~KnnIndex();
  KnnIndex(const KnnIndex&) = delete;
  KnnIndex& operator=(const KnnIndex&) = delete;

  std::size_t size() const;

  // For each of the m query points (m x 3, float64), the k nearest indexed points.
  // `indices` and `distances` are m x k, row-major, ascending by distance.
  void query(const double* queries, std::size_t m, std::size_t k, int num_threads,
             std::int64_t* indices, float* distances) const;

  // Same with the indexed points themselves as queries (m = size()); row i starts with i.
  void query_self(std::size_t k, int num_threads, std::int64_t* indices, float* distances) const;

  // Self query that hands each row to `visit(i, indices, distances)` instead of storing all of
  // them (for per-point work on large k). Rows are visited on worker threads, in no fixed order.
  using RowVisitor =
      std::function<void(std::size_t i, const std::int64_t* indices, const float* distances)>;
  void visit_self(std::size_t k, int num_threads, const RowVisitor& visit) const;
  // The same for m separate queries (m x 3 float64, in the caller's coordinates).
  void visit(const double* queries, std::size_t m, std::size_t k, int num_threads,
             const RowVisitor& visit) const;

  // Self queries of the listed points only (rows: m indices into the cloud; each listed first in
  // its own row); `visit(s, ...)` gets the position s in `rows`, not the point index.
  void visit_rows(const std::int64_t* rows, std::size_t m, std::size_t k, int num_threads,
                  const RowVisitor& visit) const;

  // The point indices in the core's kd order: consecutive entries are spatial neighbours, so
  // queries visited in this order share cache lines (size() entries).
  const std::size_t* leaf_order() const;

  // The indexed points, centred on `centre()` (n x 3, row-major).
  const double* centred_points() const;
  const double* centre() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace nglo
