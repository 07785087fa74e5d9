#include "nglo_rt/patch.hpp"

#include <algorithm>
#include <cmath>
#include <stdexcept>
#include <string>
#include <vector>

#include "eigen3.hpp"
#include "parallel.hpp"

namespace nglo {

namespace {

// The patch frame (rows of R) and the float32 patch of point i from its neighbours nb[0..m).
void patch_of(const double* xyz, std::size_t i, const std::int64_t* nb_all, const float* dist,
              const std::size_t* ranks, std::size_t m, const float* side, float* patch,
              float* frame, float* radius) {
  const double* o = xyz + 3 * i;
  constexpr std::size_t kMaxPatch = 1024;
  std::int64_t nb[kMaxPatch];
  for (std::size_t j = 0; j < m; ++j) nb[j] = nb_all[ranks[j]];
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
  const double r = static_cast<double>(dist[ranks[m - 1]]);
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

void build_patches(const KnnIndex& index, const std::size_t* ranks, std::size_t m,
                   const std::int64_t* rows, std::size_t count, const float* sides,
                   int num_threads, float* patches, float* frames, float* radii) {
  const std::size_t n = index.size();
  if (ranks == nullptr) throw std::invalid_argument("ranks is a null pointer");
  if (m < 3 || m > 1024)
    throw std::invalid_argument("patch size m must be in [3, 1024], got " + std::to_string(m));
  if (ranks[0] != 0) throw std::invalid_argument("ranks[0] must be 0 (the point itself)");
  for (std::size_t j = 1; j < m; ++j)
    if (ranks[j] <= ranks[j - 1]) throw std::invalid_argument("ranks must be strictly ascending");
  const std::size_t k = ranks[m - 1] + 1;
  if (k > n)
    throw std::invalid_argument("patch ranks reach neighbour " + std::to_string(k) + " but the cloud has " +
                                std::to_string(n) + " points");
  if (rows == nullptr && count != n)
    throw std::invalid_argument("count must equal the number of points when rows is null");
  if (count == 0) return;
  if (patches == nullptr) throw std::invalid_argument("patches is a null pointer");
  const double* xyz = index.centred_points();
  auto row = [&](std::size_t slot, std::size_t point, const std::int64_t* nb, const float* dist) {
    patch_of(xyz, point, nb, dist, ranks, m, sides ? sides + 3 * point : nullptr, patches + slot * m * 3,
             frames ? frames + 9 * slot : nullptr, radii ? radii + slot : nullptr);
  };
  if (rows == nullptr) {
    index.visit_self(k, num_threads, [&](std::size_t i, const std::int64_t* nb, const float* d) {
      row(i, i, nb, d);
    });
  } else {
    index.visit_rows(rows, count, k, num_threads,
                     [&](std::size_t s, const std::int64_t* nb, const float* d) {
                       row(s, static_cast<std::size_t>(rows[s]), nb, d);
                     });
  }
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
