// kd-tree kNN on nanoflann (Debian's libnanoflann-dev 1.4.x API) with exact, index-ordered ties.
#include "nglo_rt/knn.hpp"

#include <nanoflann.hpp>

#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>
#include <string>
#include <thread>
#include <vector>

#include "parallel.hpp"

#if !defined(NANOFLANN_VERSION) || NANOFLANN_VERSION >= 0x150
#error "nglo_rt is written against the nanoflann 1.4 API (Debian bookworm's libnanoflann-dev)"
#endif

namespace nglo {

int resolve_threads(int requested) {
  if (requested > 0) return requested;
  const unsigned hw = std::thread::hardware_concurrency();
  return hw == 0 ? 1 : static_cast<int>(hw);
}

namespace {

// nanoflann dataset adaptor over a row-major n x 3 array.
struct PointArray {
  std::vector<double> xyz;
  std::size_t kdtree_get_point_count() const { return xyz.size() / 3; }
  double kdtree_get_pt(std::size_t i, std::size_t d) const { return xyz[3 * i + d]; }
  template <class BBox>
  bool kdtree_get_bbox(BBox&) const { return false; }
};

using Tree = nanoflann::KDTreeSingleIndexAdaptor<nanoflann::L2_Simple_Adaptor<double, PointArray>,
                                                 PointArray, 3, std::size_t>;

// Keeps the k best candidates in a max-heap ordered by (squared distance, key), where key is the
// point index, or -1 for the query point itself in a self query so that it always comes first.
// worstDist() is bumped one ulp above the current k-th distance so that nanoflann still offers
// candidates tied with it; addPoint() then decides ties by key, independent of traversal order.
class OrderedKnnResult {
 public:
  struct Entry {
    double d2;
    std::int64_t key;
    bool operator<(const Entry& o) const { return d2 < o.d2 || (d2 == o.d2 && key < o.key); }
  };

  OrderedKnnResult(std::vector<Entry>& heap, std::size_t k, std::int64_t self)
      : heap_(heap), k_(k), self_(self) {
    heap_.clear();
  }

  std::size_t size() const { return heap_.size(); }
  bool full() const { return heap_.size() == k_; }

  double worstDist() const {
    if (!full()) return std::numeric_limits<double>::infinity();
    return std::nextafter(heap_.front().d2, std::numeric_limits<double>::infinity());
  }

  bool addPoint(double d2, std::size_t index) {
    const auto i = static_cast<std::int64_t>(index);
    const Entry e{d2, i == self_ ? -1 : i};
    if (!full()) {
      heap_.push_back(e);
      std::push_heap(heap_.begin(), heap_.end());
    } else if (e < heap_.front()) {
      std::pop_heap(heap_.begin(), heap_.end());
      heap_.back() = e;
      std::push_heap(heap_.begin(), heap_.end());
    }
    return true;  // never stop the search early
  }

  // Writes the neighbours ascending; empties the heap.
  void write(std::int64_t* indices, float* distances) {
    std::sort_heap(heap_.begin(), heap_.end());
    for (std::size_t j = 0; j < heap_.size(); ++j) {
      indices[j] = heap_[j].key < 0 ? self_ : heap_[j].key;
      distances[j] = static_cast<float>(std::sqrt(heap_[j].d2));
    }
    heap_.clear();
  }

 private:
  std::vector<Entry>& heap_;
  std::size_t k_;
  std::int64_t self_;
};

void require_finite(const double* xyz, std::size_t count, const char* what) {
  for (std::size_t i = 0; i < count; ++i) {
    if (!std::isfinite(xyz[i])) {
      throw std::invalid_argument(std::string(what) + " contain a non-finite value at row " +
                                  std::to_string(i / 3));
    }
  }
}

constexpr std::size_t kLeafSize = 16;
constexpr std::size_t kQueryBlock = 256;

}  // namespace

struct KnnIndex::Impl {
  PointArray cloud;
  double centre[3] = {0, 0, 0};
  Tree tree;

  explicit Impl(PointArray&& pts)
      : cloud(std::move(pts)), tree(3, cloud, nanoflann::KDTreeSingleIndexAdaptorParams(kLeafSize)) {}

  void check_k(std::size_t k) const {
    const std::size_t n = cloud.kdtree_get_point_count();
    if (k < 1 || k > n) {
      throw std::invalid_argument("k must be in [1, " + std::to_string(n) + "], got " +
                                  std::to_string(k));
    }
  }

  // Runs queries order[b..e) (positions into `q`, already centred); self_query: q is the cloud.
  template <class QueryAt>
  void run(std::size_t m, std::size_t k, int num_threads, const std::size_t* order,
           QueryAt&& query_at, bool self_query, std::int64_t* indices, float* distances) const {
    detail::parallel_for(m, kQueryBlock, resolve_threads(num_threads), [&](std::size_t b,
                                                                            std::size_t e) {
      std::vector<OrderedKnnResult::Entry> heap;
      heap.reserve(k);
      double p[3];
      for (std::size_t s = b; s < e; ++s) {
        const std::size_t qi = order ? order[s] : s;
        query_at(qi, p);
        OrderedKnnResult result(heap, k, self_query ? static_cast<std::int64_t>(qi) : -2);
        tree.findNeighbors(result, p, nanoflann::SearchParams());
        result.write(indices + qi * k, distances + qi * k);
      }
    });
  }
};

namespace {

PointArray centred_copy(const double* points, std::size_t n, double centre[3]) {
  if (points == nullptr) throw std::invalid_argument("points is a null pointer");
  if (n == 0) throw std::invalid_argument("points is empty");
  require_finite(points, 3 * n, "points");
  double lo[3], hi[3];
  for (int d = 0; d < 3; ++d) lo[d] = hi[d] = points[d];
  for (std::size_t i = 1; i < n; ++i) {
    for (int d = 0; d < 3; ++d) {
      lo[d] = std::min(lo[d], points[3 * i + d]);
      hi[d] = std::max(hi[d], points[3 * i + d]);
    }
  }
  // Centring keeps float64 precision for georeferenced inputs (offsets of 1e6 and more).
  for (int d = 0; d < 3; ++d) centre[d] = 0.5 * (lo[d] + hi[d]);
  PointArray pa;
  pa.xyz.resize(3 * n);
  for (std::size_t i = 0; i < n; ++i)
    for (int d = 0; d < 3; ++d) pa.xyz[3 * i + d] = points[3 * i + d] - centre[d];
  return pa;
}

}  // namespace

KnnIndex::KnnIndex(const double* points, std::size_t n) {
  double c[3];
  PointArray pa = centred_copy(points, n, c);
  impl_ = std::make_unique<Impl>(std::move(pa));
  std::copy(c, c + 3, impl_->centre);
}

KnnIndex::~KnnIndex() = default;

std::size_t KnnIndex::size() const { return impl_->cloud.kdtree_get_point_count(); }

void KnnIndex::query(const double* queries, std::size_t m, std::size_t k, int num_threads,
                     std::int64_t* indices, float* distances) const {
  impl_->check_k(k);
  if (m == 0) return;
  if (queries == nullptr || indices == nullptr || distances == nullptr)
    throw std::invalid_argument("null pointer passed to KnnIndex::query");
  require_finite(queries, 3 * m, "queries");
  const double* c = impl_->centre;
  auto at = [&](std::size_t i, double* p) {
    for (int d = 0; d < 3; ++d) p[d] = queries[3 * i + d] - c[d];
  };
  impl_->run(m, k, num_threads, nullptr, at, false, indices, distances);
}

void KnnIndex::query_self(std::size_t k, int num_threads, std::int64_t* indices,
                          float* distances) const {
  impl_->check_k(k);
  if (indices == nullptr || distances == nullptr)
    throw std::invalid_argument("null pointer passed to KnnIndex::query_self");
  const auto& xyz = impl_->cloud.xyz;
  auto at = [&](std::size_t i, double* p) {
    for (int d = 0; d < 3; ++d) p[d] = xyz[3 * i + d];
  };
  // Visiting queries in the tree's leaf order keeps neighbouring queries on the same cache lines.
  const std::vector<std::size_t>& order = impl_->tree.vAcc;
  impl_->run(size(), k, num_threads, order.data(), at, true, indices, distances);
}

}  // namespace nglo
