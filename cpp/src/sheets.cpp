#include "sheets.hpp"

#include <algorithm>
#include <cmath>
#include <map>
#include <numeric>
#include <utility>

#include "disjoint_sets.hpp"
#include "signed_tree.hpp"

namespace nglo::detail {

namespace {

constexpr float kSameSide = 0.5f;

float dot(const float* a, const float* b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }

// Dense labels 0, 1, ... in order of each set's first member.
std::vector<std::uint32_t> labels(DisjointSets& sets, std::size_t n, std::uint32_t* count) {
  std::vector<std::uint32_t> id(n, UINT32_MAX), out(n);
  std::uint32_t next = 0;
  for (std::size_t i = 0; i < n; ++i) {
    const std::uint32_t r = sets.root(static_cast<std::uint32_t>(i));
    if (id[r] == UINT32_MAX) id[r] = next++;
    out[i] = id[r];
  }
  *count = next;
  return out;
}

}  // namespace

std::vector<std::uint32_t> make_sheets_consistent(const KnnIndex& index, int num_threads,
                                                  float* normals, std::size_t* turned) {
  const std::size_t n = index.size();
  const std::size_t links = std::min<std::size_t>(kSheetLinks, n - 1);
  std::vector<std::int32_t> near(n * links, -1);
  index.visit_self(links + 1, num_threads, [&](std::size_t i, const std::int64_t* nb, const float*) {
    for (std::size_t a = 0; a < links; ++a) near[i * links + a] = static_cast<std::int32_t>(nb[a + 1]);
  });

  DisjointSets patch_sets(n), part_sets(n);
  for (std::size_t i = 0; i < n; ++i)
    for (std::size_t a = 0; a < links; ++a) {
      const auto j = static_cast<std::uint32_t>(near[i * links + a]);
      part_sets.join(static_cast<std::uint32_t>(i), j);
      if (dot(normals + 3 * i, normals + 3 * j) > kSameSide)
        patch_sets.join(static_cast<std::uint32_t>(i), j);
    }
  std::uint32_t patches = 0, parts = 0;
  const std::vector<std::uint32_t> patch = labels(patch_sets, n, &patches);
  const std::vector<std::uint32_t> part = labels(part_sets, n, &parts);

  // Signed agreement between touching patches; an ordered map keeps the sums' order fixed.
  PairWeights weight;
  std::vector<std::size_t> size(patches, 0);
  for (std::size_t i = 0; i < n; ++i) {
    ++size[patch[i]];
    for (std::size_t a = 0; a < links; ++a) {
      const auto j = static_cast<std::size_t>(near[i * links + a]);
      if (patch[i] == patch[j]) continue;
      const auto key = std::minmax(patch[i], patch[j]);
      weight[{key.first, key.second}] += dot(normals + 3 * i, normals + 3 * j);
    }
  }
  // The maximum spanning tree from the largest patch of each part (ties: lowest label).
  std::vector<std::uint32_t> order(patches);
  std::iota(order.begin(), order.end(), 0u);
  std::stable_sort(order.begin(), order.end(),
                   [&](std::uint32_t a, std::uint32_t b) { return size[a] > size[b]; });
  const std::vector<signed char> sign =
      spanning_tree_signs(patches, weight, order, /*skip_zero=*/false, nullptr);
  std::size_t count = 0;
  for (std::size_t i = 0; i < n; ++i) {
    if (sign[patch[i]] > 0) continue;
    for (int d = 0; d < 3; ++d) normals[3 * i + d] = -normals[3 * i + d];
    ++count;
  }
  if (turned != nullptr) *turned = count;
  return part;
}

}  // namespace nglo::detail
