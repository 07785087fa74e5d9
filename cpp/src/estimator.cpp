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
};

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
  const std::vector<double> scaled = detail::scaled_to_unit_extent(points, n);

  std::unique_lock<std::mutex> own(s.pool_mutex, std::try_to_lock);
  std::unique_ptr<detail::ThreadPool> spare;
  if (!own.owns_lock()) spare = std::make_unique<detail::ThreadPool>(s.threads);
  detail::RunContext context;
  context.pool = own.owns_lock() ? s.pool.get() : spare.get();
  context.interrupted = o.interrupted;
  detail::RunScope scope(context);

  const KnnIndex index(scaled.data(), n);  // shared by NGL and GVO
  NglOptions ngl = s.options.ngl;
  ngl.seed = o.seed;
  // The ray check needs an inside: it serves the outward side (and tells Auto whether there is one).
  ngl.ray_parity = ngl.ray_parity && (o.orient == Orient::Auto || o.orient == Orient::Outward);
  EstimateInfo info;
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
