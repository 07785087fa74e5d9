// NGL fitting: query pool with kNN targets, Adam on the NGL loss, gradient at the points, and an
// explicit choice of the outward side.
#include "nglo_rt/ngl.hpp"

#include <algorithm>
#include <cmath>
#include <numeric>
#include <random>
#include <stdexcept>
#include <string>

#include "mlp.hpp"
#include "ngl_fit.hpp"
#include "nglo_rt/knn.hpp"
#include "nglo_rt/pca.hpp"
#include "normalise.hpp"
#include "parallel.hpp"
#include "ray_parity.hpp"
#include "stopwatch.hpp"

namespace nglo {

namespace {

constexpr std::size_t kSmallCloudBatch = 256;  // the smallest batch a small cloud gets

constexpr std::size_t kChunk = 128;  // samples per gradient chunk (fixed: thread-independent sums)

// A small batch (a small cloud's) goes in 4 chunks of a multiple of 8 samples rather than in
// chunks of kChunk, so that two threads get even shares: 312 = 128 + 128 + 56 left one thread 184
// of them, 80 + 80 + 80 + 72 leaves each 160 (8 chunks of 40 were slower: less reuse of the
// weights a chunk). From 8 x kChunk samples on, chunks of kChunk. It depends on the batch
// only, so the sums stay the same for any thread count.
std::size_t gradient_chunk(std::size_t batch) {
  if (batch >= 8 * kChunk) return kChunk;
  const std::size_t quarter = (batch + 3) / 4;
  return (quarter + 7) / 8 * 8;
}

void check(const NglOptions& o, std::size_t n) {
  auto bad = [](const std::string& what) { throw std::invalid_argument("NGL option " + what); };
  if (n < 2) throw std::invalid_argument("NGL needs at least 2 points, got " + std::to_string(n));
  if (o.steps < 1) bad("steps must be >= 1");
  if (o.batch < 1) bad("batch must be >= 1");
  if (o.k_target < 1) bad("k_target must be >= 1");
  if (o.k_sigma < 1) bad("k_sigma must be >= 1");
  if (!(o.queries_per_point > 0)) bad("queries_per_point must be > 0");
  if (!(o.learning_rate > 0)) bad("learning_rate must be > 0");
}

// The factor that scales the indexed points' largest extent to 1.
double unit_scale(const KnnIndex& index) {
  const std::size_t n = index.size();
  const double* p = index.centred_points();  // already centred on the bounding box
  double ext = 0;
  for (std::size_t i = 0; i < 3 * n; ++i) ext = std::max(ext, std::fabs(p[i]));
  return ext > 0 ? 0.5 / ext : 1.0;
}

// The indexed points centred on the bounding box and scaled by unit_scale (float32).
std::vector<float> normalised(const KnnIndex& index, double scale) {
  const double* p = index.centred_points();
  std::vector<float> out(3 * index.size());
  for (std::size_t i = 0; i < out.size(); ++i) out[i] = static_cast<float>(p[i] * scale);
  return out;
}

struct QueryPool {
  std::vector<float> q, t;  // m x 3 queries and targets, normalised coordinates
  std::size_t size() const { return q.size() / 3; }
};

QueryPool make_pool(const KnnIndex& index, const std::vector<double>& sigma, double scale,
                    const NglOptions& o, int threads) {
  const std::size_t n = index.size();
  const std::size_t m = std::max<std::size_t>(1, std::llround(o.queries_per_point * n));
  std::vector<double> q(3 * m);
  const double* p = index.centred_points();
  const double* c = index.centre();
  // Blocks with their own seeded generators: the pool does not depend on the thread count.
  const std::size_t block = 4096;
  detail::parallel_for((m + block - 1) / block, 1, threads, [&](std::size_t b0, std::size_t b1) {
    for (std::size_t b = b0; b < b1; ++b) {
      std::mt19937_64 rng(o.seed * 0x9e3779b97f4a7c15ULL + b + 1);
      std::normal_distribution<double> g(0.0, 1.0);
      for (std::size_t j = b * block; j < std::min(m, (b + 1) * block); ++j) {
        const std::size_t i = j % n;
        for (int d = 0; d < 3; ++d) q[3 * j + d] = p[3 * i + d] + c[d] + sigma[i] * g(rng);
      }
    }
  });
  QueryPool pool;
  pool.q.resize(3 * m);
  pool.t.resize(3 * m);
  const std::size_t kt = std::min<std::size_t>(o.k_target, n);
  // The targets are searched with the queries in the kd-tree order of the points they jitter
  // (query j jitters point j mod n), so neighbouring searches share cache lines and bounds; a
  // slice at a time is gathered in that order (round by round over the points), and each result
  // goes back to its query j.
  const std::size_t* leaf = index.leaf_order();
  constexpr std::size_t kSlice = 1 << 16;
  std::vector<std::size_t> order;  // the slice's queries
  std::vector<double> slice;
  const std::size_t rounds_end = ((m + n - 1) / n) * n;  // whole rounds over the points
  for (std::size_t next = 0; next < rounds_end;) {
    order.clear();
    for (; next < rounds_end && order.size() < kSlice; ++next) {
      const std::size_t j = (next / n) * n + leaf[next % n];
      if (j < m) order.push_back(j);
    }
    const std::size_t len = order.size();
    slice.resize(3 * len);
    for (std::size_t s = 0; s < len; ++s)
      std::copy(&q[3 * order[s]], &q[3 * order[s]] + 3, &slice[3 * s]);
    index.visit(slice.data(), len, kt, threads,
                [&](std::size_t s, const std::int64_t* nb, const float*) {
                  const std::size_t j = order[s];
                  double mean[3] = {0, 0, 0};
                  for (std::size_t a = 0; a < kt; ++a)
                    for (int d = 0; d < 3; ++d) mean[d] += p[3 * nb[a] + d];
                  for (int d = 0; d < 3; ++d) {
                    const double qd = q[3 * j + d] - c[d];
                    pool.q[3 * j + d] = static_cast<float>(qd * scale);
                    pool.t[3 * j + d] = static_cast<float>((qd - mean[d] / double(kt)) * scale);
                  }
                });
  }
  return pool;
}

class Adam {
 public:
  explicit Adam(std::size_t n) : m_(n, 0.0), v_(n, 0.0) {}
  void step(float* params, const float* grad, double lr) {
    ++t_;
    const double c1 = 1.0 - std::pow(0.9, t_), c2 = 1.0 - std::pow(0.999, t_);
    detail::adam_update(params, grad, m_.data(), v_.data(), m_.size(), lr, c1, c2);
  }

 private:
  std::vector<double> m_, v_;
  int t_ = 0;
};

// Picks the outward side: on a closed surface, the points furthest along any direction d have
// outward normals with n . d > 0. Votes over 26 directions and the extreme 0.2 % of points each.
double outward_vote(const float* x, const float* normals, std::size_t n) {
  const std::size_t top = std::max<std::size_t>(1, n / 500);
  std::vector<std::pair<float, std::size_t>> proj(n);
  double agree = 0, total = 0;
  for (int a = -1; a <= 1; ++a)
    for (int b = -1; b <= 1; ++b)
      for (int c = -1; c <= 1; ++c) {
        if (a == 0 && b == 0 && c == 0) continue;
        const double len = std::sqrt(double(a * a + b * b + c * c));
        const double d[3] = {a / len, b / len, c / len};
        for (std::size_t i = 0; i < n; ++i)
          proj[i] = {-static_cast<float>(d[0] * x[3 * i] + d[1] * x[3 * i + 1] + d[2] * x[3 * i + 2]), i};
        std::partial_sort(proj.begin(), proj.begin() + top, proj.end());
        for (std::size_t j = 0; j < top; ++j) {
          const float* nn = normals + 3 * proj[j].second;
          const double dot = d[0] * nn[0] + d[1] * nn[1] + d[2] * nn[2];
          agree += dot > 0 ? 1 : 0;
          total += 1;
        }
      }
  return agree / total;
}

constexpr int kParityNeighbours = 16;  // neighbours the ray-parity check votes with
constexpr int kSpacingNeighbour = 8;   // the spacing is the distance to this neighbour
constexpr std::size_t kNoiseNeighbours = 128;  // neighbours whose spread off the plane is the noise

// What the ray-parity check needs of each point's kNN row (self first, ascending distance):
// its nearest kParityNeighbours, the distance to its kSpacingNeighbour-th, and the RMS distances
// from the plane through the point with normal v of the row's points (the noise level, on noisy
// clouds) and of the nearest kParityNeighbours (few enough that curvature and the far side of a
// thin part hardly enter it).
struct ParityRows {
  std::vector<std::int32_t> near;
  std::vector<float> near_dist, offset, near_offset;
  explicit ParityRows(std::size_t n)
      : near(n * kParityNeighbours, -1), near_dist(n), offset(n), near_offset(n) {}
  void record(const double* xyz, std::size_t i, const std::int64_t* nb, const float* d,
              std::size_t k, const float* v) {
    const std::size_t k_near = std::min<std::size_t>(k, kParityNeighbours + 1);
    int filled = 0;
    double sq = 0;
    for (std::size_t j = 0; j < k; ++j) {
      if (nb[j] != static_cast<std::int64_t>(i) && filled < kParityNeighbours)
        near[i * kParityNeighbours + filled++] = static_cast<std::int32_t>(nb[j]);
      const double* q = xyz + 3 * nb[j];
      const double* p = xyz + 3 * i;
      const double h = (q[0] - p[0]) * v[0] + (q[1] - p[1]) * v[1] + (q[2] - p[2]) * v[2];
      sq += h * h;
      if (j + 1 == k_near) near_offset[i] = static_cast<float>(std::sqrt(sq / double(k_near)));
    }
    near_dist[i] = d[std::min<std::size_t>(kSpacingNeighbour, k - 1)];
    offset[i] = static_cast<float>(std::sqrt(sq / double(k)));
  }
};

// One self-kNN pass for all per-point inputs: the jitter sigma (distance to the k_sigma-th
// neighbour), the multi-scale PCA axis (k in {16, 32, 64, 128}, capped at n), and the ray-parity
// rows.
void sigma_and_axes(const KnnIndex& index, const NglOptions& o, int threads,
                    std::vector<double>& sigma, std::vector<float>& axis, ParityRows& rows) {
  const std::size_t n = index.size();
  static const std::size_t scales[] = {16, 32, 64, 128};
  std::size_t ks[4], count = 0;
  for (std::size_t k : scales)
    if (k <= n) ks[count++] = k;
  if (count == 0) ks[count++] = std::max<std::size_t>(3, n);
  const std::size_t k_sigma = std::min<std::size_t>(o.k_sigma + 1, n);  // +1: row starts with self
  const std::size_t k =
      std::min(n, std::max({k_sigma, ks[count - 1], std::size_t{kParityNeighbours + 1}}));
  sigma.resize(n);
  axis.resize(3 * n);
  const std::size_t k_noise = std::min(k, kNoiseNeighbours + 1);
  const double* xyz = index.centred_points();
  index.visit_self(k, threads, [&](std::size_t i, const std::int64_t* nb, const float* d) {
    sigma[i] = d[k_sigma - 1];
    multiscale_axis(xyz, i, nb, ks, count, &axis[3 * i]);
    rows.record(xyz, i, nb, d, k_noise, &axis[3 * i]);  // the normal will be +-axis
  });
}

// The ray-parity check on the rows gathered from the kNN pass; returns how many normals turned.
std::size_t parity_flip(const std::vector<float>& x, ParityRows& rows, double scale,
                        float* normals, int threads, detail::ParityOutcome* outcome = nullptr) {
  const std::size_t n = x.size() / 3;
  auto median = [n](std::vector<float> v) {
    std::nth_element(v.begin(), v.begin() + n / 2, v.end());
    return double(v[n / 2]);
  };
  for (float& d : rows.near_dist) d = static_cast<float>(d * scale);  // to normalised units
  const detail::RayParityInput in{x.data(),
                                  n,
                                  rows.near.data(),
                                  kParityNeighbours,
                                  rows.near_dist.data(),
                                  median(rows.near_dist),
                                  median(rows.offset) * scale,
                                  median(rows.near_offset) * scale};
  return detail::flip_inward_patches(in, normals, threads, outcome);
}

}  // namespace

std::size_t turn_inward_patches(const double* points, std::size_t n, int num_threads,
                                float* normals) {
  if (normals == nullptr) throw std::invalid_argument("normals is a null pointer");
  if (n < kSpacingNeighbour + 1)
    throw std::invalid_argument("the ray-parity check needs at least " +
                                std::to_string(kSpacingNeighbour + 1) + " points");
  const int threads = resolve_threads(num_threads);
  const std::vector<double> scaled = detail::scaled_to_unit_extent(points, n);
  KnnIndex index(scaled.data(), n);
  const double scale = unit_scale(index);
  const std::vector<float> x = normalised(index, scale);
  ParityRows rows(n);
  const std::size_t k = std::min(n, kNoiseNeighbours + 1);
  const double* xyz = index.centred_points();
  detail::ThreadPool pool(threads);
  detail::RunContext context;
  context.pool = &pool;
  detail::RunScope scope(context);
  index.visit_self(k, threads, [&](std::size_t i, const std::int64_t* nb, const float* d) {
    rows.record(xyz, i, nb, d, k, normals + 3 * i);
  });
  return parity_flip(x, rows, scale, normals, threads);
}

NglReport ngl_normals(const double* points, std::size_t n, const NglOptions& o, int num_threads,
                      float* normals) {
  if (normals == nullptr) throw std::invalid_argument("normals is a null pointer");
  check(o, n);
  const int threads = resolve_threads(num_threads);
  const std::vector<double> scaled = detail::scaled_to_unit_extent(points, n);
  detail::ThreadPool pool(threads);
  detail::RunContext context;
  context.pool = &pool;
  detail::RunScope scope(context);
  const KnnIndex index(scaled.data(), n);
  return detail::ngl_fit(index, o, threads, normals);
}

namespace detail {

NglReport ngl_fit(const KnnIndex& index, const NglOptions& o, int threads, float* normals,
                  const AxesReady* on_axes) {
  if (normals == nullptr) throw std::invalid_argument("normals is a null pointer");
  const std::size_t n = index.size();
  check(o, n);
  const double scale = unit_scale(index);
  std::vector<double> sigma;
  std::vector<float> axis;
  ParityRows rows(n);
  NglReport report;
  Stopwatch clock;
  sigma_and_axes(index, o, threads, sigma, axis, rows);
  if (on_axes != nullptr && *on_axes) threads = std::max(1, (*on_axes)(axis));
  report.seconds.neighbours = clock.lap();
  QueryPool pool = make_pool(index, sigma, scale, o, threads);
  report.seconds.queries = clock.lap();
  sigma = std::vector<double>();

  const detail::MlpLayout layout(o.shape);
  std::vector<float> params = mlp_initial_parameters(o.shape, o.init_radius, o.seed);
  detail::MlpTransposed wt;
  Adam adam(layout.total);

  // Small clouds need fewer queries per step: the pool has only ~n queries, and a full batch
  // would revisit each hundreds of times (5k points: 3x faster for +2.5 deg RMSE_O, measured on
  // 8 benchmark clouds). From 16k points on the batch is o.batch.
  const std::size_t batch = std::min<std::size_t>(
      static_cast<std::size_t>(o.batch), std::max<std::size_t>(kSmallCloudBatch, n / 16));
  const std::size_t chunk = gradient_chunk(batch);
  const std::size_t chunks = (batch + chunk - 1) / chunk;
  std::vector<float> chunk_grad(chunks * layout.total);
  std::vector<double> chunk_loss(chunks);
  std::vector<float> grad(layout.total);
  std::vector<float> bq(3 * batch), bt(3 * batch);
  std::vector<detail::MlpWorkspace> ws;
  for (int t = 0; t < threads; ++t) ws.emplace_back(layout, chunk);
  std::mt19937_64 rng(o.seed ^ 0x51a7e5ULL);
  std::uniform_int_distribution<std::size_t> pick(0, pool.size() - 1);
  const std::size_t tail = std::max(1, o.steps / 20);

  for (int step = 0; step < o.steps; ++step) {
    detail::check_interrupt();
    for (std::size_t j = 0; j < batch; ++j) {
      const std::size_t s = pick(rng);
      std::copy(&pool.q[3 * s], &pool.q[3 * s] + 3, &bq[3 * j]);
      std::copy(&pool.t[3 * s], &pool.t[3 * s] + 3, &bt[3 * j]);
    }
    wt.update(layout, params.data());
    std::fill(chunk_grad.begin(), chunk_grad.end(), 0.0f);
    detail::parallel_for_workers(chunks, 1, threads, [&](std::size_t w, std::size_t c0,
                                                         std::size_t c1) {
      for (std::size_t c = c0; c < c1; ++c) {
        const std::size_t b = c * chunk, m = std::min(chunk, batch - b);
        chunk_loss[c] = ws[w].loss_gradient(params.data(), wt, &bq[3 * b], &bt[3 * b], m,
                                            1.0 / double(batch), &chunk_grad[c * layout.total]);
      }
    });
    std::fill(grad.begin(), grad.end(), 0.0f);
    double loss = 0;
    for (std::size_t c = 0; c < chunks; ++c) loss += chunk_loss[c];
    // fixed order: same sums for any thread count
    detail::add_rows(chunk_grad.data(), grad.data(), chunks, layout.total);
    if (step < static_cast<int>(tail)) report.first_loss += loss / double(tail);
    if (step >= o.steps - static_cast<int>(tail)) report.last_loss += loss / double(tail);
    const double progress = double(step) / double(std::max(1, o.steps - 1));
    const double lr = o.learning_rate * (0.05 + 0.95 * 0.5 * (1 + std::cos(3.14159265358979 * progress)));
    adam.step(params.data(), grad.data(), lr);
  }

  report.seconds.fit = clock.lap();
  pool = QueryPool();  // the large buffers go before the ray check allocates its own
  const std::vector<float> x = normalised(index, scale);  // made only now: a smaller peak
  // Gradient at every point.
  wt.update(layout, params.data());
  {
    std::vector<float> f(n), g(3 * n);
    detail::parallel_for(n, 4096, threads, [&](std::size_t b, std::size_t e) {
      detail::MlpWorkspace w(layout, 256);
      w.eval(params.data(), wt, &x[3 * b], e - b, &f[b], &g[3 * b]);
    });
    for (std::size_t i = 0; i < n; ++i) {
      const float* gi = &g[3 * i];
      const double len =
          std::sqrt(double(gi[0]) * gi[0] + double(gi[1]) * gi[1] + double(gi[2]) * gi[2]);
      for (int d = 0; d < 3; ++d)
        normals[3 * i + d] = len > 0 ? static_cast<float>(gi[d] / len) : (d == 2 ? 1.0f : 0.0f);
    }
  }
  if (!o.gradient_axis) {  // the PCA axis, on the side the gradient points to
    for (std::size_t i = 0; i < n; ++i) {
      const float* a = &axis[3 * i];
      float* v = normals + 3 * i;
      const float sign = a[0] * v[0] + a[1] * v[1] + a[2] * v[2] < 0 ? -1.0f : 1.0f;
      for (int d = 0; d < 3; ++d) v[d] = sign * a[d];
    }
  }
  axis = std::vector<float>();
  report.seconds.field = clock.lap();
  const double vote = outward_vote(x.data(), normals, n);
  report.flipped = vote < 0.5;
  report.outward_vote = report.flipped ? 1.0 - vote : vote;
  if (report.flipped)
    for (std::size_t i = 0; i < 3 * n; ++i) normals[i] = -normals[i];
  if (o.ray_parity) {
    detail::ParityOutcome outcome;
    report.parity_flipped =
        double(parity_flip(x, rows, scale, normals, threads, &outcome)) / double(n);
    report.parity_scattered = outcome.scattered;
    report.parity_checked = outcome.checked;
    report.parity_decided = outcome.decided;
    report.closed = outcome.closed;
  }
  report.seconds.side = clock.lap();
  return report;
}

}  // namespace detail

}  // namespace nglo
