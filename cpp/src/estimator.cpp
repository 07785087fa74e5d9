#include "nglo_rt/estimator.hpp"

#include <algorithm>
#include <cmath>
#include <mutex>
#include <stdexcept>
#include <string>
#include <vector>

#include "ngl_fit.hpp"
#include "nglo_rt/gvo.hpp"
#include "nglo_rt/knn.hpp"
#include "normalise.hpp"
#include "orient.hpp"
#include "sheets.hpp"
#include "stopwatch.hpp"
#include "thread_pool.hpp"
#include "tiles.hpp"

namespace nglo {

namespace {

constexpr std::size_t kNglMinPoints = 16;

void check_request(const double* points, std::size_t n, const EstimateOptions& o, float* normals,
                   float* confidence, bool refine, std::size_t min_points) {
  if (points == nullptr || normals == nullptr)
    throw std::invalid_argument("points or normals is a null pointer");
  if (n < min_points)
    throw std::invalid_argument("at least " + std::to_string(min_points) + " points are needed" +
                                (refine ? " (refine=false needs only 16)" : "") + ", got " +
                                std::to_string(n));
  if (confidence != nullptr && !refine)
    throw std::invalid_argument("confidence needs refine (it comes from GVO)");
  if (o.orient == Orient::Direction) {
    const double* v = o.direction;
    const double len = std::sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]);
    if (!std::isfinite(len) || !(len > 0))
      throw std::invalid_argument("the orientation direction must be a finite, non-zero vector");
  }
  if (o.orient == Orient::Viewpoint) {
    if (o.viewpoints == nullptr) throw std::invalid_argument("viewpoints is a null pointer");
    if (o.viewpoint_count != 1 && o.viewpoint_count != n)
      throw std::invalid_argument("viewpoints must be one position or one per point (" +
                                  std::to_string(n) + "), got " +
                                  std::to_string(o.viewpoint_count));
    for (std::size_t i = 0; i < 3 * o.viewpoint_count; ++i)
      if (!std::isfinite(o.viewpoints[i]))
        throw std::invalid_argument("viewpoints contain a non-finite value at row " +
                                    std::to_string(i / 3));
  }
  if (o.tile_points != 0 && o.tile_points < kMinTilePoints)
    throw std::invalid_argument("tile_points must be 0 (never tile) or at least " +
                                std::to_string(kMinTilePoints) + ", got " +
                                std::to_string(o.tile_points));
}

// Tiling: the whole-cloud sample has at most this many points (it decides whether the cloud is
// closed and which side of each group of tiles is outward, and sets the tiles' margins).
constexpr std::size_t kSamplePoints = 200000;
// A tile's margin covers this many neighbours of the full cloud (GVO's largest scale) ...
constexpr std::size_t kMarginNeighbours = 512;
// ... at the 90th percentile of the sample's points in the tile, times this factor.
constexpr double kMarginFactor = 1.0;
constexpr double kMarginQuantile = 0.9;
constexpr std::size_t kMarginMinSamples = 16;  // fewer in a tile: the whole sample's value

double quantile(std::vector<float> v, double q) {
  if (v.empty()) return 0;
  const auto k = static_cast<std::size_t>(q * double(v.size() - 1));
  std::nth_element(v.begin(), v.begin() + k, v.end());
  return v[k];
}

}  // namespace

const char* side_rule_name(SideRule rule) {
  switch (rule) {
    case SideRule::Outward: return "outward";
    case SideRule::Up: return "up";
    case SideRule::Bulge: return "bulge";
    case SideRule::View: return "view";
    case SideRule::Direction: return "direction";
    case SideRule::Viewpoint: return "viewpoint";
  }
  return "?";
}

struct Estimator::Impl {
  EstimatorOptions options;
  int threads = 1;
  std::unique_ptr<GvoRefiner> gvo;
  // One pool serves one call at a time; a concurrent call starts its own for its duration.
  mutable std::mutex pool_mutex;
  std::unique_ptr<detail::ThreadPool> pool;

  // n > o.tile_points: tile by tile (docs/design.md, "Tiles"); runs in the caller's RunScope.
  EstimateInfo estimate_tiled(const double* points, std::size_t n, const EstimateOptions& o,
                              float* normals, float* confidence) const;
};

namespace {

void add_seconds(NglSeconds& sum, const NglSeconds& s) {
  sum.neighbours += s.neighbours;
  sum.queries += s.queries;
  sum.fit += s.fit;
  sum.field += s.field;
  sum.side += s.side;
}

}  // namespace

EstimateInfo Estimator::Impl::estimate_tiled(const double* points, std::size_t n,
                                             const EstimateOptions& o, float* normals,
                                             float* confidence) const {
  detail::Stopwatch clock;
  if (n > std::size_t(UINT32_MAX))
    throw std::invalid_argument("tiled estimation takes at most 2^32 - 1 points, got " +
                                std::to_string(n));
  // The checks scaled_to_unit_extent makes, without its copy (each tile is scaled on its own).
  double lo[3], hi[3];
  detail::checked_extent(points, n, lo, hi);
  EstimateInfo info;
  NglSeconds ngl_seconds;
  const detail::TilePlan plan = detail::plan_tiles(points, n, o.tile_points);
  const std::size_t tiles = plan.count();
  info.tiles = tiles;
  // Auto and Outward need an inside: the whole-cloud sample's NGL field (with its outward vote
  // and ray check) says whether there is one and which side of each group of tiles faces out.
  const bool inside_rule = o.orient == Orient::Auto || o.orient == Orient::Outward;

  const std::vector<std::uint32_t> sample =
      detail::sample_points(n, std::min(kSamplePoints, o.tile_points));
  const std::size_t ns = sample.size();
  std::vector<float> sample_normals(inside_rule ? 3 * ns : 0);
  std::vector<float> reach(ns);  // distance to the full cloud's kMarginNeighbours-th neighbour
  {
    std::vector<double> xs(3 * ns);
    for (std::size_t j = 0; j < ns; ++j)
      for (int d = 0; d < 3; ++d) xs[3 * j + d] = points[3 * std::size_t(sample[j]) + d];
    int e = 0;
    const std::vector<double> scaled = detail::scaled_to_unit_extent(xs.data(), ns, &e);
    std::vector<double>().swap(xs);
    const KnnIndex index(scaled.data(), ns);
    // The sample's k-th neighbour stands for the cloud's (k * n / ns)-th.
    const auto k = static_cast<std::size_t>(std::clamp<double>(
        std::ceil(double(kMarginNeighbours) * double(ns) / double(n)), 1.0, double(ns - 1)));
    index.visit_self(k + 1, threads, [&](std::size_t i, const std::int64_t*, const float* dist) {
      reach[i] = static_cast<float>(std::ldexp(double(dist[k]), e));
    });
    if (inside_rule) {
      NglOptions ngl = options.ngl;
      ngl.seed = detail::tile_seed(o.seed, 0);
      info.ngl = detail::ngl_fit(index, ngl, threads, sample_normals.data());
      add_seconds(ngl_seconds, info.ngl.seconds);
      info.closed =
          info.ngl.parity_checked && info.ngl.parity_decided >= detail::kClosedDecided;
      info.parity_checked = info.ngl.parity_checked;
      info.rays_decided = info.ngl.parity_decided;
    }
  }
  // Each tile's margin: from the sample points it owns (sparser regions get wider margins).
  std::vector<std::uint32_t> sample_tile(ns);
  std::vector<double> margin(tiles);
  {
    const double whole = kMarginFactor * quantile(reach, kMarginQuantile);
    std::vector<float> own_reach;
    for (std::size_t t = 0; t < tiles; ++t) {
      own_reach.clear();
      for (std::size_t k = plan.begin[t]; k < plan.begin[t + 1]; ++k) {
        const auto it = std::lower_bound(sample.begin(), sample.end(), plan.order[k]);
        if (it == sample.end() || *it != plan.order[k]) continue;
        const auto j = static_cast<std::size_t>(it - sample.begin());
        sample_tile[j] = static_cast<std::uint32_t>(t);
        own_reach.push_back(reach[j]);
      }
      margin[t] = own_reach.size() >= kMarginMinSamples
                      ? kMarginFactor * quantile(own_reach, kMarginQuantile)
                      : whole;
    }
  }
  info.seconds.index = clock.lap();

  // Under direction and viewpoint rules, and for open clouds under Auto, each tile's sheets are
  // made consistent (the whole cloud's sheet pass, tile by tile; the tiles then agree below).
  const bool sheets = o.orient == Orient::Direction || o.orient == Orient::Viewpoint ||
                      (o.orient == Orient::Auto && info.parity_checked && !info.closed);
  detail::TileAgreement agreement;
  struct Pending {  // a margin point whose owner comes later: its normal in this tile
    std::uint32_t point, tile, owner;
    float normal[3];
  };
  std::vector<Pending> pending;
  std::size_t sheet_turned = 0, tile_points_total = 0;
  std::vector<std::uint32_t> margin_point, margin_owner;
  auto dot = [](const float* a, const float* b) {
    return double(a[0]) * b[0] + double(a[1]) * b[1] + double(a[2]) * b[2];
  };
  for (std::size_t t = 0; t < tiles; ++t) {
    detail::check_interrupt();
    detail::Stopwatch tile_clock;
    detail::tile_margin(plan, points, t, margin[t], margin_point, margin_owner);
    const std::size_t own = plan.size(t), m = own + margin_point.size();
    const std::uint32_t* own_index = &plan.order[plan.begin[t]];
    auto at = [&](std::size_t k) -> std::size_t {
      return k < own ? own_index[k] : margin_point[k - own];
    };
    std::vector<double> x(3 * m);
    for (std::size_t k = 0; k < m; ++k)
      for (int d = 0; d < 3; ++d) x[3 * k + d] = points[3 * at(k) + d];
    const std::vector<double> scaled = detail::scaled_to_unit_extent(x.data(), m);
    std::vector<double>().swap(x);
    const KnnIndex index(scaled.data(), m);
    info.seconds.index += tile_clock.lap();
    NglOptions ngl = options.ngl;
    ngl.seed = detail::tile_seed(o.seed, t + 1);
    // No ray check on a tile: it is an open piece of the cloud, and patches its rays judged
    // through the cut faces came out inside-out (1.1 % of a 500k-point noisy torus in 8 tiles,
    // none untiled). The whole-cloud sample's check still decides closed and outward.
    ngl.ray_parity = false;
    std::vector<float> field(3 * m);
    add_seconds(ngl_seconds, detail::ngl_fit(index, ngl, threads, field.data()).seconds);
    std::vector<float> refined, tile_confidence;
    float* tile_normals = field.data();
    if (gvo) {
      refined.resize(3 * m);
      if (confidence != nullptr) tile_confidence.resize(m);
      double g[2] = {0, 0};
      gvo->refine(index, field.data(), refined.data(),
                  confidence != nullptr ? tile_confidence.data() : nullptr, g);
      info.seconds.gvo_fits += g[0];
      info.seconds.gvo_network += g[1];
      std::vector<float>().swap(field);
      tile_normals = refined.data();
    }
    if (sheets) {
      std::size_t turned = 0;
      detail::make_sheets_consistent(index, threads, tile_normals, &turned);
      sheet_turned += turned;
    }
    tile_points_total += m;
    info.largest_tile = std::max(info.largest_tile, m);
    for (std::size_t k = 0; k < own; ++k) {
      const std::size_t i = own_index[k];
      for (int d = 0; d < 3; ++d) normals[3 * i + d] = tile_normals[3 * k + d];
      if (confidence != nullptr) confidence[i] = tile_confidence[k];
    }
    for (std::size_t k = own; k < m; ++k) {
      const std::uint32_t i = margin_point[k - own], u = margin_owner[k - own];
      const float* v = tile_normals + 3 * k;
      if (u < t) {
        agreement[{u, static_cast<std::uint32_t>(t)}] += dot(v, normals + 3 * std::size_t(i));
      } else {
        pending.push_back({i, static_cast<std::uint32_t>(t), u, {v[0], v[1], v[2]}});
      }
    }
  }
  for (const Pending& p : pending)
    agreement[{p.tile, p.owner}] += dot(p.normal, normals + 3 * std::size_t(p.point));
  std::vector<Pending>().swap(pending);
  detail::check_interrupt();
  clock.lap();  // the tiles' stages are counted above

  std::vector<std::uint32_t> component;
  std::vector<signed char> sign = detail::reconcile_tiles(plan, agreement, component);
  if (inside_rule) {  // each group of agreeing tiles faces the sample's side
    const std::uint32_t groups = *std::max_element(component.begin(), component.end()) + 1;
    std::vector<double> vote(groups, 0.0);
    for (std::size_t j = 0; j < ns; ++j) {
      const std::uint32_t t = sample_tile[j];
      vote[component[t]] +=
          sign[t] * dot(normals + 3 * std::size_t(sample[j]), &sample_normals[3 * j]);
    }
    for (std::size_t t = 0; t < tiles; ++t)
      if (vote[component[t]] < 0) sign[t] = static_cast<signed char>(-sign[t]);
  }
  std::size_t turned = 0;
  for (std::size_t t = 0; t < tiles; ++t) {
    if (sign[t] > 0) continue;
    for (std::size_t k = plan.begin[t]; k < plan.begin[t + 1]; ++k) {
      float* v = normals + 3 * std::size_t(plan.order[k]);
      for (int d = 0; d < 3; ++d) v[d] = -v[d];
    }
    turned += plan.size(t);
  }
  info.tiles_turned = double(turned) / double(n);
  info.sheet_turned = sheets ? double(sheet_turned) / double(tile_points_total) : 0.0;
  detail::apply_tiled_side_rule(points, n, o, normals, info);
  if (info.side == SideRule::Bulge) {  // a single view? its layers, seen in the sample
    std::vector<double> xs(3 * ns);
    for (std::size_t j = 0; j < ns; ++j)
      for (int d = 0; d < 3; ++d) xs[3 * j + d] = points[3 * std::size_t(sample[j]) + d];
    const KnnIndex layers(detail::scaled_to_unit_extent(xs.data(), ns).data(), ns);
    detail::face_single_view(layers, threads, normals, n, info);
  }
  info.ngl.seconds = ngl_seconds;
  info.seconds.side = clock.lap();
  return info;
}

Estimator::Estimator(const EstimatorOptions& options) : impl_(new Impl) {
  Impl& s = *impl_;
  s.options = options;
  s.threads = resolve_threads(options.num_threads);
  if (options.refine) {
    GvoOptions g;
    g.model_dir = options.model_dir;
    g.onnxruntime_library = options.onnxruntime_library;
    s.gvo = std::make_unique<GvoRefiner>(g, s.threads);
  }
  s.pool = std::make_unique<detail::ThreadPool>(s.threads);
}

Estimator::~Estimator() = default;

int Estimator::num_threads() const { return impl_->threads; }
bool Estimator::refine() const { return impl_->gvo != nullptr; }
std::size_t Estimator::min_points() const {
  return impl_->gvo ? std::max(kNglMinPoints, impl_->gvo->min_points()) : kNglMinPoints;
}

EstimateInfo Estimator::estimate(const double* points, std::size_t n, const EstimateOptions& o,
                                 float* normals, float* confidence) const {
  const Impl& s = *impl_;
  detail::Stopwatch clock, total;
  check_request(points, n, o, normals, confidence, refine(), min_points());
  const bool tiled = o.tile_points != 0 && n > o.tile_points;
  const std::vector<double> scaled =
      tiled ? std::vector<double>() : detail::scaled_to_unit_extent(points, n);

  std::unique_lock<std::mutex> own(s.pool_mutex, std::try_to_lock);
  std::unique_ptr<detail::ThreadPool> spare;
  if (!own.owns_lock()) spare = std::make_unique<detail::ThreadPool>(s.threads);
  detail::RunContext context;
  context.pool = own.owns_lock() ? s.pool.get() : spare.get();
  context.interrupted = o.interrupted;
  detail::RunScope scope(context);
  if (tiled) {
    EstimateInfo info = s.estimate_tiled(points, n, o, normals, confidence);
    info.seconds.total = total.lap();
    return info;
  }

  const KnnIndex index(scaled.data(), n);  // shared by NGL and GVO
  NglOptions ngl = s.options.ngl;
  ngl.seed = o.seed;
  // The ray check needs an inside: it serves the outward side (and tells Auto whether there is one).
  ngl.ray_parity = ngl.ray_parity && (o.orient == Orient::Auto || o.orient == Orient::Outward);
  EstimateInfo info;
  info.largest_tile = n;
  info.seconds.index = clock.lap();
  std::vector<float> coarse(s.gvo ? 3 * n : 0);
  float* field = s.gvo ? coarse.data() : normals;
  info.ngl = detail::ngl_fit(index, ngl, s.threads, field);
  info.closed = info.ngl.parity_checked && info.ngl.parity_decided >= detail::kClosedDecided;
  info.parity_checked = info.ngl.parity_checked;
  info.rays_decided = info.ngl.parity_decided;
  clock.lap();
  if (s.gvo) {
    double gvo[2] = {0, 0};
    s.gvo->refine(index, coarse.data(), normals, confidence, gvo);
    info.seconds.gvo_fits = gvo[0];
    info.seconds.gvo_network = gvo[1];
  }
  detail::check_interrupt();
  clock.lap();
  detail::apply_side_rule(points, n, index, s.threads, o, normals, info);
  info.seconds.side = clock.lap();
  info.seconds.total = total.lap();
  return info;
}

}  // namespace nglo
