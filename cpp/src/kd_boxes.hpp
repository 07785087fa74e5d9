// The cells of the kd order (knn.cpp, spatial_order) with the tight bounding box of their points,
// for collecting every point within a known radius of a query. A query at a cloud point in kd
// order knows such a radius from the query before it (knn.cpp, KnnIndex::Impl::run): then a
// walk that only prunes by box and keeps points without branching finds the same points
// nanoflann's best-first search would accept, for less (nanoflann's leaf test is a branch that
// goes either way near the ball's surface).
#pragma once

#include <algorithm>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <limits>
#include <vector>

namespace nglo::detail {

class KdBoxes {
 public:
  // order: the kd order of the n points of xyz (n x 3), whose cells split [begin, end) at
  // begin + (end - begin) / 2 down to cells of at most leaf_size points.
  KdBoxes(const std::vector<double>& xyz, const std::vector<std::size_t>& order,
          std::size_t leaf_size)
      : xyz_(xyz), order_(order), leaf_size_(leaf_size) {
    if (!order.empty()) build(0, order.size());
  }

  // Offers every point of the boxes that reach within bound2 (squared) of p to out: out.room(m)
  // before a leaf of m points, then out.put(d2, index, d2 < bound2) for each (d2 computed as the
  // tree's metric does, so the same bits), which keeps the point as it sees fit (kept points are
  // written unconditionally and kept by moving the end, so the loop has no branch to mispredict).
  template <class Out>
  void collect(const double* p, double bound2, Out& out) const {
    if (nodes_.empty()) return;
    std::uint32_t stack[128];
    int top = 0;
    stack[top++] = 0;
    while (top > 0) {
      const Node& c = nodes_[stack[--top]];
      // A point in the box is at least this far from p (every step of the sum is monotone, so
      // the computed point distance is never below the computed box distance).
      double gap2 = 0;
      for (int d = 0; d < 3; ++d) {
        const double lo = double(c.lo[d]) - p[d], hi = p[d] - double(c.hi[d]);
        const double g = lo > 0 ? lo : hi > 0 ? hi : 0.0;
        gap2 += g * g;
      }
      if (!(gap2 < bound2)) continue;
      if (c.a != kInner) {
        out.room(c.b - c.a);
        for (std::uint32_t j = c.a; j < c.b; ++j) {
          const std::size_t i = order_[j];
          const double* q = xyz_.data() + 3 * i;
          const double d0 = p[0] - q[0], d1 = p[1] - q[1], d2 = p[2] - q[2];
          const double dist = d0 * d0 + d1 * d1 + d2 * d2;
          out.put(dist, i, dist < bound2);
        }
        continue;
      }
      stack[top++] = c.b;                                        // right
      stack[top++] = static_cast<std::uint32_t>(&c - nodes_.data()) + 1;  // left: next in preorder
    }
  }

 private:
  // Preorder: an inner node's left child follows it.
  static constexpr std::uint32_t kInner = 0xffffffffu;
  struct Node {
    float lo[3], hi[3];  // the points' box, rounded outward
    std::uint32_t a, b;  // leaf: [a, b) of the order; inner: kInner, the right child
  };

  static float down(double x) {
    float f = static_cast<float>(x);
    if (double(f) > x) f = std::nextafter(f, -std::numeric_limits<float>::infinity());
    return f;
  }
  static float up(double x) {
    float f = static_cast<float>(x);
    if (double(f) < x) f = std::nextafter(f, std::numeric_limits<float>::infinity());
    return f;
  }

  // Appends the node of cell [begin, end) and its subtree (preorder); returns its index.
  std::uint32_t build(std::size_t begin, std::size_t end) {
    const auto id = static_cast<std::uint32_t>(nodes_.size());
    nodes_.push_back(Node{});
    Node c{};
    if (end - begin <= leaf_size_) {
      double lo[3], hi[3];
      for (int d = 0; d < 3; ++d) lo[d] = hi[d] = xyz_[3 * order_[begin] + d];
      for (std::size_t j = begin + 1; j < end; ++j)
        for (int d = 0; d < 3; ++d) {
          lo[d] = std::min(lo[d], xyz_[3 * order_[j] + d]);
          hi[d] = std::max(hi[d], xyz_[3 * order_[j] + d]);
        }
      for (int d = 0; d < 3; ++d) c.lo[d] = down(lo[d]), c.hi[d] = up(hi[d]);
      c.a = static_cast<std::uint32_t>(begin);
      c.b = static_cast<std::uint32_t>(end);
    } else {
      const std::size_t mid = begin + (end - begin) / 2;
      const std::uint32_t left = build(begin, mid);
      c.a = kInner;
      c.b = build(mid, end);
      const Node& l = nodes_[left];
      const Node& r = nodes_[c.b];
      for (int d = 0; d < 3; ++d)
        c.lo[d] = std::min(l.lo[d], r.lo[d]), c.hi[d] = std::max(l.hi[d], r.hi[d]);
    }
    nodes_[id] = c;
    return id;
  }

  const std::vector<double>& xyz_;
  const std::vector<std::size_t>& order_;
  std::size_t leaf_size_;
  std::vector<Node> nodes_;
};

}  // namespace nglo::detail
