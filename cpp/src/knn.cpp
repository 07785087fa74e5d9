// kd-tree kNN on nanoflann (1.4 through 1.7, public API only) with exact, index-ordered ties.
#include "nglo_rt/knn.hpp"

#include <nanoflann.hpp>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
#include <mutex>
#include <numeric>
#include <stdexcept>
#include <string>
#include <thread>
#include <utility>
#include <vector>

#include "kd_boxes.hpp"
#include "parallel.hpp"

#if !defined(NANOFLANN_VERSION) || NANOFLANN_VERSION < 0x140
#error "nglo_rt needs nanoflann 1.4 or later"
#endif

namespace nglo {

int hardware_threads() {
  const unsigned hw = std::thread::hardware_concurrency();
  return hw == 0 ? 1 : static_cast<int>(std::min<unsigned>(hw, kMaxThreads));
}

int resolve_threads(int requested) {
  if (requested > kMaxThreads)
    throw std::invalid_argument("num_threads must be at most " + std::to_string(kMaxThreads) +
                                ", got " + std::to_string(requested));
  return requested > 0 ? requested : hardware_threads();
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

// 1.5 renamed the search options (and dropped their first, ignored, argument).
#if NANOFLANN_VERSION >= 0x150
using SearchOptions = nanoflann::SearchParameters;
#else
using SearchOptions = nanoflann::SearchParams;
#endif

// Squared Euclidean distance in 3-D for the tree, written out: nanoflann's L2_Simple_Adaptor
// loops over the dimension, which the compiler left as a loop. The same sum in the same order
// (0 + d0^2 + d1^2 + d2^2), so the same bits.
struct SquaredDistance3 {
  using ElementType = double;
  using DistanceType = double;
  const PointArray& data;
  explicit SquaredDistance3(const PointArray& points) : data(points) {}
  template <class Index>
  double evalMetric(const double* a, const Index b, std::size_t) const {
    const double* q = data.xyz.data() + 3 * static_cast<std::size_t>(b);
    const double d0 = a[0] - q[0], d1 = a[1] - q[1], d2 = a[2] - q[2];
    return d0 * d0 + d1 * d1 + d2 * d2;
  }
  template <class U, class V>
  double accum_dist(const U a, const V b, std::size_t) const {
    return (a - b) * (a - b);
  }
};

using Tree = nanoflann::KDTreeSingleIndexAdaptor<SquaredDistance3, PointArray, 3, std::size_t>;

// What both result sets share: candidates are ordered by (squared distance, key), where key is
// the point index, or -1 for the query point itself in a self query so that it always comes
// first. worstDist() is a relative 1e-9 above the current k-th distance so that nanoflann still
// offers candidates tied with it (its cell distances are summed step by step and can round a
// few ulps above the distance of a point on the cell's face: with one ulp of slack, points tied
// at the k-th distance were lost beside clusters of coincident points); addPoint() then decides
// ties by key, independent of traversal order.
class KnnResultBase {
 public:
  using DistanceType = double;  // read by nanoflann >= 1.7
  using IndexType = std::size_t;  // read by nanoflann >= 1.10

  struct Entry {
    double d2;
    std::int64_t key;
    bool operator<(const Entry& o) const { return d2 < o.d2 || (d2 == o.d2 && key < o.key); }
  };

  // bound2: a squared distance the k nearest all lie strictly within (infinity: none known);
  // the tree then skips everything beyond it from the start.
  KnnResultBase(std::vector<Entry>& buffer, std::size_t k, std::int64_t self, double bound2)
      : buf_(buffer), k_(k), self_(self), bound_(bound2) {
    buf_.clear();
  }

  std::size_t size() const { return buf_.size(); }
  // The squared distance of the last row's farthest entry.
  double last_d2() const { return last_d2_; }

  bool full() const { return buf_.size() >= k_; }
  double worstDist() const { return bound_; }
  void sort() {}  // called by nanoflann >= 1.6; write() orders the row

 protected:

  Entry entry(double d2, std::size_t index) const {
    const auto i = static_cast<std::int64_t>(index);
    return {d2, i == self_ ? -1 : i};
  }

  void set_kth(double d2) {
    bound_ = std::nextafter(d2 * (1 + 1e-9), std::numeric_limits<double>::infinity());
  }

  // Writes the buffer (already sorted, at most k entries) as a row; empties it.
  void write_row(std::int64_t* indices, float* distances) {
    last_d2_ = buf_.empty() ? std::numeric_limits<double>::infinity() : buf_.back().d2;
    for (std::size_t j = 0; j < buf_.size(); ++j) {
      indices[j] = buf_[j].key < 0 ? self_ : buf_[j].key;
      distances[j] = static_cast<float>(std::sqrt(buf_[j].d2));
    }
    buf_.clear();
  }

  std::vector<Entry>& buf_;
  std::size_t k_;
  std::int64_t self_;
  double bound_;
  double last_d2_ = std::numeric_limits<double>::infinity();
};

// Sorts entries by (squared distance, key). Large rows take an LSD radix sort on the upper 32
// bits of the distance (non-negative doubles order as their bit patterns; a byte all entries
// share is skipped), which avoids the branch mispredictions of a comparison sort on random
// input, then put each run of entries whose upper bits agree (rare but for ties) in full
// (distance, key) order; the result is std::sort's.
void sort_entries(std::vector<KnnResultBase::Entry>& v) {
  const std::size_t n = v.size();
  if (n < 128) {
    std::sort(v.begin(), v.end());
    return;
  }
  auto high = [](const KnnResultBase::Entry& e) {
    std::uint64_t bits;
    std::memcpy(&bits, &e.d2, sizeof bits);
    return static_cast<std::uint32_t>(bits >> 32);
  };
  thread_local std::vector<KnnResultBase::Entry> spare;
  spare.resize(n);
  std::uint32_t count[4][257] = {};  // all four digits' counts in one pass
  for (const auto& e : v) {
    const std::uint32_t h = high(e);
    ++count[0][(h & 0xff) + 1], ++count[1][((h >> 8) & 0xff) + 1];
    ++count[2][((h >> 16) & 0xff) + 1], ++count[3][(h >> 24) + 1];
  }
  const std::uint32_t h0 = high(v[0]);
  for (int digit = 0; digit < 4; ++digit) {
    const int shift = 8 * digit;
    std::uint32_t* c = count[digit];
    if (c[((h0 >> shift) & 0xff) + 1] == n) continue;  // a byte all entries share
    for (int b = 0; b < 256; ++b) c[b + 1] += c[b];
    for (const auto& e : v) spare[c[(high(e) >> shift) & 0xff]++] = e;
    v.swap(spare);
  }
  for (std::size_t i = 0; i < n;) {
    std::size_t j = i + 1;
    const std::uint32_t h = high(v[i]);
    while (j < n && high(v[j]) == h) ++j;
    if (j - i > 1) std::sort(v.begin() + i, v.begin() + j);
    i = j;
  }
}

// The k first by (squared distance, key) of entries that all lie closer than sqrt(reach2), in
// that order (sort_entries' first k), for the rows a box collection gathers: a counting sort on
// at least 2n equal steps of squared distance (on a surface a ball's squared distances spread
// evenly, so few steps hold more than one entry), leaving out the steps beyond the k-th's, then
// an insertion pass that orders entries sharing a step. Cheaper than the radix sort's passes
// over all entries, which it falls back on where many entries share a step (coincident points).
constexpr std::uint32_t kMostPerStep = 32;
void first_k_within(std::vector<KnnResultBase::Entry>& v, std::size_t k, double reach2) {
  const std::size_t n = v.size();
  if (n < 128 || !(reach2 > 0) || !std::isfinite(reach2)) {
    sort_entries(v);
    v.resize(std::min(n, k));
    return;
  }
  std::size_t steps = 64;
  while (steps < 2 * n && steps < 8192) steps *= 2;
  const double per = double(steps) / reach2;
  thread_local std::vector<std::uint16_t> step_of;
  thread_local std::vector<std::uint32_t> count;
  thread_local std::vector<KnnResultBase::Entry> spare;
  step_of.resize(n);
  count.assign(steps + 1, 0);
  for (std::size_t i = 0; i < n; ++i) {
    const double x = v[i].d2 * per;  // below steps but for rounding: the last step takes that
    const auto st = static_cast<std::uint16_t>(x < double(steps - 1) ? x : double(steps - 1));
    step_of[i] = st;
    ++count[st + 1];
  }
  std::size_t last = 0;  // the step of the k-th entry: steps after it are left out
  std::uint32_t most = 0;  // the most entries a kept step holds
  for (std::size_t b = 0; b < steps; ++b) {
    if (count[b] < k) last = b, most = std::max(most, count[b + 1]);
    count[b + 1] += count[b];
  }
  if (most > kMostPerStep) {  // coincident points: the insertion pass would be quadratic
    sort_entries(v);
    v.resize(k);
    return;
  }
  const std::size_t kept = count[last + 1];
  spare.resize(kept);
  for (std::size_t i = 0; i < n; ++i)
    if (step_of[i] <= last) spare[count[step_of[i]]++] = v[i];
  v.swap(spare);
  for (std::size_t i = 1; i < kept; ++i) {
    const KnnResultBase::Entry e = v[i];
    std::size_t j = i;
    for (; j > 0 && e < v[j - 1]; --j) v[j] = v[j - 1];
    v[j] = e;
  }
  v.resize(k);
}

// For large k: an unsorted buffer of up to 2k entries, cut back to the best k with nth_element
// when full. O(1) amortised per candidate (a heap costs O(log k) each).
class OrderedKnnResult : public KnnResultBase {
 public:
  using KnnResultBase::KnnResultBase;

  bool addPoint(double d2, std::size_t index) {
    const Entry e = entry(d2, index);
    if (have_kth_ && !(e < kth_)) return true;
    buf_.push_back(e);
    // Without a bound the first k found give one; with it, the buffer only grows to 2k.
    if (buf_.size() == 2 * k_ || (!have_kth_ && buf_.size() == k_ && !std::isfinite(bound_))) cut();
    return true;  // never stop the search early
  }

  void write(std::int64_t* indices, float* distances) {
    sort_entries(buf_);  // all of it: a radix sort costs less than selecting the k first
    if (buf_.size() > k_) buf_.resize(k_);
    write_row(indices, distances);
  }

 private:
  void cut() {
    std::nth_element(buf_.begin(), buf_.begin() + (k_ - 1), buf_.end());
    buf_.resize(k_);
    kth_ = buf_[k_ - 1];
    have_kth_ = true;
    set_kth(kth_.d2);
  }

  Entry kth_{0.0, 0};
  bool have_kth_ = false;
};

// For small k: a sorted array with insertion, cheaper than the buffer when k is a few dozen
// (most candidates are rejected by one comparison with the last entry).
class SortedKnnResult : public KnnResultBase {
 public:
  using KnnResultBase::KnnResultBase;

  bool addPoint(double d2, std::size_t index) {
    const Entry e = entry(d2, index);
    if (buf_.size() == k_) {
      if (!(e < buf_.back())) return true;
      buf_.pop_back();
    }
    std::size_t j = buf_.size();
    buf_.push_back(e);
    for (; j > 0 && e < buf_[j - 1]; --j) buf_[j] = buf_[j - 1];
    buf_[j] = e;
    if (buf_.size() == k_) set_kth(buf_.back().d2);
    return true;
  }

  void write(std::int64_t* indices, float* distances) { write_row(indices, distances); }
};

// Queries of large k at cloud points first look for their k nearest within
// r + kGuessStep x |p - prev| (r: the k-th distance of the query before, prev): the k-th
// distance changes less than the step between queries, and the bound that is sure to hold them,
// r + |p - prev|, takes in about twice as many points (at k = 512 on a noisy 100k-point cloud);
// when fewer than k lie within the guess, the sure bound follows.
constexpr double kGuessStep = 0.25;
// A box collection that finds more than this many times k points cuts them back to k (many
// coincident points): the rows of a noisy cloud hold 1.2 k within the guess and 2.1 k within the
// sure bound.
constexpr std::size_t kCollectLimit = 4;

// Below this k the sorted array wins; above it the cut-back buffer does (measured, 100k points).
constexpr std::size_t kSortedResultMaxK = 48;

// Squared distances must stay finite in float64: a candidate at an infinite distance never enters
// a result set, and rows would come back short. Coordinates relative to the cloud's box centre
// are therefore limited to this magnitude (about the square root of the float64 range / 6).
constexpr double kMaxCentredCoordinate = 1e150;

void require_searchable(const double* xyz, std::size_t count, const double* centre,
                        const char* what) {
  for (std::size_t i = 0; i < count; ++i) {
    if (std::fabs(xyz[i] - centre[i % 3]) > kMaxCentredCoordinate) {
      throw std::invalid_argument(std::string(what) + " lie more than 1e150 from the cloud's "
                                  "centre at row " + std::to_string(i / 3) + ": squared "
                                  "distances would overflow float64 (scale the coordinates)");
    }
  }
}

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

// The point indices in kd-tree order: median splits across each cell's longest side down to
// cells of kLeafSize points, each cell's points in index order, so consecutive entries are
// spatial neighbours (queries visited in this order share cache lines). Computed here because
// nanoflann keeps its own permutation internal; ties split by index, so the order depends on the
// points alone (not on the nanoflann version or the standard library).
std::vector<std::size_t> spatial_order(const std::vector<double>& xyz) {
  const std::size_t n = xyz.size() / 3;
  std::vector<std::size_t> order(n);
  std::iota(order.begin(), order.end(), std::size_t(0));
  struct Cell {
    std::size_t begin, end;
    double lo[3], hi[3];
  };
  Cell all{0, n, {0, 0, 0}, {0, 0, 0}};
  for (int d = 0; d < 3; ++d) all.lo[d] = all.hi[d] = n ? xyz[d] : 0.0;
  for (std::size_t i = 1; i < n; ++i) {
    for (int d = 0; d < 3; ++d) {
      all.lo[d] = std::min(all.lo[d], xyz[3 * i + d]);
      all.hi[d] = std::max(all.hi[d], xyz[3 * i + d]);
    }
  }
  std::vector<Cell> todo{all};
  while (!todo.empty()) {
    const Cell c = todo.back();
    todo.pop_back();
    const auto first = order.begin() + std::ptrdiff_t(c.begin);
    const auto last = order.begin() + std::ptrdiff_t(c.end);
    if (c.end - c.begin <= kLeafSize) {
      std::sort(first, last);
      continue;
    }
    int axis = 0;
    for (int d = 1; d < 3; ++d)
      if (c.hi[d] - c.lo[d] > c.hi[axis] - c.lo[axis]) axis = d;
    const std::size_t mid = c.begin + (c.end - c.begin) / 2;
    std::nth_element(first, order.begin() + std::ptrdiff_t(mid), last,
                     [&](std::size_t a, std::size_t b) {
                       const double xa = xyz[3 * a + axis], xb = xyz[3 * b + axis];
                       return xa < xb || (xa == xb && a < b);
                     });
    const double split = xyz[3 * order[mid] + axis];
    Cell left = c, right = c;
    left.end = right.begin = mid;
    left.hi[axis] = right.lo[axis] = split;
    todo.push_back(right);
    todo.push_back(left);
  }
  return order;
}

// Writes row i straight into caller-owned (m x k) arrays.
struct ArraySink {
  std::size_t k;
  std::int64_t* indices;
  float* distances;
  std::pair<std::int64_t*, float*> operator()(std::size_t i, std::vector<std::int64_t>&,
                                              std::vector<float>&) const {
    return {indices + i * k, distances + i * k};
  }
  void done(std::size_t, const std::int64_t*, const float*) const {}
};

// Fills a per-thread row buffer and hands it to a visitor.
struct VisitSink {
  std::size_t k;
  const KnnIndex::RowVisitor& visit;
  std::pair<std::int64_t*, float*> operator()(std::size_t, std::vector<std::int64_t>& ri,
                                              std::vector<float>& rd) const {
    ri.resize(k);
    rd.resize(k);
    return {ri.data(), rd.data()};
  }
  void done(std::size_t i, const std::int64_t* ip, const float* dp) const { visit(i, ip, dp); }
};

}  // namespace

struct KnnIndex::Impl {
  PointArray cloud;
  double centre[3] = {0, 0, 0};
  Tree tree;

  explicit Impl(PointArray&& pts)
      : cloud(std::move(pts)), tree(3, cloud, nanoflann::KDTreeSingleIndexAdaptorParams(kLeafSize)) {}

  // spatial_order(cloud.xyz), computed on first use (self queries, leaf_order()): an index used
  // for separate queries only never pays for it (about the tree's own build time).
  const std::vector<std::size_t>& order() const {
    std::call_once(order_once_, [this] { order_ = spatial_order(cloud.xyz); });
    return order_;
  }

  void check_k(std::size_t k) const {
    const std::size_t n = cloud.kdtree_get_point_count();
    if (k < 1 || k > n) {
      throw std::invalid_argument("k must be in [1, " + std::to_string(n) + "], got " +
                                  std::to_string(k));
    }
  }

  // Which box set (kd_boxes.hpp) the queries at cloud points of large k collect their rows
  // from: none (separate queries), one made for the call (a self query: one call per stage,
  // and its 4 to 8 bytes a point are not held through NGL's peak), or the set kept with the
  // index (listed rows: GVO calls once per chunk, and making the set is O(n) each time).
  enum class Boxes { none, per_call, kept };

  // Runs queries order[0..m) (or 0..m), query_at(i, p) giving query i already centred and
  // self_of(i) the cloud point that query i is (listed first in its row), or -2 for none.
  // Row i goes to out(i, buffer) -> (indices, distances).
  template <class QueryAt, class SelfOf, class Out>
  void run(std::size_t m, std::size_t k, int num_threads, const std::size_t* order, Boxes use,
           QueryAt&& query_at, SelfOf&& self_of, Out&& out) const {
    // For small k the radius from the query before is loose against the k-th distance (the
    // steps between queries are as long) and nanoflann's shrinking bound wins (measured, 100k
    // points).
    std::unique_ptr<detail::KdBoxes> own;
    const detail::KdBoxes* boxes = nullptr;
    if (use != Boxes::none && k > kSortedResultMaxK &&
        cloud.kdtree_get_point_count() < (std::size_t(1) << 32)) {
      if (use == Boxes::kept) {
        std::call_once(boxes_once_, [this] {
          kept_boxes_ = std::make_unique<detail::KdBoxes>(cloud.xyz, this->order(), kLeafSize);
        });
        boxes = kept_boxes_.get();
      } else {
        own = std::make_unique<detail::KdBoxes>(cloud.xyz, this->order(), kLeafSize);
        boxes = own.get();
      }
    }
    detail::parallel_for(m, kQueryBlock, resolve_threads(num_threads), [&](std::size_t b,
                                                                            std::size_t e) {
      std::vector<KnnResultBase::Entry> buffer;
      buffer.reserve(2 * k);
      std::vector<std::int64_t> row_idx;
      std::vector<float> row_dist;
      double p[3], prev[3] = {0, 0, 0};  // prev is read once a row exists
      double prev_d2 = std::numeric_limits<double>::infinity();
      for (std::size_t s = b; s < e; ++s) {
        const std::size_t qi = order ? order[s] : s;
        query_at(qi, p);
        const std::int64_t self = self_of(qi);
        auto [ip, dp] = out(qi, row_idx, row_dist);
        // The previous query's k nearest lie within its k-th distance r of it, so within
        // r + |p - prev| of this one: a bound that is tight when queries follow one another in
        // space (kd-tree order), and only inflated against rounding.
        auto squared = [](double reach) {  // inflated against rounding; nanoflann offers only
          reach *= 1 + 1e-9;               // points strictly inside (coincident points: 0)
          return std::nextafter(reach * reach, std::numeric_limits<double>::infinity());
        };
        double bound2 = std::numeric_limits<double>::infinity(), guess2 = bound2;
        bool near = false;  // this query within the previous one's k-th distance of it
        if (prev_d2 < bound2) {
          double gap2 = 0;
          for (int d = 0; d < 3; ++d) gap2 += (p[d] - prev[d]) * (p[d] - prev[d]);
          bound2 = squared(std::sqrt(prev_d2) + std::sqrt(gap2));
          guess2 = squared(std::sqrt(prev_d2) + kGuessStep * std::sqrt(gap2));
          near = gap2 <= prev_d2;
        }
        // After a jump (across the kd order's top cells, or rows in no spatial order) the box
        // bound would take in far more than k points; nanoflann's shrinking bound does not.
        if (boxes && near)
          prev_d2 = collect(*boxes, buffer, k, self, guess2, bound2, p, ip, dp);
        else
          prev_d2 = k <= kSortedResultMaxK
                        ? search<SortedKnnResult>(buffer, k, self, bound2, p, ip, dp)
                        : search<OrderedKnnResult>(buffer, k, self, bound2, p, ip, dp);
        std::copy(p, p + 3, prev);
        out.done(qi, ip, dp);
      }
    });
  }

  // One row from every point within a radius (kd_boxes.hpp): first within guess2, which holds
  // the k nearest when it holds k points at all (the k-th nearest is then no farther than the
  // k-th of them), else within bound2, which holds them; the same row as search() gives, since
  // both keep the k first by (distance, key) of the points inside.
  double collect(const detail::KdBoxes& boxes, std::vector<KnnResultBase::Entry>& buffer,
                 std::size_t k, std::int64_t self, double guess2, double bound2, const double* p,
                 std::int64_t* indices, float* distances) const {
    // Keeps the points inside the bound; when they fill the buffer (many points coincide, or
    // the bound is loose), cuts it back to the k first with nth_element and from then on keeps
    // only points before the k-th of those in (distance, key) order, as OrderedKnnResult does.
    using Entry = KnnResultBase::Entry;
    struct Sink {
      std::vector<Entry>& v;
      std::int64_t self;
      std::size_t k, cap;
      std::size_t size = 0;
      bool cut = false;
      Entry kth{0.0, 0};
      void room(std::size_t m) {
        if (size + m > cap) {
          std::nth_element(v.begin(), v.begin() + std::ptrdiff_t(k - 1),
                           v.begin() + std::ptrdiff_t(size));
          kth = v[k - 1];
          size = k;
          cut = true;
        }
        if (v.size() < size + m) v.resize(std::max(2 * v.size(), size + m));
      }
      void put(double d2, std::size_t index, bool inside) {
        const auto i = static_cast<std::int64_t>(index);
        const Entry e{d2, i == self ? -1 : i};
        v[size] = e;
        size += cut ? (e < kth) : inside;
      }
    };
    Sink sink{buffer, self, k, kCollectLimit * k};  // k > 48: a cut leaves room for a leaf
    double reach2 = guess2;  // every kept point lies closer than this
    boxes.collect(p, guess2, sink);
    if (sink.size < k && guess2 < bound2) {
      sink.size = 0;
      reach2 = bound2;
      boxes.collect(p, bound2, sink);
    }
    buffer.resize(sink.size);
    if (buffer.size() < k)  // a bound too tight (only rounding could make one): search in full
      return search<OrderedKnnResult>(buffer, k, self, std::numeric_limits<double>::infinity(), p,
                                      indices, distances);
    first_k_within(buffer, k, reach2);
    const double last = buffer[k - 1].d2;
    for (std::size_t j = 0; j < k; ++j) {
      indices[j] = buffer[j].key < 0 ? self : buffer[j].key;
      distances[j] = static_cast<float>(std::sqrt(buffer[j].d2));
    }
    buffer.clear();
    return last;
  }

  // One row; returns its k-th squared distance.
  template <class Result>
  double search(std::vector<KnnResultBase::Entry>& buffer, std::size_t k, std::int64_t self,
                double bound2, const double* p, std::int64_t* indices, float* distances) const {
    Result result(buffer, k, self, bound2);
    tree.findNeighbors(result, p, SearchOptions());
    // A bound too tight (only rounding could make one) must not leave a row short: search again.
    if (result.size() < k && bound2 < std::numeric_limits<double>::infinity())
      return search<Result>(buffer, k, self, std::numeric_limits<double>::infinity(), p, indices,
                            distances);
    result.write(indices, distances);
    return result.last_d2();
  }

 private:
  mutable std::once_flag order_once_;
  mutable std::vector<std::size_t> order_;
  mutable std::once_flag boxes_once_;
  mutable std::unique_ptr<detail::KdBoxes> kept_boxes_;
};

namespace {

std::int64_t self_is_query(std::size_t i) { return static_cast<std::int64_t>(i); }
std::int64_t no_self(std::size_t) { return -2; }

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
  for (int d = 0; d < 3; ++d) {
    centre[d] = 0.5 * (lo[d] + hi[d]);
    if (!std::isfinite(centre[d])) centre[d] = lo[d] + 0.5 * (hi[d] - lo[d]);  // near +-1.8e308
  }
  require_searchable(points, 3 * n, centre, "points");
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
  require_searchable(queries, 3 * m, impl_->centre, "queries");
  const double* c = impl_->centre;
  auto at = [&](std::size_t i, double* p) {
    for (int d = 0; d < 3; ++d) p[d] = queries[3 * i + d] - c[d];
  };
  impl_->run(m, k, num_threads, nullptr, Impl::Boxes::none, at, no_self,
             ArraySink{k, indices, distances});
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
  // Visiting queries in kd-tree order keeps neighbouring queries on the same cache lines.
  impl_->run(size(), k, num_threads, impl_->order().data(), Impl::Boxes::per_call, at,
             self_is_query, ArraySink{k, indices, distances});
}

void KnnIndex::visit_self(std::size_t k, int num_threads, const RowVisitor& visit) const {
  impl_->check_k(k);
  const auto& xyz = impl_->cloud.xyz;
  auto at = [&](std::size_t i, double* p) {
    for (int d = 0; d < 3; ++d) p[d] = xyz[3 * i + d];
  };
  impl_->run(size(), k, num_threads, impl_->order().data(), Impl::Boxes::per_call, at,
             self_is_query, VisitSink{k, visit});
}

void KnnIndex::visit(const double* queries, std::size_t m, std::size_t k, int num_threads,
                     const RowVisitor& visit) const {
  impl_->check_k(k);
  if (m == 0) return;
  if (queries == nullptr) throw std::invalid_argument("null pointer passed to KnnIndex::visit");
  require_finite(queries, 3 * m, "queries");
  require_searchable(queries, 3 * m, impl_->centre, "queries");
  const double* c = impl_->centre;
  auto at = [&](std::size_t i, double* p) {
    for (int d = 0; d < 3; ++d) p[d] = queries[3 * i + d] - c[d];
  };
  impl_->run(m, k, num_threads, nullptr, Impl::Boxes::none, at, no_self, VisitSink{k, visit});
}

void KnnIndex::visit_rows(const std::int64_t* rows, std::size_t m, std::size_t k, int num_threads,
                          const RowVisitor& visit) const {
  impl_->check_k(k);
  if (m == 0) return;
  if (rows == nullptr) throw std::invalid_argument("null pointer passed to KnnIndex::visit_rows");
  const std::size_t n = size();
  for (std::size_t s = 0; s < m; ++s) {
    if (rows[s] < 0 || static_cast<std::size_t>(rows[s]) >= n)
      throw std::invalid_argument("rows[" + std::to_string(s) + "] = " + std::to_string(rows[s]) +
                                  " is not a point index in [0, " + std::to_string(n) + ")");
  }
  const auto& xyz = impl_->cloud.xyz;
  auto at = [&](std::size_t s, double* p) {
    for (int d = 0; d < 3; ++d) p[d] = xyz[3 * rows[s] + d];
  };
  auto self_of = [&](std::size_t s) { return rows[s]; };
  impl_->run(m, k, num_threads, nullptr, Impl::Boxes::kept, at, self_of, VisitSink{k, visit});
}

const std::size_t* KnnIndex::leaf_order() const { return impl_->order().data(); }

const double* KnnIndex::centred_points() const { return impl_->cloud.xyz.data(); }

const double* KnnIndex::centre() const { return impl_->centre; }

}  // namespace nglo
