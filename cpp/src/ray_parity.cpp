#include "ray_parity.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <numeric>
#include <vector>

#include "parallel.hpp"

namespace nglo::detail {

namespace {

constexpr float kSameSide = 0.5f;  // neighbours with n_i . n_j above this share a patch
constexpr std::size_t kRaysPerPatch = 32;
constexpr int kMaxCells = 512;     // grid cells per axis at most (a 16 MB bit grid)
// Chosen on the 26 training meshes x {no noise, medium noise, high noise, density gradient},
// 100k points: coarser cells merge thin parts (they abstain), finer ones leave holes; cells sized
// by the noise did not help noisy clouds, so those are left alone instead.
constexpr double kCellPerSpacing = 1.25;  // cell size in units of the 8th-neighbour distance
constexpr double kMaxNoisePerSpacing = 1.0;  // no check where RayParityInput::noise >= this x spacing
constexpr int kGap = 1;         // empty cells that separate two crossings
constexpr int kMinVotes = 5;    // a part is turned round on at least this many inward votes ...
constexpr int kVoteRatio = 3;   // ... and this many times as many inward as outward votes
constexpr int kPasses = 3;      // passes at most
constexpr int kCellsPerBlock = 3;  // patches are also cut into blocks of this many cells a side,
                                   // so a wrong part that leaks into a right one is voted apart

// Disjoint sets with path halving; unions in a fixed order give a deterministic labelling.
struct Patches {
  std::vector<std::uint32_t> parent;
  explicit Patches(std::size_t n) : parent(n) { std::iota(parent.begin(), parent.end(), 0u); }
  std::uint32_t root(std::uint32_t i) {
    while (parent[i] != i) i = parent[i] = parent[parent[i]];
    return i;
  }
  void join(std::uint32_t a, std::uint32_t b) {
    a = root(a), b = root(b);
    if (a != b) parent[std::max(a, b)] = std::min(a, b);
  }
};

class OccupancyGrid {
 public:
  OccupancyGrid(const float* x, std::size_t n, double cell) {
    cell_ = std::max(cell, 1.0 / (kMaxCells - 4));
    dim_ = static_cast<int>(std::ceil(1.0 / cell_)) + 4;
    bits_.assign((std::size_t(dim_) * dim_ * dim_ + 63) / 64, 0);
    for (std::size_t i = 0; i < n; ++i) {
      const std::size_t c = index(x[3 * i], x[3 * i + 1], x[3 * i + 2]);
      bits_[c / 64] |= std::uint64_t(1) << (c % 64);
    }
  }
  double cell() const { return cell_; }
  // A normalised coordinate in cell units (cell c spans [c, c + 1)).
  double to_grid(double v) const { return (v + 0.5) / cell_ + 2; }
  bool inside(const int* c) const {
    return c[0] >= 0 && c[1] >= 0 && c[2] >= 0 && c[0] < dim_ && c[1] < dim_ && c[2] < dim_;
  }
  bool occupied(const int* c) const {
    if (!inside(c)) return false;
    const std::size_t i = (std::size_t(c[0]) * dim_ + c[1]) * dim_ + c[2];
    return (bits_[i / 64] >> (i % 64)) & 1;
  }

 private:
  int coord(double v) const { return static_cast<int>(std::floor(to_grid(v))); }
  std::size_t index(double px, double py, double pz) const {
    return (std::size_t(coord(px)) * dim_ + coord(py)) * dim_ + coord(pz);
  }
  double cell_;
  int dim_;
  std::vector<std::uint64_t> bits_;
};

// Surface crossings along the ray from p in direction d, not counting the surface it starts on.
// The ray visits every cell it passes through (Amanatides & Woo traversal), so it cannot slip
// between two occupied cells that touch at an edge or a corner; an occupied run counts only
// after at least kGap empty cells, so small holes in a sparse or noisy shell do not split one
// crossing into two.
int crossings(const OccupancyGrid& g, const float* p, const float* d) {
  int cell[3], step[3];
  double next[3], delta[3];
  for (int a = 0; a < 3; ++a) {
    const double u = g.to_grid(p[a]);
    cell[a] = static_cast<int>(std::floor(u));
    if (d[a] > 0) {
      step[a] = 1, delta[a] = 1.0 / d[a], next[a] = (cell[a] + 1 - u) * delta[a];
    } else if (d[a] < 0) {
      step[a] = -1, delta[a] = -1.0 / d[a], next[a] = (u - cell[a]) * delta[a];
    } else {
      step[a] = 0, delta[a] = next[a] = std::numeric_limits<double>::infinity();
    }
  }
  int count = 0, empty = 0;
  bool in_run = true;  // the starting surface
  while (g.inside(cell)) {
    const int a = next[0] < next[1] ? (next[0] < next[2] ? 0 : 2) : (next[1] < next[2] ? 1 : 2);
    cell[a] += step[a];
    next[a] += delta[a];
    if (g.occupied(cell)) {
      if (!in_run && empty >= kGap) ++count;
      in_run = true;
      empty = 0;
    } else if (++empty >= kGap) {
      in_run = false;
    }
  }
  return count;
}

// One pass: patches, parts, rays, votes; turns the inward parts round, toggling `turned` for each
// point it turns. Returns how many it turned.
std::size_t one_pass(const RayParityInput& in, const OccupancyGrid& grid, float* normals,
                     int num_threads, std::vector<unsigned char>& turned) {
  const std::size_t n = in.n;
  Patches patches(n);
  for (std::size_t i = 0; i < n; ++i) {
    const float* a = normals + 3 * i;
    for (int j = 0; j < in.k; ++j) {
      const std::int32_t o = in.neighbours[i * in.k + j];
      if (o < 0) continue;
      const float* b = normals + 3 * std::size_t(o);
      if (a[0] * b[0] + a[1] * b[1] + a[2] * b[2] > kSameSide) patches.join(i, o);
    }
  }
  // Patch x block labels, numbered in sorted key order (deterministic).
  const double block = kCellsPerBlock * grid.cell();
  const std::uint64_t per_axis = static_cast<std::uint64_t>(std::ceil(1.0 / block)) + 2;
  std::vector<std::uint64_t> key(n);
  for (std::size_t i = 0; i < n; ++i) {
    std::uint64_t b = patches.root(i);
    for (int d = 0; d < 3; ++d)
      b = b * per_axis + static_cast<std::uint64_t>(std::floor((in.x[3 * i + d] + 0.5) / block) + 1);
    key[i] = b;
  }
  std::vector<std::uint64_t> keys(key);
  std::sort(keys.begin(), keys.end());
  keys.erase(std::unique(keys.begin(), keys.end()), keys.end());
  // Members of each part in index order; up to kRaysPerPatch evenly strided ray sources each.
  std::vector<std::uint32_t> label(n), size(keys.size(), 0);
  for (std::size_t i = 0; i < n; ++i)
    ++size[label[i] = static_cast<std::uint32_t>(
               std::lower_bound(keys.begin(), keys.end(), key[i]) - keys.begin())];
  std::vector<std::uint32_t> seen(keys.size(), 0), sources;
  for (std::size_t i = 0; i < n; ++i) {
    const std::uint32_t r = label[i], s = size[r];
    const std::uint32_t stride = (s + kRaysPerPatch - 1) / kRaysPerPatch;
    if (seen[r]++ % stride == 0) sources.push_back(static_cast<std::uint32_t>(i));
  }
  std::vector<signed char> vote(sources.size(), 0);  // +1 outward, -1 inward, 0 abstain
  parallel_for(sources.size(), 256, num_threads, [&](std::size_t b, std::size_t e) {
    for (std::size_t s = b; s < e; ++s) {
      const float* p = in.x + 3 * sources[s];
      const float* d = normals + 3 * sources[s];
      if (!(d[0] * d[0] + d[1] * d[1] + d[2] * d[2] > 0.5f)) continue;  // not a unit vector
      const float back[3] = {-d[0], -d[1], -d[2]};
      const int front = crossings(grid, p, d) % 2, rear = crossings(grid, p, back) % 2;
      if (front != rear) vote[s] = front == 0 ? 1 : -1;
    }
  });
  // Votes per part and per whole patch: a part with too few decided rays of its own (a sliver at
  // a block boundary) follows its patch.
  std::vector<int> outward(keys.size(), 0), inward(keys.size(), 0);
  std::vector<int> patch_out(n, 0), patch_in(n, 0);
  for (std::size_t s = 0; s < sources.size(); ++s) {
    const std::uint32_t r = label[sources[s]], root = patches.root(sources[s]);
    if (vote[s] > 0) ++outward[r], ++patch_out[root];
    if (vote[s] < 0) ++inward[r], ++patch_in[root];
  }
  auto turn = [](int in, int out) { return in >= kMinVotes && in >= kVoteRatio * out; };
  std::size_t flipped = 0;
  for (std::size_t i = 0; i < n; ++i) {
    const std::uint32_t r = label[i], root = patches.root(i);
    if (inward[r] + outward[r] >= kMinVotes ? turn(inward[r], outward[r])
                                            : turn(patch_in[root], patch_out[root])) {
      for (int d = 0; d < 3; ++d) normals[3 * i + d] = -normals[3 * i + d];
      turned[i] ^= 1;
      ++flipped;
    }
  }
  return flipped;
}

}  // namespace

std::size_t flip_inward_patches(const RayParityInput& in, float* normals, int num_threads) {
  // Noise beyond the sampling spacing makes the occupied shell porous and the parity a coin toss.
  if (in.n == 0 || in.noise >= kMaxNoisePerSpacing * in.spacing) return 0;
  const OccupancyGrid grid(in.x, in.n, kCellPerSpacing * in.spacing);
  // Repeated until a pass turns nothing: a part turned round can join a neighbouring patch and
  // so change the next pass's vote.
  std::vector<unsigned char> turned(in.n, 0);
  for (int pass = 0; pass < kPasses; ++pass)
    if (one_pass(in, grid, normals, num_threads, turned) == 0) break;
  return static_cast<std::size_t>(std::count(turned.begin(), turned.end(), 1));
}

}  // namespace nglo::detail
