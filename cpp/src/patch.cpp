#include "nglo_rt/patch.hpp"

#include <algorithm>
#include <memory>
#include <cmath>
#include <stdexcept>
#include <string>
#include <vector>

#include "eigen3.hpp"
#include "parallel.hpp"

namespace nglo {

namespace {

// The patch frame (rows of R) and the float32 patch of point i from its neighbours nb[0..m).
// nb: the m cloud indices of the patch; the scale r is the largest distance from point i.
void patch_of(const double* xyz, std::size_t i, const std::int64_t* nb, std::size_t m,
              const float* side, float* patch, float* frame, float* radius) {
  const double* o = xyz + 3 * i;
  double mean[3] = {0, 0, 0};
  for (std::size_t j = 0; j < m; ++j)
    for (int d = 0; d < 3; ++d) mean[d] += xyz[3 * nb[j] + d] - o[d];
  for (double& v : mean) v /= static_cast<double>(m);
  double c[3][3] = {{0, 0, 0}, {0, 0, 0}, {0, 0, 0}};
  for (std::size_t j = 0; j < m; ++j) {
    double u[3];
    for (int d = 0; d < 3; ++d) u[d] = xyz[3 * nb[j] + d] - o[d] - mean[d];
    for (int r = 0; r < 3; ++r)
      for (int q = r; q < 3; ++q) c[r][q] += u[r] * u[q];
  }
  for (int r = 0; r < 3; ++r)
    for (int q = 0; q < r; ++q) c[r][q] = c[q][r];
  double values[3], vec[3][3];
  detail::symmetric_eigen3(c, values, vec);  // ascending: vec[0] = normal, vec[2] = largest
  double R[3][3];
  for (int d = 0; d < 3; ++d) R[0][d] = vec[2][d], R[2][d] = vec[0][d];
  double s_normal = 0.0;
  if (side != nullptr) {
    for (int d = 0; d < 3; ++d) s_normal += R[2][d] * side[d];
  } else {
    int big = 0;
    for (int d = 1; d < 3; ++d)
      if (std::fabs(R[2][d]) > std::fabs(R[2][big])) big = d;
    s_normal = R[2][big];
  }
  if (s_normal < 0)
    for (double& v : R[2]) v = -v;
  double skew = 0.0;
  for (std::size_t j = 0; j < m; ++j) {
    double t = 0.0;
    for (int d = 0; d < 3; ++d) t += (xyz[3 * nb[j] + d] - o[d]) * R[0][d];
    skew += t * t * t;
  }
  if (skew < 0)
    for (double& v : R[0]) v = -v;
  R[1][0] = R[2][1] * R[0][2] - R[2][2] * R[0][1];  // e2 = e3 x e1
  R[1][1] = R[2][2] * R[0][0] - R[2][0] * R[0][2];
  R[1][2] = R[2][0] * R[0][1] - R[2][1] * R[0][0];
  double r2 = 0.0;
  for (std::size_t j = 0; j < m; ++j) {
    double d2 = 0.0;
    for (int d = 0; d < 3; ++d) d2 += (xyz[3 * nb[j] + d] - o[d]) * (xyz[3 * nb[j] + d] - o[d]);
    r2 = std::max(r2, d2);
  }
  const double r = std::sqrt(r2);
  const double inv = r > 0 ? 1.0 / r : 1.0;  // all neighbours coincide: an all-zero patch
  for (std::size_t j = 0; j < m; ++j) {
    double u[3];
    for (int d = 0; d < 3; ++d) u[d] = xyz[3 * nb[j] + d] - o[d];
    for (int a = 0; a < 3; ++a)
      patch[3 * j + a] = static_cast<float>((R[a][0] * u[0] + R[a][1] * u[1] + R[a][2] * u[2]) * inv);
  }
  if (frame != nullptr)
    for (int a = 0; a < 3; ++a)
      for (int d = 0; d < 3; ++d) frame[3 * a + d] = static_cast<float>(R[a][d]);
  if (radius != nullptr) *radius = static_cast<float>(r);
}

std::uint64_t mix64(std::uint64_t x) {  // splitmix64 finaliser
  x += 0x9e3779b97f4a7c15ULL;
  x = (x ^ (x >> 30)) * 0xbf58476d1ce4e5b9ULL;
  x = (x ^ (x >> 27)) * 0x94d049bb133111ebULL;
  return x ^ (x >> 31);
}

}  // namespace

struct PatchBuilder::Impl {
  const KnnIndex& cloud;
  std::vector<std::size_t> counts;
  std::vector<std::vector<std::int64_t>> members;  // cloud indices of each level >= 1
  std::vector<std::unique_ptr<KnnIndex>> levels;   // kd-trees over those members
  std::size_t m = 0;
  explicit Impl(const KnnIndex& c) : cloud(c) {}
};

PatchBuilder::PatchBuilder(const KnnIndex& cloud, const std::vector<std::size_t>& counts,
                           const std::vector<std::size_t>& factors)
    : impl_(new Impl(cloud)) {
  if (counts.empty() || counts.size() != factors.size())
    throw std::invalid_argument("patch levels: counts and factors must be non-empty and of equal length");
  const std::size_t n = cloud.size();
  Impl& s = *impl_;
  s.counts = counts;
  for (std::size_t c : counts) {
    if (c < 1) throw std::invalid_argument("patch levels: every count must be >= 1");
    s.m += c;
  }
  if (s.m > 1024) throw std::invalid_argument("patch size must be <= 1024");
  if (counts[0] < 3 || n < 4 * s.m)
    throw std::invalid_argument("patches of " + std::to_string(s.m) + " points need a cloud of at least " +
                                std::to_string(4 * s.m) + " points, got " + std::to_string(n));
  const double* xyz = cloud.centred_points();
  for (std::size_t l = 1; l < counts.size(); ++l) {
    // Keep about n / factor points, but at least 4x this level's count (small clouds).
    const std::size_t factor = std::max<std::size_t>(1, std::min(factors[l], n / (4 * counts[l])));
    std::vector<std::int64_t> keep;
    std::vector<double> pts;
    for (std::size_t i = 0; i < n; ++i) {
      if (factor > 1 && mix64(i ^ (0x5851f42d4c957f2dULL * l)) % factor != 0) continue;
      keep.push_back(static_cast<std::int64_t>(i));
      pts.insert(pts.end(), xyz + 3 * i, xyz + 3 * i + 3);
    }
    if (keep.size() < counts[l]) throw std::invalid_argument("patch level has too few points");
    s.levels.push_back(std::make_unique<KnnIndex>(pts.data(), keep.size()));
    s.members.push_back(std::move(keep));
  }
}

PatchBuilder::~PatchBuilder() = default;

std::size_t PatchBuilder::size() const { return impl_->m; }
std::size_t PatchBuilder::cloud_size() const { return impl_->cloud.size(); }

void PatchBuilder::build(const std::int64_t* rows, std::size_t count, const float* sides,
                         int num_threads, float* patches, float* features, float* frames) const {
  const Impl& s = *impl_;
  if (count == 0) return;
  if (rows == nullptr || patches == nullptr) throw std::invalid_argument("null pointer passed to PatchBuilder::build");
  const std::size_t n = s.cloud.size(), m = s.m, L = s.counts.size();
  for (std::size_t j = 0; j < count; ++j)
    if (rows[j] < 0 || static_cast<std::size_t>(rows[j]) >= n)
      throw std::invalid_argument("rows[" + std::to_string(j) + "] is not a point index");
  const double* xyz = s.cloud.centred_points();
  std::vector<std::int64_t> nb(count * m);  // cloud indices, level blocks one after another
  s.cloud.visit_rows(rows, count, s.counts[0], num_threads,
                     [&](std::size_t j, const std::int64_t* idx, const float*) {
                       std::copy(idx, idx + s.counts[0], nb.begin() + j * m);
                     });
  // Levels >= 1: the query point's nearest members of each subsample. The subsample trees were
  // built from the cloud's centred coordinates, so queries are given in that frame.
  std::vector<double> q(3 * count);
  for (std::size_t j = 0; j < count; ++j)
    for (int d = 0; d < 3; ++d) q[3 * j + d] = xyz[3 * rows[j] + d];
  std::size_t offset = s.counts[0];
  for (std::size_t l = 1; l < L; ++l) {
    const KnnIndex& tree = *s.levels[l - 1];
    const std::vector<std::int64_t>& members = s.members[l - 1];
    tree.visit(q.data(), count, s.counts[l], num_threads,
               [&](std::size_t j, const std::int64_t* idx, const float*) {
                 for (std::size_t t = 0; t < s.counts[l]; ++t) nb[j * m + offset + t] = members[idx[t]];
               });
    offset += s.counts[l];
  }
  detail::parallel_for(count, 64, resolve_threads(num_threads), [&](std::size_t b, std::size_t e) {
    for (std::size_t j = b; j < e; ++j) {
      const std::size_t i = static_cast<std::size_t>(rows[j]);
      float* patch = patches + j * m * 3;
      patch_of(xyz, i, nb.data() + j * m, m, sides ? sides + 3 * i : nullptr, patch,
               frames ? frames + 9 * j : nullptr, nullptr);
      if (features == nullptr) continue;
      // Per level, the same points scaled to that level's own unit ball, then the distance in
      // the common scale and the level's id.
      float* f = features + j * m * kPatchFeatures;
      std::size_t at = 0;
      for (std::size_t l = 0; l < L; ++l) {
        double r2 = 0.0;
        for (std::size_t t = at; t < at + s.counts[l]; ++t) {
          const float* p = patch + 3 * t;
          r2 = std::max(r2, double(p[0]) * p[0] + double(p[1]) * p[1] + double(p[2]) * p[2]);
        }
        const double inv = r2 > 0 ? 1.0 / std::sqrt(r2) : 1.0;
        const float level = L > 1 ? float(l) / float(L - 1) : 0.0f;
        for (std::size_t t = at; t < at + s.counts[l]; ++t) {
          const float* p = patch + 3 * t;
          float* o = f + kPatchFeatures * t;
          for (int d = 0; d < 3; ++d) o[d] = static_cast<float>(p[d] * inv);
          o[3] = std::sqrt(p[0] * p[0] + p[1] * p[1] + p[2] * p[2]);
          o[4] = level;
        }
        at += s.counts[l];
      }
    }
  });
}

void cap_candidates(const float* directions, std::size_t count, std::size_t K, double spread,
                    std::uint64_t seed, int num_threads, float* out) {
  if (K < 1) throw std::invalid_argument("the number of candidates K must be >= 1");
  if (!(spread >= 0.0 && spread <= M_PI))
    throw std::invalid_argument("spread must be in [0, pi] radians");
  if (count == 0) return;
  if (directions == nullptr || out == nullptr)
    throw std::invalid_argument("null pointer passed to cap_candidates");
  const double golden = M_PI * (3.0 - std::sqrt(5.0));
  detail::parallel_for(count, 1024, resolve_threads(num_threads), [&](std::size_t b, std::size_t e) {
    for (std::size_t i = b; i < e; ++i) {
      double z[3];
      for (int d = 0; d < 3; ++d) z[d] = directions[3 * i + d];
      const double len = std::sqrt(z[0] * z[0] + z[1] * z[1] + z[2] * z[2]);
      if (!(len > 0.0) || !std::isfinite(len))
        throw std::invalid_argument("directions[" + std::to_string(i) +
                                    "] is not a finite non-zero vector");
      for (double& v : z) v /= len;
      // Any unit x orthogonal to z, then y = z x x.
      double a[3] = {0, 0, 0};
      a[std::fabs(z[0]) < 0.6 ? 0 : 1] = 1.0;
      double x[3] = {a[1] * z[2] - a[2] * z[1], a[2] * z[0] - a[0] * z[2], a[0] * z[1] - a[1] * z[0]};
      const double xl = std::sqrt(x[0] * x[0] + x[1] * x[1] + x[2] * x[2]);
      for (double& v : x) v /= xl;
      const double y[3] = {z[1] * x[2] - z[2] * x[1], z[2] * x[0] - z[0] * x[2], z[0] * x[1] - z[1] * x[0]};
      const double offset = 2.0 * M_PI * static_cast<double>(mix64(seed ^ mix64(i)) >> 11) * 0x1.0p-53;
      float* o = out + 3 * K * i;
      for (std::size_t j = 0; j < K; ++j) {
        const double t = K > 1 ? spread * std::sqrt(static_cast<double>(j) / double(K - 1)) : 0.0;
        const double ph = offset + golden * static_cast<double>(j);
        const double st = std::sin(t), ct = std::cos(t), cp = std::cos(ph), sp = std::sin(ph);
        for (int d = 0; d < 3; ++d)
          o[3 * j + d] = static_cast<float>(ct * z[d] + st * (cp * x[d] + sp * y[d]));
      }
    }
  });
}

}  // namespace nglo
