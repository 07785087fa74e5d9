// Signs for the nodes of a graph whose edges say how far their two ends agree (summed n_a . n_b:
// positive, they agree as they are; negative, one must turn round): the sheet pass's patches and
// the tiles of a tiled cloud.
#pragma once

#include <cmath>
#include <cstdint>
#include <map>
#include <queue>
#include <tuple>
#include <utility>
#include <vector>

namespace nglo::detail {

// Edge weights by node pair (first < second); an ordered map keeps sums and ties deterministic.
using PairWeights = std::map<std::pair<std::uint32_t, std::uint32_t>, double>;

// +1 (keep) or -1 (turn round) per node, from a maximum spanning tree by |weight| (Prim's),
// grown from each connected group's first node in `order`, which keeps its side; ties go to the
// lower node index. Edges of weight 0 join nothing when `skip_zero`. component, if not null,
// receives each node's group (0, 1, ... in the order they were grown).
inline std::vector<signed char> spanning_tree_signs(std::size_t nodes, const PairWeights& weight,
                                                    const std::vector<std::uint32_t>& order,
                                                    bool skip_zero,
                                                    std::vector<std::uint32_t>* component) {
  std::vector<std::vector<std::pair<std::uint32_t, double>>> adjacent(nodes);
  for (const auto& [key, w] : weight) {
    adjacent[key.first].push_back({key.second, w});
    adjacent[key.second].push_back({key.first, w});
  }
  std::vector<signed char> sign(nodes, 0);
  if (component != nullptr) component->assign(nodes, 0);
  std::uint32_t groups = 0;
  using Edge = std::tuple<double, std::uint32_t, std::uint32_t, signed char>;  // |w|, -to, from
  for (std::uint32_t start : order) {
    if (sign[start] != 0) continue;
    const std::uint32_t group = groups++;
    sign[start] = 1;
    if (component != nullptr) (*component)[start] = group;
    std::priority_queue<Edge> frontier;
    auto offer = [&](std::uint32_t from) {
      for (const auto& [to, w] : adjacent[from])
        if (sign[to] == 0 && !(skip_zero && w == 0))
          frontier.emplace(std::fabs(w), UINT32_MAX - to, from, w < 0 ? -1 : 1);
    };
    offer(start);
    while (!frontier.empty()) {
      const auto [strength, neg_to, from, agree] = frontier.top();
      frontier.pop();
      const std::uint32_t to = UINT32_MAX - neg_to;
      if (sign[to] != 0) continue;
      sign[to] = static_cast<signed char>(sign[from] * agree);
      if (component != nullptr) (*component)[to] = group;
      offer(to);
    }
  }
  return sign;
}

}  // namespace nglo::detail
