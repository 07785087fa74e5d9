// The tiled path's three steps (nglo_rt/tiled.hpp; docs/design.md, "Tiles"): the plan, one tile's
// estimate and the reconciliation, and Estimator::estimate's use of them in turn.
#include <algorithm>
#include <cmath>
#include <cstring>
#include <map>
#include <stdexcept>
#include <string>
#include <vector>

#include "estimator_impl.hpp"
#include "ngl_fit.hpp"
#include "ngl_gvo.hpp"
#include "nglo_rt/knn.hpp"
#include "nglo_rt/tiled.hpp"
#include "normalise.hpp"
#include "orient.hpp"
#include "sheets.hpp"
#include "stopwatch.hpp"
#include "tiles.hpp"

namespace nglo {

namespace {

// The whole-cloud sample has at most this many points (it decides whether the cloud is closed
// and which side of each group of tiles is outward, and sets the tiles' margins).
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

void add_seconds(NglSeconds& sum, const NglSeconds& s) {
  sum.neighbours += s.neighbours;
  sum.queries += s.queries;
  sum.fit += s.fit;
  sum.field += s.field;
  sum.side += s.side;
}

double dot(const float* a, const float* b) {
  return double(a[0]) * b[0] + double(a[1]) * b[1] + double(a[2]) * b[2];
}

}  // namespace

struct TiledPlan::Data {
  std::size_t n = 0;
  std::uint64_t seed = 0;
  Orient orient = Orient::Auto;
  std::size_t tile_points = 0;
  bool refine = true;
  // Auto and Outward need an inside: the whole-cloud sample's NGL field (with its outward vote
  // and ray check) says whether there is one and which side of each group of tiles faces out.
  bool inside_rule = false;
  bool sheets = false;  // each tile makes its sheets consistent
  bool inward = false;  // Auto: the cloud is a scene seen from within (orient.hpp, auto_side)
  detail::TilePlan tiles;
  std::vector<double> margin;               // per tile
  std::vector<std::uint32_t> sample;        // the whole-cloud sample, ascending
  std::vector<std::uint32_t> sample_tile;   // the tile owning each sample point
  std::vector<float> sample_normals;        // inside_rule: the sample's NGL normals
  EstimateInfo info;                        // the sample's decisions; seconds.index: planning
};

struct detail::TiledPlanAccess {
  static const std::shared_ptr<const TiledPlan::Data>& data(const TiledPlan& plan) {
    return plan.data_;
  }
  static TiledPlan make(std::shared_ptr<const TiledPlan::Data> data) {
    TiledPlan plan;
    plan.data_ = std::move(data);
    return plan;
  }
};

TiledPlan::TiledPlan() : data_(std::make_shared<const Data>()) {}
TiledPlan::~TiledPlan() = default;
TiledPlan::TiledPlan(const TiledPlan&) = default;
TiledPlan& TiledPlan::operator=(const TiledPlan&) = default;

std::size_t TiledPlan::points() const { return data_->n; }
std::size_t TiledPlan::tiles() const { return data_->n ? data_->tiles.count() : 0; }
const EstimateInfo& TiledPlan::info() const { return data_->info; }

TileJob TiledPlan::job(std::size_t tile) const {
  if (tile >= tiles())
    throw std::invalid_argument("tile " + std::to_string(tile) + " is not in the plan (" +
                                std::to_string(tiles()) + " tiles)");
  TileJob j;
  j.tile = tile;
  j.seed = detail::tile_seed(data_->seed, tile + 1);
  j.sheets = data_->sheets;
  j.refine = data_->refine;
  return j;
}

std::size_t TiledPlan::own_points(std::size_t tile) const {
  job(tile);  // checks the index
  return data_->tiles.size(tile);
}

void TiledPlan::tile_rows(std::size_t tile, const double* points, std::vector<std::uint32_t>& own,
                          std::vector<std::uint32_t>& margin) const {
  job(tile);  // checks the index
  if (points == nullptr) throw std::invalid_argument("points is a null pointer");
  const Data& d = *data_;
  own.assign(d.tiles.order.begin() + std::ptrdiff_t(d.tiles.begin[tile]),
             d.tiles.order.begin() + std::ptrdiff_t(d.tiles.begin[tile + 1]));
  std::vector<std::uint32_t> owner;
  detail::tile_margin(d.tiles, points, tile, d.margin[tile], margin, owner);
}

TiledPlan Estimator::Impl::plan_tiles(const double* points, std::size_t n,
                                      const EstimateOptions& o) const {
  detail::Stopwatch clock;
  if (n > std::size_t(UINT32_MAX))
    throw std::invalid_argument("tiled estimation takes at most 2^32 - 1 points, got " +
                                std::to_string(n));
  // The checks scaled_to_unit_extent makes, without its copy (each tile is scaled on its own).
  double lo[3], hi[3];
  detail::checked_extent(points, n, lo, hi);
  auto data = std::make_shared<TiledPlan::Data>();
  TiledPlan::Data& d = *data;
  d.n = n;
  d.seed = o.seed;
  d.orient = o.orient;
  d.tile_points = o.tile_points;
  d.refine = gvo != nullptr;
  EstimateInfo& info = d.info;
  d.tiles = detail::plan_tiles(points, n, o.tile_points);
  const std::size_t tiles = d.tiles.count();
  info.tiles = tiles;
  d.inside_rule = o.orient == Orient::Auto || o.orient == Orient::Outward;

  d.sample = detail::sample_points(n, std::min(kSamplePoints, o.tile_points));
  const std::vector<std::uint32_t>& sample = d.sample;
  const std::size_t ns = sample.size();
  d.sample_normals.resize(d.inside_rule ? 3 * ns : 0);
  std::vector<float> reach(ns);  // distance to the full cloud's kMarginNeighbours-th neighbour
  // What Auto does with NGL's outward side (decided on the sample).
  detail::AutoSide auto_side = detail::AutoSide::Outward;
  {
    std::vector<double> xs(3 * ns);
    for (std::size_t j = 0; j < ns; ++j)
      for (int k = 0; k < 3; ++k) xs[3 * j + k] = points[3 * std::size_t(sample[j]) + k];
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
    if (d.inside_rule) {
      NglOptions ngl = options.ngl;
      ngl.seed = detail::tile_seed(o.seed, 0);
      info.ngl = detail::ngl_fit(index, ngl, threads, d.sample_normals.data());
      info.closed =
          info.ngl.parity_checked && info.ngl.parity_decided >= detail::kClosedDecided;
      info.parity_checked = info.ngl.parity_checked;
      info.rays_decided = info.ngl.parity_decided;
      if (o.orient == Orient::Auto)
        auto_side = detail::auto_side(index, threads, d.sample_normals.data(), info);
    }
  }
  // Each tile's margin: from the sample points it owns (sparser regions get wider margins).
  d.sample_tile.resize(ns);
  d.margin.resize(tiles);
  {
    const double whole = kMarginFactor * quantile(reach, kMarginQuantile);
    std::vector<float> own_reach;
    const detail::TilePlan& plan = d.tiles;
    for (std::size_t t = 0; t < tiles; ++t) {
      own_reach.clear();
      for (std::size_t k = plan.begin[t]; k < plan.begin[t + 1]; ++k) {
        const auto it = std::lower_bound(sample.begin(), sample.end(), plan.order[k]);
        if (it == sample.end() || *it != plan.order[k]) continue;
        const auto j = static_cast<std::size_t>(it - sample.begin());
        d.sample_tile[j] = static_cast<std::uint32_t>(t);
        own_reach.push_back(reach[j]);
      }
      d.margin[t] = own_reach.size() >= kMarginMinSamples
                        ? kMarginFactor * quantile(own_reach, kMarginQuantile)
                        : whole;
    }
  }
  // Under direction and viewpoint rules, and for open clouds under Auto, each tile's sheets are
  // made consistent (the whole cloud's sheet pass, tile by tile; the tiles then agree).
  d.sheets = o.orient == Orient::Direction || o.orient == Orient::Viewpoint ||
             (o.orient == Orient::Auto && auto_side == detail::AutoSide::Open);
  d.inward = o.orient == Orient::Auto && auto_side == detail::AutoSide::Inward;
  info.seconds.index = clock.lap();
  return detail::TiledPlanAccess::make(std::move(data));
}

TileReport Estimator::Impl::estimate_tile(const TileJob& job, std::vector<double> scaled,
                                          float* normals, float* confidence) const {
  detail::Stopwatch clock;
  TileReport report;
  const std::size_t m = scaled.size() / 3;
  report.points = m;
  const KnnIndex index(scaled.data(), m);
  std::vector<double>().swap(scaled);
  report.index = clock.lap();
  NglOptions ngl = options.ngl;
  ngl.seed = job.seed;
  // No ray check on a tile: it is an open piece of the cloud, and patches its rays judged
  // through the cut faces came out inside-out (1.1 % of a 500k-point noisy torus in 8 tiles,
  // none untiled). The whole-cloud sample's check still decides closed and outward.
  ngl.ray_parity = false;
  if (gvo) {
    std::vector<float> field(3 * m);
    double g[2] = {0, 0};
    report.ngl = detail::ngl_then_gvo(index, ngl, threads, *gvo, field.data(), normals,
                                      confidence, g).seconds;
    report.gvo_fits = g[0];
    report.gvo_network = g[1];
  } else {
    report.ngl = detail::ngl_fit(index, ngl, threads, normals).seconds;
  }
  if (job.sheets) detail::make_sheets_consistent(index, threads, normals, &report.sheet_turned);
  return report;
}

namespace {

// The reconciliation's state: the tiles' own normals written into the output as they come, their
// margins taken in tile order (a tile that comes early waits for the ones before it), so the
// overlap sums run in one order whatever the order of arrival.
class Collector {
 public:
  Collector(std::shared_ptr<const TiledPlan::Data> plan, const double* points, float* normals,
            float* confidence)
      : plan_(std::move(plan)), points_(points), normals_(normals), confidence_(confidence),
        added_() {
    if (points == nullptr || normals == nullptr)
      throw std::invalid_argument("points or normals is a null pointer");
    if (plan_->n == 0) throw std::invalid_argument("the plan is empty");
    added_.assign(plan_->tiles.count(), 0);
    if (confidence != nullptr && !plan_->refine)
      throw std::invalid_argument("confidence needs refine (it comes from GVO)");
  }

  std::size_t added() const { return count_; }

  void add(std::size_t t, const float* tile_normals, std::size_t m, const float* own_confidence,
           const TileReport& report, std::vector<std::uint32_t> margin_point,
           std::vector<std::uint32_t> margin_owner) {
    const detail::TilePlan& plan = plan_->tiles;
    const std::size_t own = plan.size(t);
    if (m != own + margin_point.size())
      throw std::invalid_argument("tile " + std::to_string(t) + " has " +
                                  std::to_string(own + margin_point.size()) +
                                  " rows (its own points and margin), got " + std::to_string(m));
    if (tile_normals == nullptr) throw std::invalid_argument("normals is a null pointer");
    if ((confidence_ != nullptr) != (own_confidence != nullptr))
      throw std::invalid_argument(confidence_ != nullptr
                                      ? "this reconciliation writes a confidence: give each tile's"
                                      : "this reconciliation writes no confidence: give none");
    const std::uint32_t* own_index = &plan.order[plan.begin[t]];
    for (std::size_t k = 0; k < own; ++k) {
      const std::size_t i = own_index[k];
      for (int d = 0; d < 3; ++d) normals_[3 * i + d] = tile_normals[3 * k + d];
      if (confidence_ != nullptr) confidence_[i] = own_confidence[k];
    }
    added_[t] = 1;
    ++count_;
    index_seconds_ += report.index;
    gvo_fits_ += report.gvo_fits;
    gvo_network_ += report.gvo_network;
    add_seconds(ngl_seconds_, report.ngl);
    sheet_turned_ += report.sheet_turned;
    tile_points_total_ += m;
    largest_tile_ = std::max(largest_tile_, m);
    Margin& w = waiting_[t];
    w.normals.assign(tile_normals + 3 * own, tile_normals + 3 * m);
    w.point = std::move(margin_point);
    w.owner = std::move(margin_owner);
    while (!waiting_.empty() && waiting_.begin()->first == next_) {
      take(next_, waiting_.begin()->second);
      waiting_.erase(waiting_.begin());
      ++next_;
    }
  }

  bool has(std::size_t t) const { return added_[t] != 0; }

  EstimateInfo finish(const EstimateOptions& o, int threads, double plan_and_tiles) {
    detail::Stopwatch clock;
    const TiledPlan::Data& p = *plan_;
    const detail::TilePlan& plan = p.tiles;
    const std::size_t tiles = plan.count(), n = p.n;
    if (count_ != tiles)
      throw std::invalid_argument("the reconciliation needs every tile: " +
                                  std::to_string(count_) + " of " + std::to_string(tiles) +
                                  " were added");
    if (o.seed != p.seed || o.orient != p.orient || o.tile_points != p.tile_points)
      throw std::invalid_argument(
          "the options (seed, orient, tile_points) differ from those the plan was made with");
    detail::check_side_options(o, n);
    for (const Pending& q : pending_)
      agreement_[{q.tile, q.owner}] += dot(q.normal, normals_ + 3 * std::size_t(q.point));
    std::vector<Pending>().swap(pending_);
    detail::check_interrupt();

    EstimateInfo info = p.info;
    std::vector<std::uint32_t> component;
    std::vector<signed char> sign = detail::reconcile_tiles(plan, agreement_, component);
    const std::vector<std::uint32_t>& sample = p.sample;
    const std::size_t ns = sample.size();
    if (p.inside_rule) {  // each group of agreeing tiles faces the sample's side
      const std::uint32_t groups = *std::max_element(component.begin(), component.end()) + 1;
      std::vector<double> vote(groups, 0.0);
      for (std::size_t j = 0; j < ns; ++j) {
        const std::uint32_t t = p.sample_tile[j];
        vote[component[t]] +=
            sign[t] * dot(normals_ + 3 * std::size_t(sample[j]), &p.sample_normals[3 * j]);
      }
      for (std::size_t t = 0; t < tiles; ++t)
        if (vote[component[t]] < 0) sign[t] = static_cast<signed char>(-sign[t]);
    }
    std::size_t turned = 0;
    for (std::size_t t = 0; t < tiles; ++t) {
      if (sign[t] > 0) continue;
      for (std::size_t k = plan.begin[t]; k < plan.begin[t + 1]; ++k) {
        float* v = normals_ + 3 * std::size_t(plan.order[k]);
        for (int d = 0; d < 3; ++d) v[d] = -v[d];
      }
      turned += plan.size(t);
    }
    info.largest_tile = largest_tile_;
    info.tiles_turned = double(turned) / double(n);
    info.sheet_turned = p.sheets ? double(sheet_turned_) / double(tile_points_total_) : 0.0;
    const detail::AutoSide side = p.inward   ? detail::AutoSide::Inward
                                  : p.sheets ? detail::AutoSide::Open
                                             : detail::AutoSide::Outward;
    detail::apply_tiled_side_rule(points_, n, o, normals_, info, side);
    if (o.orient == Orient::Viewpoint) {  // grazing normals, tile by tile with their margins
      std::size_t settled = 0;
      std::vector<std::uint32_t> rows, margin, owner;
      std::vector<double> xyz;
      for (std::size_t t = 0; t < tiles; ++t) {
        rows.assign(plan.order.begin() + std::ptrdiff_t(plan.begin[t]),
                    plan.order.begin() + std::ptrdiff_t(plan.begin[t + 1]));
        detail::tile_margin(plan, points_, t, p.margin[t], margin, owner);
        const std::size_t own = rows.size();
        rows.insert(rows.end(), margin.begin(), margin.end());
        xyz.resize(3 * rows.size());
        for (std::size_t j = 0; j < rows.size(); ++j)
          for (int d = 0; d < 3; ++d) xyz[3 * j + d] = points_[3 * std::size_t(rows[j]) + d];
        const KnnIndex index(xyz.data(), rows.size());
        settled += detail::settle_grazing(index, rows.data(), own, threads, points_, o, normals_);
        detail::check_interrupt();
      }
      info.turned += double(settled) / double(n);
    }
    if (info.side == SideRule::Bulge) {  // a single view? its layers, seen in the sample
      std::vector<double> xs(3 * ns);
      for (std::size_t j = 0; j < ns; ++j)
        for (int d = 0; d < 3; ++d) xs[3 * j + d] = points_[3 * std::size_t(sample[j]) + d];
      const KnnIndex layers(detail::scaled_to_unit_extent(xs.data(), ns).data(), ns);
      detail::face_single_view(layers, threads, normals_, n, info);
    }
    NglSeconds ngl_seconds = p.info.ngl.seconds;
    add_seconds(ngl_seconds, ngl_seconds_);
    info.ngl.seconds = ngl_seconds;
    info.seconds.index = p.info.seconds.index + index_seconds_;
    info.seconds.gvo_fits = gvo_fits_;
    info.seconds.gvo_network = gvo_network_;
    info.seconds.side = clock.lap();
    info.seconds.total = plan_and_tiles + info.seconds.side;
    return info;
  }

  // The seconds of the plan and the tiles' stages, for seconds.total of a reconciliation alone.
  double stage_seconds() const {
    const NglSeconds& a = plan_->info.ngl.seconds;
    const NglSeconds& b = ngl_seconds_;
    return plan_->info.seconds.index + index_seconds_ + gvo_fits_ + gvo_network_ + a.neighbours +
           a.queries + a.fit + a.field + a.side + b.neighbours + b.queries + b.fit + b.field +
           b.side;
  }

 private:
  struct Margin {  // a tile's margin rows: the cloud's point, its owner, this tile's normal
    std::vector<float> normals;
    std::vector<std::uint32_t> point, owner;
  };
  struct Pending {  // a margin point whose owner comes later: its normal in this tile
    std::uint32_t point, tile, owner;
    float normal[3];
  };

  // Tile t's margin, once every tile before it is in: points owned by an earlier tile add to
  // that pair's agreement now, the others when every tile is in.
  void take(std::size_t t, const Margin& w) {
    for (std::size_t k = 0; k < w.point.size(); ++k) {
      const std::uint32_t i = w.point[k], u = w.owner[k];
      const float* v = &w.normals[3 * k];
      if (u < t) {
        agreement_[{u, static_cast<std::uint32_t>(t)}] += dot(v, normals_ + 3 * std::size_t(i));
      } else {
        pending_.push_back({i, static_cast<std::uint32_t>(t), u, {v[0], v[1], v[2]}});
      }
    }
  }

  std::shared_ptr<const TiledPlan::Data> plan_;
  const double* points_;
  float* normals_;
  float* confidence_;
  std::vector<char> added_;
  std::size_t count_ = 0, next_ = 0;
  std::map<std::size_t, Margin> waiting_;
  detail::TileAgreement agreement_;
  std::vector<Pending> pending_;
  std::size_t sheet_turned_ = 0, tile_points_total_ = 0, largest_tile_ = 0;
  double index_seconds_ = 0, gvo_fits_ = 0, gvo_network_ = 0;
  NglSeconds ngl_seconds_;
};

}  // namespace

struct TileReconciler::State {
  TiledPlan plan;
  const double* points;
  Collector collector;
};

TileReconciler::TileReconciler(const TiledPlan& plan, const double* points, float* normals,
                               float* confidence)
    : state_(new State{plan, points, Collector(detail::TiledPlanAccess::data(plan), points, normals, confidence)}) {}

TileReconciler::~TileReconciler() = default;

std::size_t TileReconciler::added() const { return state_->collector.added(); }

void TileReconciler::add(std::size_t tile, const float* normals, std::size_t m,
                         const float* own_confidence, const TileReport& report) {
  Collector& c = state_->collector;
  const TiledPlan& plan = state_->plan;
  plan.job(tile);  // checks the index
  if (c.has(tile))
    throw std::invalid_argument("tile " + std::to_string(tile) + " was added already");
  std::vector<std::uint32_t> point, owner;
  const TiledPlan::Data& d = *detail::TiledPlanAccess::data(plan);
  detail::tile_margin(d.tiles, state_->points, tile, d.margin[tile], point, owner);
  c.add(tile, normals, m, own_confidence, report, std::move(point), std::move(owner));
}

EstimateInfo TileReconciler::finish(const Estimator& estimator, const EstimateOptions& options) {
  const Estimator::Impl& impl = *estimator.impl_;
  const Estimator::Impl::Scope scope(impl, options.interrupted);
  Collector& c = state_->collector;
  return c.finish(options, impl.threads, c.stage_seconds());
}

EstimateInfo Estimator::Impl::estimate_tiled(const double* points, std::size_t n,
                                             const EstimateOptions& o, float* normals,
                                             float* confidence) const {
  const TiledPlan plan = plan_tiles(points, n, o);
  const TiledPlan::Data& d = *detail::TiledPlanAccess::data(plan);
  Collector collector(detail::TiledPlanAccess::data(plan), points, normals, confidence);
  std::vector<std::uint32_t> point, owner;
  std::vector<float> tile_normals, tile_confidence;
  detail::Stopwatch clock;
  for (std::size_t t = 0; t < d.tiles.count(); ++t) {
    detail::check_interrupt();
    detail::tile_margin(d.tiles, points, t, d.margin[t], point, owner);
    const std::size_t own = d.tiles.size(t), m = own + point.size();
    const std::uint32_t* own_index = &d.tiles.order[d.tiles.begin[t]];
    std::vector<double> x(3 * m);
    for (std::size_t k = 0; k < m; ++k) {
      const std::size_t i = k < own ? own_index[k] : point[k - own];
      for (int j = 0; j < 3; ++j) x[3 * k + j] = points[3 * i + j];
    }
    std::vector<double> scaled = detail::scaled_to_unit_extent(x.data(), m);
    std::vector<double>().swap(x);
    const double gather = clock.lap();
    tile_normals.resize(3 * m);
    tile_confidence.resize(confidence != nullptr ? m : 0);
    TileReport report = estimate_tile(plan.job(t), std::move(scaled), tile_normals.data(),
                                      confidence != nullptr ? tile_confidence.data() : nullptr);
    report.index += gather;
    collector.add(t, tile_normals.data(), m,
                  confidence != nullptr ? tile_confidence.data() : nullptr, report,
                  std::move(point), std::move(owner));
    point.clear();
    owner.clear();
    clock.lap();
  }
  std::vector<float>().swap(tile_normals);
  std::vector<float>().swap(tile_confidence);
  detail::check_interrupt();
  return collector.finish(o, threads, 0.0);  // estimate sets seconds.total
}

// ------------------------------------------------------------------------ the plan as bytes

namespace {

constexpr char kMagic[8] = {'N', 'G', 'L', 'O', 'T', 'P', 'L', '2'};
constexpr std::uint32_t kByteOrder = 0x01020304;

class Writer {
 public:
  template <class T>
  void put(T v) {
    const auto* b = reinterpret_cast<const std::uint8_t*>(&v);
    out.insert(out.end(), b, b + sizeof(T));
  }
  template <class T>
  void put_all(const std::vector<T>& v) {
    put<std::uint64_t>(v.size());
    const auto* b = reinterpret_cast<const std::uint8_t*>(v.data());
    out.insert(out.end(), b, b + sizeof(T) * v.size());
  }
  std::vector<std::uint8_t> out;
};

class Reader {
 public:
  Reader(const std::uint8_t* data, std::size_t size) : p_(data), left_(size) {}
  template <class T>
  T get() {
    T v;
    take(&v, sizeof(T));
    return v;
  }
  template <class T>
  std::vector<T> get_all(std::uint64_t expected) {
    const auto count = get<std::uint64_t>();
    if (count != expected) bad("an array has " + std::to_string(count) + " entries, expected " +
                               std::to_string(expected));
    std::vector<T> v(count);
    take(v.data(), sizeof(T) * count);
    return v;
  }
  std::uint64_t left() const { return left_; }
  [[noreturn]] static void bad(const std::string& why) {
    throw std::invalid_argument("not a tiled plan: " + why);
  }

 private:
  void take(void* out, std::size_t bytes) {
    if (bytes > left_) bad("the data ends early");
    std::memcpy(out, p_, bytes);
    p_ += bytes;
    left_ -= bytes;
  }
  const std::uint8_t* p_;
  std::size_t left_;
};

bool get_flag(Reader& r) {
  const auto v = r.get<std::uint8_t>();
  if (v > 1) Reader::bad("a flag is neither 0 nor 1");
  return v != 0;
}

double get_number(Reader& r) {
  const auto v = r.get<double>();
  if (!std::isfinite(v)) Reader::bad("a number is not finite");
  return v;
}

}  // namespace

std::vector<std::uint8_t> TiledPlan::to_bytes() const {
  const Data& d = *data_;
  Writer w;
  for (char c : kMagic) w.put(c);
  w.put(kByteOrder);
  w.put<std::uint64_t>(d.n);
  w.put<std::uint64_t>(d.seed);
  w.put<std::uint8_t>(static_cast<std::uint8_t>(d.orient));
  w.put<std::uint64_t>(d.tile_points);
  for (bool b : {d.refine, d.inside_rule, d.sheets, d.inward}) w.put<std::uint8_t>(b);
  const std::uint64_t tiles = d.n ? d.tiles.count() : 0;
  w.put(tiles);
  std::vector<std::uint64_t> begin(d.tiles.begin.begin(), d.tiles.begin.end());
  w.put_all(begin);
  w.put_all(d.tiles.order);
  w.put_all(d.tiles.box);
  w.put_all(d.margin);
  w.put<std::uint64_t>(d.sample.size());
  w.put_all(d.sample);
  w.put_all(d.sample_tile);
  w.put_all(d.sample_normals);
  const EstimateInfo& i = d.info;
  const NglReport& g = i.ngl;
  for (bool b : {i.closed, i.parity_checked, g.flipped, g.parity_scattered, g.parity_checked,
                 g.closed})
    w.put<std::uint8_t>(b);
  for (double v : {i.rays_decided, g.first_loss, g.last_loss, g.outward_vote, g.parity_flipped,
                   g.parity_decided, g.seconds.neighbours, g.seconds.queries, g.seconds.fit,
                   g.seconds.field, g.seconds.side, i.seconds.index})
    w.put(v);
  return std::move(w.out);
}

TiledPlan TiledPlan::from_bytes(const std::uint8_t* data, std::size_t size) {
  if (data == nullptr && size != 0) throw std::invalid_argument("data is a null pointer");
  Reader r(data, size);
  for (char c : kMagic)
    if (r.get<char>() != c) Reader::bad("it does not start as one (nglo_rt's TiledPlan bytes)");
  if (r.get<std::uint32_t>() != kByteOrder)
    Reader::bad("it was written on a machine of another byte order");
  auto out = std::make_shared<Data>();
  Data& d = *out;
  d.n = r.get<std::uint64_t>();
  if (d.n == 0 || d.n > UINT32_MAX) Reader::bad("its point count is " + std::to_string(d.n));
  d.seed = r.get<std::uint64_t>();
  const auto orient = r.get<std::uint8_t>();
  if (orient > static_cast<std::uint8_t>(Orient::Viewpoint)) Reader::bad("unknown orient");
  d.orient = static_cast<Orient>(orient);
  d.tile_points = r.get<std::uint64_t>();
  d.refine = get_flag(r);
  d.inside_rule = get_flag(r);
  d.sheets = get_flag(r);
  d.inward = get_flag(r);
  if (d.inward && (d.orient != Orient::Auto || d.sheets))
    Reader::bad("its inward rule does not match its orient");
  if (d.inside_rule != (d.orient == Orient::Auto || d.orient == Orient::Outward))
    Reader::bad("its inside rule does not match its orient");
  const auto tiles = r.get<std::uint64_t>();
  if (tiles == 0 || tiles > d.n) Reader::bad("its tile count is " + std::to_string(tiles));
  const std::vector<std::uint64_t> begin = r.get_all<std::uint64_t>(tiles + 1);
  if (begin.front() != 0 || begin.back() != d.n)
    Reader::bad("its tiles do not cover the points");
  for (std::size_t t = 0; t < tiles; ++t)
    if (begin[t + 1] <= begin[t]) Reader::bad("a tile is empty");
  d.tiles.begin.assign(begin.begin(), begin.end());
  d.tiles.order = r.get_all<std::uint32_t>(d.n);
  {
    std::vector<char> seen(d.n, 0);
    for (std::uint32_t i : d.tiles.order) {
      if (i >= d.n || seen[i]) Reader::bad("its tile order is not a permutation of the points");
      seen[i] = 1;
    }
  }
  d.tiles.box = r.get_all<double>(6 * tiles);
  d.margin = r.get_all<double>(tiles);
  for (double v : d.tiles.box)
    if (!std::isfinite(v)) Reader::bad("a tile's box is not finite");
  for (double v : d.margin)
    if (!(v >= 0) || !std::isfinite(v)) Reader::bad("a margin is negative or not finite");
  const auto ns = r.get<std::uint64_t>();
  if (ns == 0 || ns > d.n) Reader::bad("its sample has " + std::to_string(ns) + " points");
  d.sample = r.get_all<std::uint32_t>(ns);
  for (std::size_t j = 0; j < ns; ++j)
    if (d.sample[j] >= d.n || (j > 0 && d.sample[j] <= d.sample[j - 1]))
      Reader::bad("its sample is not ascending points of the cloud");
  d.sample_tile = r.get_all<std::uint32_t>(ns);
  for (std::uint32_t t : d.sample_tile)
    if (t >= tiles) Reader::bad("a sample point's tile is not in the plan");
  d.sample_normals = r.get_all<float>(d.inside_rule ? 3 * ns : 0);
  EstimateInfo& i = d.info;
  NglReport& g = i.ngl;
  i.tiles = tiles;
  for (bool* b : {&i.closed, &i.parity_checked, &g.flipped, &g.parity_scattered,
                  &g.parity_checked, &g.closed})
    *b = get_flag(r);
  for (double* v : {&i.rays_decided, &g.first_loss, &g.last_loss, &g.outward_vote,
                    &g.parity_flipped, &g.parity_decided, &g.seconds.neighbours,
                    &g.seconds.queries, &g.seconds.fit, &g.seconds.field, &g.seconds.side,
                    &i.seconds.index})
    *v = get_number(r);
  if (r.left() != 0) Reader::bad(std::to_string(r.left()) + " bytes follow its end");
  return detail::TiledPlanAccess::make(std::move(out));
}

}  // namespace nglo
