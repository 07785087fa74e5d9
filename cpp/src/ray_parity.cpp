#include "ray_parity.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <numeric>
#include <vector>

#include "disjoint_sets.hpp"
#include "parallel.hpp"

namespace nglo::detail {

namespace {

constexpr float kSameSide = 0.5f;  // neighbours with n_i . n_j above this share a patch
constexpr int kPatchLinks = 8;     // the nearest neighbours that link points into patches
constexpr int kMaxCells = 512;     // grid cells per axis at most (a 16 MB bit grid)
// Chosen on the 26 training meshes x {no noise, medium noise, high noise, density gradient},
// 100k points: coarser cells merge thin parts (they abstain), finer ones leave holes; cells sized
// by the noise did not help noisy clouds, so those are left alone instead.
constexpr double kCellPerSpacing = 1.25;  // cell size in units of the 8th-neighbour distance
// No check where RayParityInput::noise >= this x spacing, unless the cloud is not scattered
// (surface noise below kMaxPointNoise): then the wide spread is a flat shape's two sides within
// the ~128 neighbours, not noise (the benchmark meshes flattened 4x: noise up to 1.34 spacings,
// surface noise at most 0.43).
constexpr double kMaxNoisePerSpacing = 1.0;
constexpr int kGap = 1;         // empty cells that end an occupied run
// Walls are told apart by the points near the ray: those within kTubeRadius spacings of its
// line; along it, a point more than the tolerance (kWallTolerance spacings, or kNoiseTolerance
// x RayParityInput::surface_noise if larger) off the tangent plane of the one before starts a
// new wall.
constexpr double kTubeRadius = 0.8;
constexpr double kWallTolerance = 0.75;
constexpr double kNoiseTolerance = 4;
// Each point also fills the cells of a disk in its tangent plane, of radius this x its own 8th-
// neighbour distance, when that exceeds half a cell (sparser than the median): rays then cannot
// slip through the holes of a sparse band (density stripes) and mislead the dense ones' votes.
constexpr double kSplat = 0.6;
constexpr int kMinVotes = 5;    // a part is turned round on at least this many inward votes ...
constexpr int kVoteRatio = 3;   // ... and this many times as many inward as outward votes
constexpr int kMinPointVotes = 3;  // the same for a point among its neighbours on its side
// No point step where surface_noise >= this x spacing (the cloud is scattered): there
// neighbouring rays err together. On the training split no-noise and low-noise clouds lie at
// 0.00-0.41, medium noise at 0.52-0.55; the point step helped the former and cost the latter.
constexpr double kMaxPointNoise = 0.45;
constexpr int kPasses = 3;      // passes at most, of each kind
// Clouds where fewer rays than this share decide are left alone: parity means nothing without an
// inside (open sheets), and a few stray votes must not turn a whole patch. Closed training and
// benchmark clouds decided 63-100 % of their rays, an open wavy sheet below 1 %.
constexpr double kMinDecided = 0.1;
constexpr int kCellsPerBlock = 3;  // patches are also cut into blocks of this many cells a side,
                                   // so a wrong part that leaks into a right one is voted apart

bool turn(int inward, int outward, int at_least) {
  return inward >= at_least && inward >= kVoteRatio * outward;
}

using Patches = DisjointSets;

// Occupied cells of a voxel grid, with the points in each (cells sorted by index, points by cell);
// cells filled by kSplat disks only hold no points.
class OccupancyGrid {
 public:
  OccupancyGrid(const float* x, const float* normals, const float* local, std::size_t n,
                double cell) : x_(x) {
    cell_ = std::max(cell, 1.0 / (kMaxCells - 4));
    dim_ = static_cast<int>(std::ceil(1.0 / cell_)) + 4;
    bits_.assign((std::size_t(dim_) * dim_ * dim_ + 63) / 64, 0);
    std::vector<std::pair<std::uint64_t, std::uint32_t>> keyed(n);
    for (std::size_t i = 0; i < n; ++i) {
      const int c0[3] = {coord(x[3 * i]), coord(x[3 * i + 1]), coord(x[3 * i + 2])};
      const std::size_t c = flat(c0);
      bits_[c / 64] |= std::uint64_t(1) << (c % 64);
      keyed[i] = {c, static_cast<std::uint32_t>(i)};
      const double rho = kSplat * local[i];
      if (rho <= 0.5 * cell_) continue;
      const int h = std::min(3, static_cast<int>(std::ceil(rho / cell_)));
      const float* nn = normals + 3 * i;
      for (int a = -h; a <= h; ++a)
        for (int b = -h; b <= h; ++b)
          for (int e = -h; e <= h; ++e) {
            const int cc[3] = {c0[0] + a, c0[1] + b, c0[2] + e};
            if (!inside(cc)) continue;
            double u[3];
            for (int d = 0; d < 3; ++d) u[d] = (cc[d] + 0.5 - to_grid(x[3 * i + d])) * cell_;
            const double along = u[0] * nn[0] + u[1] * nn[1] + u[2] * nn[2];
            const double r2 = u[0] * u[0] + u[1] * u[1] + u[2] * u[2];
            if (r2 > rho * rho || std::fabs(along) > 0.5 * cell_) continue;
            const std::size_t f = flat(cc);
            bits_[f / 64] |= std::uint64_t(1) << (f % 64);
          }
    }
    std::sort(keyed.begin(), keyed.end());
    members_.resize(n);
    for (std::size_t i = 0; i < n; ++i) {
      if (i == 0 || keyed[i].first != keyed[i - 1].first) {
        cells_.push_back(keyed[i].first);
        starts_.push_back(static_cast<std::uint32_t>(i));
      }
      members_[i] = keyed[i].second;
    }
    starts_.push_back(static_cast<std::uint32_t>(n));
  }
  double cell() const { return cell_; }
  // A normalised coordinate in cell units (cell c spans [c, c + 1)).
  double to_grid(double v) const { return (v + 0.5) / cell_ + 2; }
  bool inside(const int* c) const {
    return c[0] >= 0 && c[1] >= 0 && c[2] >= 0 && c[0] < dim_ && c[1] < dim_ && c[2] < dim_;
  }
  bool occupied(const int* c) const {
    if (!inside(c)) return false;
    const std::size_t i = flat(c);
    return (bits_[i / 64] >> (i % 64)) & 1;
  }
  // Calls f(point index) for the points in occupied cell c.
  template <class F>
  void for_points(const int* c, F&& f) const {
    const std::size_t k = std::lower_bound(cells_.begin(), cells_.end(), flat(c)) - cells_.begin();
    if (k == cells_.size() || cells_[k] != flat(c)) return;  // filled by a splat only
    for (std::uint32_t j = starts_[k]; j < starts_[k + 1]; ++j) f(members_[j]);
  }
  const float* point(std::uint32_t i) const { return x_ + 3 * std::size_t(i); }

 private:
  std::size_t flat(const int* c) const { return (std::size_t(c[0]) * dim_ + c[1]) * dim_ + c[2]; }
  int coord(double v) const { return static_cast<int>(std::floor(to_grid(v))); }
  const float* x_;
  double cell_;
  int dim_;
  std::vector<std::uint64_t> bits_;
  std::vector<std::uint64_t> cells_;
  std::vector<std::uint32_t> starts_, members_;
};

struct Hit {
  double t;
  std::uint32_t point;
  bool operator<(const Hit& o) const { return t < o.t || (t == o.t && point < o.point); }
};

// Surface crossings along the ray from p (point `self`) in direction d, not counting the surface
// it starts on. The ray visits every cell it passes through (Amanatides & Woo traversal) and
// collects the points of the occupied ones that lie within `tube` of its line. Sorted along
// the ray, a point starts a new wall when it lies more than `tolerance` off the tangent plane of
// the one before (so a wall the ray grazes stays one wall, and the two sides of a thin part are
// two, though the grid merges them into one occupied run). An occupied run none of whose points
// lies in the tube (a sparse part) is a wall too, unless a point wall lies within a cell of it.
int crossings(const OccupancyGrid& g, const float* normals, std::uint32_t self, const float* d,
              double tube, double tolerance, std::vector<Hit>& hits,
              std::vector<std::pair<double, double>>& bare) {
  const float* p = g.point(self);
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
  hits.clear();
  auto gather = [&](const int* c) {
    g.for_points(c, [&](std::uint32_t i) {
      const float* q = g.point(i);
      const double u[3] = {double(q[0]) - p[0], double(q[1]) - p[1], double(q[2]) - p[2]};
      const double t = u[0] * d[0] + u[1] * d[1] + u[2] * d[2];
      if (t > 0 && u[0] * u[0] + u[1] * u[1] + u[2] * u[2] - t * t < tube * tube)
        hits.push_back({t, i});
    });
  };
  gather(cell);  // the start cell: a thin part's far side may begin there
  bare.clear();  // [begin, end) of the runs after the first without points in the tube
  bool in_run = true, start = true;
  int empty = 0;
  double run_begin = 0;
  std::size_t run_hits = 0;
  while (g.inside(cell)) {
    const int a = next[0] < next[1] ? (next[0] < next[2] ? 0 : 2) : (next[1] < next[2] ? 1 : 2);
    const double enter = next[a] * g.cell();  // where the ray enters the next cell
    cell[a] += step[a];
    next[a] += delta[a];
    if (g.occupied(cell)) {
      if (!in_run) run_begin = enter, run_hits = hits.size();
      in_run = true;
      empty = 0;
      gather(cell);
    } else if (++empty >= kGap && in_run) {
      if (!start && hits.size() == run_hits) bare.push_back({run_begin, enter});
      in_run = start = false;
    }
  }
  std::sort(hits.begin(), hits.end());
  int count = 0;
  std::uint32_t last = self;
  for (const Hit& h : hits) {
    const float *q = g.point(h.point), *a = g.point(last), *n = normals + 3 * std::size_t(last);
    const double off = (q[0] - a[0]) * n[0] + (q[1] - a[1]) * n[1] + (q[2] - a[2]) * n[2];
    if (std::fabs(off) > tolerance) ++count;
    last = h.point;
  }
  const double margin = g.cell();
  for (const auto& [begin, end] : bare) {
    const auto near = std::lower_bound(hits.begin(), hits.end(), Hit{begin - margin, 0});
    if (near == hits.end() || near->t > end + margin) ++count;
  }
  return count;
}

// Each point's vote: +1 when the parity of the crossings along its normal is even and against
// it odd (outward), -1 for the opposite (inward), 0 when the two agree (abstain) or the normal is
// not a unit vector. The crossings do not depend on any normal's side, so a vote only changes
// sign when its point is turned round.
std::vector<signed char> cast_votes(const RayParityInput& in, const OccupancyGrid& grid,
                                    const float* normals, int num_threads) {
  std::vector<signed char> vote(in.n, 0);
  const double tube = kTubeRadius * in.spacing;
  const double tolerance =
      std::max(kWallTolerance * in.spacing, kNoiseTolerance * in.surface_noise);
  parallel_for(in.n, 256, num_threads, [&](std::size_t b, std::size_t e) {
    std::vector<Hit> hits;
    std::vector<std::pair<double, double>> bare;
    for (std::size_t i = b; i < e; ++i) {
      const float* d = normals + 3 * i;
      if (!(d[0] * d[0] + d[1] * d[1] + d[2] * d[2] > 0.5f)) continue;
      const float back[3] = {-d[0], -d[1], -d[2]};
      const auto self = static_cast<std::uint32_t>(i);
      const int front = crossings(grid, normals, self, d, tube, tolerance, hits, bare) % 2;
      const int rear = crossings(grid, normals, self, back, tube, tolerance, hits, bare) % 2;
      if (front != rear) vote[i] = front == 0 ? 1 : -1;
    }
  });
  return vote;
}

void turn_round(std::size_t i, float* normals, std::vector<signed char>& vote,
                std::vector<unsigned char>& turned) {
  for (int d = 0; d < 3; ++d) normals[3 * i + d] = -normals[3 * i + d];
  vote[i] = static_cast<signed char>(-vote[i]);
  turned[i] ^= 1;
}

// One pass over parts: patches of consistently oriented neighbours, cut into blocks; a part turns
// round when its votes say inward, or, with too few decided votes of its own (a sliver at a
// block boundary), when its whole patch's do. Returns how many points it turned.
std::size_t part_pass(const RayParityInput& in, const OccupancyGrid& grid, float* normals,
                      std::vector<signed char>& vote, std::vector<unsigned char>& turned) {
  const std::size_t n = in.n;
  Patches patches(n);
  for (std::size_t i = 0; i < n; ++i) {
    const float* a = normals + 3 * i;
    for (int j = 0; j < std::min(in.k, kPatchLinks); ++j) {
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
  std::vector<std::uint32_t> label(n);
  std::vector<int> outward(keys.size(), 0), inward(keys.size(), 0);
  std::vector<int> patch_out(n, 0), patch_in(n, 0);
  for (std::size_t i = 0; i < n; ++i) {
    const auto r = label[i] = static_cast<std::uint32_t>(
        std::lower_bound(keys.begin(), keys.end(), key[i]) - keys.begin());
    const std::uint32_t root = patches.root(i);
    if (vote[i] > 0) ++outward[r], ++patch_out[root];
    if (vote[i] < 0) ++inward[r], ++patch_in[root];
  }
  std::size_t flipped = 0;
  for (std::size_t i = 0; i < n; ++i) {
    const std::uint32_t r = label[i], root = patches.root(i);
    if (inward[r] + outward[r] >= kMinVotes ? turn(inward[r], outward[r], kMinVotes)
                                            : turn(patch_in[root], patch_out[root], kMinVotes)) {
      turn_round(i, normals, vote, turned);
      ++flipped;
    }
  }
  return flipped;
}

// One pass over points, for what parts cannot separate (the two sides of a thin part, joined
// round its rim into one patch and one block): a point turns round when the votes of itself and
// its neighbours on its side say inward. All decisions are taken before any is applied.
std::size_t point_pass(const RayParityInput& in, float* normals, std::vector<signed char>& vote,
                       std::vector<unsigned char>& turned) {
  std::vector<std::uint32_t> turning;
  for (std::size_t i = 0; i < in.n; ++i) {
    const float* a = normals + 3 * i;
    int inward = vote[i] < 0, outward = vote[i] > 0;
    for (int j = 0; j < in.k; ++j) {
      const std::int32_t o = in.neighbours[i * in.k + j];
      if (o < 0) continue;
      const float* b = normals + 3 * std::size_t(o);
      if (a[0] * b[0] + a[1] * b[1] + a[2] * b[2] <= kSameSide) continue;
      inward += vote[o] < 0;
      outward += vote[o] > 0;
    }
    if (turn(inward, outward, kMinPointVotes)) turning.push_back(static_cast<std::uint32_t>(i));
  }
  for (std::uint32_t i : turning) turn_round(i, normals, vote, turned);
  return turning.size();
}

}  // namespace

std::size_t flip_inward_patches(const RayParityInput& in, float* normals, int num_threads,
                                ParityOutcome* outcome) {
  ParityOutcome none;
  ParityOutcome& out = outcome != nullptr ? *outcome : none;
  out = ParityOutcome{};
  if (in.n == 0) return 0;
  out.scattered = !(in.surface_noise < kMaxPointNoise * in.spacing);
  // Noise beyond the sampling spacing makes the occupied shell porous and the parity a coin toss.
  if (in.noise >= kMaxNoisePerSpacing * in.spacing && out.scattered) return 0;
  const OccupancyGrid grid(in.x, normals, in.local_spacing, in.n, kCellPerSpacing * in.spacing);
  std::vector<signed char> vote = cast_votes(in, grid, normals, num_threads);
  const auto decided = in.n - static_cast<std::size_t>(std::count(vote.begin(), vote.end(), 0));
  out.checked = true;
  out.decided = double(decided) / double(in.n);
  if (out.decided < kMinDecided) return 0;
  out.closed = true;
  // Repeated until a pass turns nothing: a part turned round can join a neighbouring patch and
  // so change the next pass's vote.
  std::vector<unsigned char> turned(in.n, 0);
  for (int pass = 0; pass < kPasses; ++pass)
    if (part_pass(in, grid, normals, vote, turned) == 0) break;
  if (!out.scattered)
    for (int pass = 0; pass < kPasses; ++pass)
      if (point_pass(in, normals, vote, turned) == 0) break;
  return static_cast<std::size_t>(std::count(turned.begin(), turned.end(), 1));
}

}  // namespace nglo::detail
