#include "nglo_rt/scales.hpp"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <stdexcept>
#include <string>

#include "cpu_level.hpp"
#include "eigen3.hpp"

namespace nglo {

namespace {

// The neighbour sums run in kLanes lanes (neighbour j in lane j % kLanes, the lanes added
// pairwise at the end): the compiler vectorises them for the instruction set the kernel is
// built for (fit_row_baseline / fit_row_avx2 below), and without fused multiply-adds every set
// gives the same bits. Every scale holds a multiple of kLanes neighbours.
constexpr std::size_t kLanes = 4;
typedef double Lanes __attribute__((vector_size(kLanes * sizeof(double))));
constexpr bool whole_lane_groups() {
  for (std::size_t s = 0; s < kScaleCount; ++s)
    if (kScales[s] % kLanes != 0) return false;
  return true;
}
static_assert(whole_lane_groups(), "every scale must fill whole lane groups");

// (Lanes go by reference: by value they would change the ABI between the kernel sets.)
inline void load(Lanes& v, const double* p) { std::memcpy(&v, p, sizeof v); }
inline double lane_sum(const Lanes& v) { return (v[0] + v[1]) + (v[2] + v[3]); }

// One point's neighbourhood, structure of arrays (self first, ascending distance): offsets from
// the point, distances, and the guide agreement (g_i . g_j)^4.
struct Neighbourhood {
  static constexpr std::size_t K = kScales[kScaleCount - 1];
  alignas(32) double x[K], y[K], z[K], dist[K], agree4[K];
};

// Weighted sums of one fit: total weight, first and second moments of the offsets.
struct Moments {
  double w0 = 0, s1[3] = {0, 0, 0}, s2[3][3] = {{0, 0, 0}, {0, 0, 0}, {0, 0, 0}};
};

// w = the rim weights (1 - (d / radius)^2)^2 of neighbours [j, j + kLanes).
inline void rim_weights(const Neighbourhood& nb, std::size_t j, double inv_radius, Lanes& w) {
  Lanes q;
  load(q, nb.dist + j);
  q *= inv_radius;
  const Lanes c = 1.0 - q * q;
  w = c * c;
}

// The moments of the k nearest offsets under the rim weights, times agree4 when guided.
template <bool Guided>
inline Moments weighted_moments(const Neighbourhood& nb, std::size_t k, double inv_radius) {
  Lanes sw{}, sx{}, sy{}, sz{}, sxx{}, sxy{}, sxz{}, syy{}, syz{}, szz{};
  for (std::size_t j = 0; j < k; j += kLanes) {
    Lanes w, x, y, z;
    rim_weights(nb, j, inv_radius, w);
    if (Guided) {
      Lanes a;
      load(a, nb.agree4 + j);
      w *= a;
    }
    load(x, nb.x + j), load(y, nb.y + j), load(z, nb.z + j);
    const Lanes wx = w * x, wy = w * y, wz = w * z;
    sw += w, sx += wx, sy += wy, sz += wz;
    sxx += wx * x, sxy += wx * y, sxz += wx * z, syy += wy * y, syz += wy * z, szz += wz * z;
  }
  Moments m;
  m.w0 = lane_sum(sw);
  m.s1[0] = lane_sum(sx), m.s1[1] = lane_sum(sy), m.s1[2] = lane_sum(sz);
  m.s2[0][0] = lane_sum(sxx), m.s2[0][1] = lane_sum(sxy), m.s2[0][2] = lane_sum(sxz);
  m.s2[1][1] = lane_sum(syy), m.s2[1][2] = lane_sum(syz), m.s2[2][2] = lane_sum(szz);
  return m;
}

// The candidate's axis and its first kOwnFeatures features from its moments.
void fit_candidate(const Moments& m, double radius, double r0, double plain_w0, const float* guide,
                   float* a, float* f) {
  double c[3][3], mean[3] = {0, 0, 0};
  if (m.w0 > 0)
    for (int d = 0; d < 3; ++d) mean[d] = m.s1[d] / m.w0;
  for (int r = 0; r < 3; ++r)
    for (int q = r; q < 3; ++q)
      c[r][q] = c[q][r] = m.w0 > 0 ? m.s2[r][q] / m.w0 - mean[r] * mean[q] : 0.0;
  double values[3];
  if (!detail::least_variance_axis(c, values, a)) {  // all neighbours coincide: no plane
    std::fill(f, f + kOwnFeatures, 0.0f);
    return;
  }
  const double floor = 1e-14 * radius * radius;  // keeps the logs finite on exact planes
  for (int e = 0; e < 3; ++e)
    f[e] = static_cast<float>(0.5 * std::log(std::max(values[e], floor) / (radius * radius)));
  f[3] = static_cast<float>(std::log(radius / r0));
  f[4] = static_cast<float>(std::fabs(mean[0] * a[0] + mean[1] * a[1] + mean[2] * a[2]) / radius);
  const double g =
      std::fabs(double(a[0]) * guide[0] + double(a[1]) * guide[1] + double(a[2]) * guide[2]);
  f[5] = static_cast<float>(std::log(std::max(1.0 - g, 1e-7)));
  f[6] = static_cast<float>(std::log(std::max(m.w0 / std::max(plain_w0, 1e-300), 1e-7)));
}

// Solves the symmetric positive definite 6 x 6 system m x = b in place (Cholesky); false when a
// pivot is not clearly positive (the quadric is not determined by the points).
bool solve6(double m[6][6], double b[6], double tiny) {
  for (int c = 0; c < 6; ++c) {
    for (int k = 0; k < c; ++k) m[c][c] -= m[c][k] * m[c][k];
    if (!(m[c][c] > tiny)) return false;
    m[c][c] = std::sqrt(m[c][c]);
    for (int r = c + 1; r < 6; ++r) {
      for (int k = 0; k < c; ++k) m[r][c] -= m[r][k] * m[c][k];
      m[r][c] /= m[c][c];
    }
  }
  for (int r = 0; r < 6; ++r) {  // L y = b, then L^T x = y
    for (int k = 0; k < r; ++k) b[r] -= m[r][k] * b[k];
    b[r] /= m[r][r];
  }
  for (int r = 5; r >= 0; --r) {
    for (int k = r + 1; k < 6; ++k) b[r] -= m[k][r] * b[k];
    b[r] /= m[r][r];
  }
  return true;
}

// The jet candidate of one scale (scales.hpp): the quadric over the k nearest offsets under
// the plain fit's weights, in the frame of that fit's axis `plane`, coordinates over the radius.
// Where the quadric is not determined (e.g. the points lie on one scan line) it is the plane.
void fit_jet(const Neighbourhood& nb, std::size_t k, double radius, double r0, const float* plane,
             const float* guide, float* a, float* f) {
  const double n[3] = {plane[0], plane[1], plane[2]};
  int least = 0;
  for (int d = 1; d < 3; ++d)
    if (std::fabs(n[d]) < std::fabs(n[least])) least = d;
  double t1[3] = {0, 0, 0}, t2[3];
  t1[least] = 1.0;
  const double along = n[least];
  for (int d = 0; d < 3; ++d) t1[d] -= along * n[d];
  const double l1 = std::sqrt(t1[0] * t1[0] + t1[1] * t1[1] + t1[2] * t1[2]);
  for (int d = 0; d < 3; ++d) t1[d] /= l1;
  t2[0] = n[1] * t1[2] - n[2] * t1[1];
  t2[1] = n[2] * t1[0] - n[0] * t1[2];
  t2[2] = n[0] * t1[1] - n[1] * t1[0];
  // The frame coordinates over the radius and the weights, then the weighted normal equations
  // sum_j w_j phi_j phi_j^T and sum_j w_j phi_j z_j over the basis phi = (1, x, y, x^2, xy, y^2)
  // from the 15 distinct monomials x^a y^b (a + b <= 4) they hold, in two passes that keep
  // their sums in registers.
  constexpr std::size_t K = kScales[kJetScale[kJetCount - 1]];
  alignas(32) double X[K], Y[K], Z[K], W[K];
  const double inv_radius = 1.0 / radius;
  for (std::size_t j = 0; j < k; j += kLanes) {
    Lanes ux, uy, uz, w;
    load(ux, nb.x + j), load(uy, nb.y + j), load(uz, nb.z + j);
    const Lanes x = (ux * t1[0] + uy * t1[1] + uz * t1[2]) * inv_radius;
    const Lanes y = (ux * t2[0] + uy * t2[1] + uz * t2[2]) * inv_radius;
    const Lanes z = (ux * n[0] + uy * n[1] + uz * n[2]) * inv_radius;
    rim_weights(nb, j, inv_radius, w);
    std::memcpy(X + j, &x, sizeof x), std::memcpy(Y + j, &y, sizeof y);
    std::memcpy(Z + j, &z, sizeof z), std::memcpy(W + j, &w, sizeof w);
  }
  Lanes s00{}, s10{}, s01{}, s20{}, s11{}, s02{}, s30{}, s21{}, s12{}, s03{};
  for (std::size_t j = 0; j < k; j += kLanes) {
    Lanes x, y, w;
    load(x, X + j), load(y, Y + j), load(w, W + j);
    const Lanes wx = w * x, wy = w * y, wxx = wx * x, wxy = wx * y, wyy = wy * y;
    s00 += w, s10 += wx, s01 += wy, s20 += wxx, s11 += wxy, s02 += wyy;
    s30 += wxx * x, s21 += wxx * y, s12 += wxy * y, s03 += wyy * y;
  }
  Lanes s40{}, s31{}, s22{}, s13{}, s04{}, t0{}, tx{}, ty{}, txx{}, txy{}, tyy{}, tz{};
  for (std::size_t j = 0; j < k; j += kLanes) {
    Lanes x, y, z, w;
    load(x, X + j), load(y, Y + j), load(z, Z + j), load(w, W + j);
    const Lanes wxx = w * x * x, wxy = w * x * y, wyy = w * y * y, wz = w * z;
    s40 += wxx * x * x, s31 += wxx * x * y, s22 += wxx * y * y, s13 += wxy * y * y;
    s04 += wyy * y * y;
    const Lanes wzx = wz * x, wzy = wz * y;
    t0 += wz, tx += wzx, ty += wzy, txx += wzx * x, txy += wzx * y, tyy += wzy * y;
    tz += wz * z;
  }
  const double m00 = lane_sum(s00), m10 = lane_sum(s10), m20 = lane_sum(s01), m11 = lane_sum(s20),
               m21 = lane_sum(s11), m22 = lane_sum(s02), m31 = lane_sum(s30),
               m32 = lane_sum(s21), m42 = lane_sum(s12), m52 = lane_sum(s03),
               m33 = lane_sum(s40), m43 = lane_sum(s31), m44 = lane_sum(s22),
               m54 = lane_sum(s13), m55 = lane_sum(s04);
  const double m30 = m11, m40 = m21, m41 = m32, m50 = m22, m51 = m42, m53 = m44;
  const double b0 = lane_sum(t0), b1 = lane_sum(tx), b2 = lane_sum(ty), b3 = lane_sum(txx),
               b4 = lane_sum(txy), b5 = lane_sum(tyy), zz = lane_sum(tz), w0 = m00;
  double m[6][6] = {{m00}, {m10, m11}, {m20, m21, m22}, {m30, m31, m32, m33},
                    {m40, m41, m42, m43, m44}, {m50, m51, m52, m53, m54, m55}};
  const double b[6] = {b0, b1, b2, b3, b4, b5};
  double c[6];
  for (int r = 0; r < 6; ++r) c[r] = b[r];
  std::fill(f, f + kOwnFeatures, 0.0f);
  f[3] = static_cast<float>(std::log(radius / r0));
  for (int r = 0; r < 6; ++r) m[r][r] += 1e-9 * w0;  // a ridge far below any determined term
  if (!(w0 > 0) || !solve6(m, c, 1e-10 * w0)) {
    for (int d = 0; d < 3; ++d) a[d] = plane[d];
    return;
  }
  double v[3], len = 0;
  for (int d = 0; d < 3; ++d) {
    v[d] = n[d] - c[1] * t1[d] - c[2] * t2[d];
    len += v[d] * v[d];
  }
  len = std::sqrt(len);
  int big = 0;
  for (int d = 1; d < 3; ++d)
    if (std::fabs(v[d]) > std::fabs(v[big])) big = d;
  const double sign = v[big] < 0 ? -1.0 : 1.0;
  for (int d = 0; d < 3; ++d) a[d] = static_cast<float>(sign * v[d] / len);
  double fitted = 0;  // c . b = the fitted part of zz at the solution
  for (int r = 0; r < 6; ++r) fitted += c[r] * b[r];
  const double curvature = c[3] * c[3] + 0.5 * c[4] * c[4] + c[5] * c[5];
  f[0] = static_cast<float>(0.5 * std::log(std::max((zz - fitted) / w0, 1e-14)));
  f[1] = static_cast<float>(0.5 * std::log(std::max(curvature, 1e-14)));
  f[2] = static_cast<float>(0.5 * std::log(std::max(c[1] * c[1] + c[2] * c[2], 1e-14)));
  f[4] = static_cast<float>(std::fabs(c[0]));
  const double g =
      std::fabs(double(a[0]) * guide[0] + double(a[1]) * guide[1] + double(a[2]) * guide[2]);
  f[5] = static_cast<float>(std::log(std::max(1.0 - g, 1e-7)));
}

// Candidates of one neighbour row (self first, ascending distance): per scale a plain fit, the
// scale's k nearest points under the weights (1 - (d / r)^2)^2, which fade the ball's rim in and
// measured better than hard balls on held-out meshes, and a guided fit that also weights each
// neighbour by (g_i . g_j)^4 (sign-free: NGL's inside-out patches must not change it).
// Coordinates are relative to the point (well conditioned far from the origin); offsets and
// guide weights are computed once per neighbour, since the scales share their neighbours.
inline void fit_row(const double* xyz, const float* guides, std::size_t i, const std::int64_t* nb,
                    const float* dist, float* axes, float* features) {
  constexpr std::size_t K = Neighbourhood::K;
  const double* o = xyz + 3 * i;
  const float* gi = guides + 3 * i;
  Neighbourhood h;
  for (std::size_t j = 0; j < K; ++j) {
    const double* p = xyz + 3 * nb[j];
    h.x[j] = p[0] - o[0], h.y[j] = p[1] - o[1], h.z[j] = p[2] - o[2];
    h.dist[j] = dist[j];
    const float* gj = guides + 3 * nb[j];
    const double a = std::fabs(double(gi[0]) * gj[0] + double(gi[1]) * gj[1] + double(gi[2]) * gj[2]);
    h.agree4[j] = (a * a) * (a * a);
  }
  const double r0 = std::max(double(dist[kScales[0] - 1]), 1e-300);
  for (std::size_t s = 0; s < kScaleCount; ++s) {
    const std::size_t k = kScales[s];
    const double radius = std::max(double(dist[k - 1]), 1e-300), inv_radius = 1.0 / radius;
    const Moments plain = weighted_moments<false>(h, k, inv_radius);
    const Moments guided = weighted_moments<true>(h, k, inv_radius);
    const std::size_t t = kScaleCount + s;
    fit_candidate(plain, radius, r0, plain.w0, gi, axes + 3 * s, features + kScaleFeatures * s);
    fit_candidate(guided, radius, r0, plain.w0, gi, axes + 3 * t, features + kScaleFeatures * t);
  }
  for (std::size_t j = 0; j < kJetCount; ++j) {
    const std::size_t s = kJetScale[j], t = 2 * kScaleCount + j, k = kScales[s];
    fit_jet(h, k, std::max(double(dist[k - 1]), 1e-300), r0, axes + 3 * s, gi, axes + 3 * t,
            features + kScaleFeatures * t);
  }
  // The pairwise terms, each pair's once (the dot product is symmetric to the bit): candidate
  // s's list skips s, so t lands at t - 1 after it and s at s in t's.
  for (std::size_t s = 0; s < kCandidateCount; ++s) {
    const float* a = axes + 3 * s;
    for (std::size_t t = s + 1; t < kCandidateCount; ++t) {
      const float* b = axes + 3 * t;
      const double cos = std::fabs(double(a[0]) * b[0] + double(a[1]) * b[1] + double(a[2]) * b[2]);
      const float term = static_cast<float>(std::log(std::max(1.0 - cos, 1e-7)));
      features[kScaleFeatures * s + kOwnFeatures + t - 1] = term;
      features[kScaleFeatures * t + kOwnFeatures + s] = term;
    }
  }
}

// fit_row compiled for the baseline and, on x86, for AVX2 (flatten: everything it calls but the
// maths library is inlined and compiled for that set), picked once from the CPU.
using FitRow = void (*)(const double*, const float*, std::size_t, const std::int64_t*,
                        const float*, float*, float*);
__attribute__((flatten)) void fit_row_baseline(const double* xyz, const float* guides,
                                               std::size_t i, const std::int64_t* nb,
                                               const float* dist, float* axes, float* features) {
  fit_row(xyz, guides, i, nb, dist, axes, features);
}
#ifdef NGLO_RT_X86_KERNELS
__attribute__((target("avx2"), flatten)) void fit_row_avx2(const double* xyz, const float* guides,
                                                           std::size_t i, const std::int64_t* nb,
                                                           const float* dist, float* axes,
                                                           float* features) {
  fit_row(xyz, guides, i, nb, dist, axes, features);
}
#endif

FitRow pick_fit_row() {
#ifdef NGLO_RT_X86_KERNELS
  if (detail::kernel_level() >= detail::kAvx2) return fit_row_avx2;
#endif
  return fit_row_baseline;
}

}  // namespace

void scale_fits(const KnnIndex& index, const std::int64_t* rows, std::size_t count,
                const float* guides, int num_threads, float* axes, float* features) {
  const std::size_t k = kScales[kScaleCount - 1];
  if (index.size() < k)
    throw std::invalid_argument("scale fits need at least " + std::to_string(k) + " points, got " +
                                std::to_string(index.size()));
  if (axes == nullptr || features == nullptr) throw std::invalid_argument("null output pointer");
  if (guides == nullptr) throw std::invalid_argument("scale fits need guide normals");
  const double* xyz = index.centred_points();
  const std::size_t A = 3 * kCandidateCount, F = kScaleFeatures * kCandidateCount;
  static const FitRow fit = pick_fit_row();
  if (rows == nullptr) {
    if (count != index.size()) throw std::invalid_argument("count must equal the cloud size");
    index.visit_self(k, num_threads, [&](std::size_t i, const std::int64_t* nb, const float* d) {
      fit(xyz, guides, i, nb, d, axes + A * i, features + F * i);
    });
    return;
  }
  for (std::size_t s = 0; s < count; ++s)
    if (rows[s] < 0 || static_cast<std::size_t>(rows[s]) >= index.size())
      throw std::invalid_argument("row " + std::to_string(rows[s]) + " is not a point index");
  index.visit_rows(rows, count, k, num_threads,
                   [&](std::size_t s, const std::int64_t* nb, const float* d) {
                     fit(xyz, guides, static_cast<std::size_t>(rows[s]), nb, d, axes + A * s,
                             features + F * s);
                   });
}

namespace {
// The sign test of blend_axes and turn_to_sides: both decide a side with this same sum.
double side_dot(const float* v, const float* side) {
  return double(v[0]) * side[0] + double(v[1]) * side[1] + double(v[2]) * side[2];
}
}  // namespace

void turn_to_sides(float* normals, const float* sides, std::size_t count) {
  if (count != 0 && (normals == nullptr || sides == nullptr))
    throw std::invalid_argument("null pointer passed to turn_to_sides");
  for (std::size_t p = 0; p < count; ++p)
    if (side_dot(normals + 3 * p, sides + 3 * p) < 0)
      for (int d = 0; d < 3; ++d) normals[3 * p + d] = -normals[3 * p + d];
}

void blend_axes(const float* axes, const float* weights, std::size_t count, std::size_t S,
                const float* sides, float* out) {
  if (axes == nullptr || weights == nullptr || out == nullptr)
    throw std::invalid_argument("null pointer passed to blend_axes");
  if (S == 0) throw std::invalid_argument("blend_axes needs at least one candidate");
  for (std::size_t p = 0; p < count; ++p) {
    const float* a = axes + 3 * S * p;
    const float* w = weights + S * p;
    double v[3] = {0, 0, 0}, M[3][3] = {{0, 0, 0}, {0, 0, 0}, {0, 0, 0}};
    for (std::size_t s = 0; s < S; ++s) {
      const float* as = a + 3 * s;
      const double ws = std::max(0.0, double(w[s]));
      const double dot = double(as[0]) * a[0] + double(as[1]) * a[1] + double(as[2]) * a[2];
      const double sg = dot < 0 ? -ws : ws;
      for (int r = 0; r < 3; ++r) {
        v[r] += sg * as[r];
        for (int c = 0; c < 3; ++c) M[r][c] += ws * double(as[r]) * as[c];
      }
    }
    double len = std::sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]);
    if (!(len > 0)) {  // no weight at all: candidate 0
      for (int d = 0; d < 3; ++d) v[d] = a[d];
      len = 1;
    }
    for (int d = 0; d < 3; ++d) v[d] /= len;
    for (int it = 0; it < 3; ++it) {
      double u[3];
      for (int r = 0; r < 3; ++r) u[r] = M[r][0] * v[0] + M[r][1] * v[1] + M[r][2] * v[2];
      const double l = std::sqrt(u[0] * u[0] + u[1] * u[1] + u[2] * u[2]);
      if (!(l > 0)) break;
      for (int d = 0; d < 3; ++d) v[d] = u[d] / l;
    }
    // The side is taken from the float result, so that turning a blend made on one side to
    // another later (estimator.cpp: GVO beside NGL's fit) gives these bits.
    float f[3];
    for (int d = 0; d < 3; ++d) f[d] = static_cast<float>(v[d]);
    const float* side = sides ? sides + 3 * p : a;
    const float sg = side_dot(f, side) < 0 ? -1.0f : 1.0f;
    for (int d = 0; d < 3; ++d) out[3 * p + d] = sg * f[d];
  }
}

}  // namespace nglo
