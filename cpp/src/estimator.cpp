#include "nglo_rt/estimator.hpp"
#include "estimator_impl.hpp"

#include <algorithm>
#include <cmath>
#include <mutex>
#include <stdexcept>
#include <string>
#include <vector>

#include "ngl_fit.hpp"
#include "ngl_gvo.hpp"
#include "nglo_rt/knn.hpp"
#include "normalise.hpp"
#include "orient.hpp"
#include "stopwatch.hpp"
#include "thread_pool.hpp"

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
  detail::check_side_options(o, n);
  if (o.tile_points != 0 && o.tile_points < kMinTilePoints)
    throw std::invalid_argument("tile_points must be 0 (never tile) or at least " +
                                std::to_string(kMinTilePoints) + ", got " +
                                std::to_string(o.tile_points));
}

}  // namespace

void detail::check_side_options(const EstimateOptions& o, std::size_t n) {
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
}

const char* side_rule_name(SideRule rule) {
  switch (rule) {
    case SideRule::Outward: return "outward";
    case SideRule::Up: return "up";
    case SideRule::Bulge: return "bulge";
    case SideRule::View: return "view";
    case SideRule::Direction: return "direction";
    case SideRule::Viewpoint: return "viewpoint";
    case SideRule::Inward: return "inward";
  }
  return "?";
}

Estimator::Impl::Scope::Scope(const Impl& impl, const std::function<bool()>& interrupted)
    : own_(impl.pool_mutex, std::try_to_lock) {
  if (!own_.owns_lock()) spare_ = std::make_unique<detail::ThreadPool>(impl.threads);
  context_.pool = own_.owns_lock() ? impl.pool.get() : spare_.get();
  context_.interrupted = interrupted;
  scope_.emplace(context_);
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
  std::vector<double> scaled =
      tiled ? std::vector<double>() : detail::scaled_to_unit_extent(points, n);

  const Impl::Scope scope(s, o.interrupted);
  if (tiled) {
    EstimateInfo info = s.estimate_tiled(points, n, o, normals, confidence);
    info.seconds.total = total.lap();
    return info;
  }

  const KnnIndex index(scaled.data(), n);  // shared by NGL and GVO
  scaled = std::vector<double>();          // the index keeps its own copy
  NglOptions ngl = s.options.ngl;
  ngl.seed = o.seed;
  // The ray check needs an inside: it serves the outward side (and tells Auto whether there is one).
  ngl.ray_parity = ngl.ray_parity && (o.orient == Orient::Auto || o.orient == Orient::Outward);
  EstimateInfo info;
  info.largest_tile = n;
  info.seconds.index = clock.lap();
  std::vector<float> coarse(s.gvo ? 3 * n : 0);
  if (s.gvo) {
    double gvo[2] = {0, 0};
    info.ngl = detail::ngl_then_gvo(index, ngl, s.threads, *s.gvo, coarse.data(), normals,
                                    confidence, gvo);
    info.seconds.gvo_fits = gvo[0];
    info.seconds.gvo_network = gvo[1];
  } else {
    info.ngl = detail::ngl_fit(index, ngl, s.threads, normals);
  }
  info.closed = info.ngl.parity_checked && info.ngl.parity_decided >= detail::kClosedDecided;
  info.parity_checked = info.ngl.parity_checked;
  info.rays_decided = info.ngl.parity_decided;
  detail::check_interrupt();
  clock.lap();
  detail::apply_side_rule(points, n, index, s.threads, o, normals, info,
                          s.gvo ? coarse.data() : nullptr);
  info.seconds.side = clock.lap();
  info.seconds.total = total.lap();
  return info;
}

TiledPlan Estimator::plan_tiles(const double* points, std::size_t n,
                                const EstimateOptions& o) const {
  float unused = 0;  // plan_tiles writes no normals
  check_request(points, n, o, &unused, nullptr, refine(), min_points());
  if (o.tile_points == 0 || n <= o.tile_points)
    throw std::invalid_argument("a tiled plan needs more points than tile_points (" +
                                std::to_string(o.tile_points) + "), got " + std::to_string(n) +
                                ": estimate the cloud whole");
  const Impl::Scope scope(*impl_, o.interrupted);
  return impl_->plan_tiles(points, n, o);
}

TileReport Estimator::estimate_tile(const TileJob& job, const double* points, std::size_t m,
                                    float* normals, float* confidence,
                                    const std::function<bool()>& interrupted) const {
  if (job.refine != refine())
    throw std::invalid_argument(std::string("the tile's plan was made ") +
                                (job.refine ? "with" : "without") +
                                " refine, this estimator runs " +
                                (refine() ? "with" : "without") + " it");
  check_request(points, m, EstimateOptions(), normals, confidence, refine(), min_points());
  std::vector<double> scaled = detail::scaled_to_unit_extent(points, m);
  const Impl::Scope scope(*impl_, interrupted);
  return impl_->estimate_tile(job, std::move(scaled), normals, confidence);
}

}  // namespace nglo
