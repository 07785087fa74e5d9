#include "nglo_rt/scales.hpp"

#include <algorithm>
#include <cmath>
#include <stdexcept>
#include <string>

#include "eigen3.hpp"

namespace nglo {

namespace {

// Weighted sums of one fit: total weight, first and second moments of the offsets.
struct Moments {
  double w0 = 0, s1[3] = {0, 0, 0}, s2[3][3] = {{0, 0, 0}, {0, 0, 0}, {0, 0, 0}};
};

// The moments of the k nearest offsets u under the weights (1 - (d / radius)^2)^2, plain and
// times agree4 (guided). The sums run in locals, which the compiler keeps in registers (in the
// struct they went through memory at every term); each is the same sum in the same order.
void weighted_moments(const double (*u)[3], const double* agree4, const float* dist,
                      std::size_t k, double radius, Moments& plain, Moments& guided) {
  double pw = 0, p0 = 0, p1 = 0, p2 = 0, p00 = 0, p01 = 0, p02 = 0, p11 = 0, p12 = 0, p22 = 0;
  double gw = 0, g0 = 0, g1 = 0, g2 = 0, g00 = 0, g01 = 0, g02 = 0, g11 = 0, g12 = 0, g22 = 0;
  for (std::size_t j = 0; j < k; ++j) {
    const double q = double(dist[j]) / radius;
    const double w = (1.0 - q * q) * (1.0 - q * q);
    const double x = u[j][0], y = u[j][1], z = u[j][2];
    const double wx = w * x, wy = w * y, wz = w * z;
    pw += w, p0 += wx, p1 += wy, p2 += wz;
    p00 += wx * x, p01 += wx * y, p02 += wx * z, p11 += wy * y, p12 += wy * z, p22 += wz * z;
    const double v = w * agree4[j];
    const double vx = v * x, vy = v * y, vz = v * z;
    gw += v, g0 += vx, g1 += vy, g2 += vz;
    g00 += vx * x, g01 += vx * y, g02 += vx * z, g11 += vy * y, g12 += vy * z, g22 += vz * z;
  }
  auto store = [](Moments& m, double w, double a, double b, double c, double aa, double ab,
                  double ac, double bb, double bc, double cc) {
    m.w0 = w;
    m.s1[0] = a, m.s1[1] = b, m.s1[2] = c;
    m.s2[0][0] = aa, m.s2[0][1] = ab, m.s2[0][2] = ac, m.s2[1][1] = bb, m.s2[1][2] = bc;
    m.s2[2][2] = cc;
  };
  store(plain, pw, p0, p1, p2, p00, p01, p02, p11, p12, p22);
  store(guided, gw, g0, g1, g2, g00, g01, g02, g11, g12, g22);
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

// The jet candidate of one scale (scales.hpp): the quadric over the k nearest offsets u under
// the plain fit's weights, in the frame of that fit's axis `plane`, coordinates over the radius.
// Where the quadric is not determined (e.g. the points lie on one scan line) it is the plane.
void fit_jet(const double (*u)[3], const float* dist, std::size_t k, double radius, double r0,
             const float* plane, const float* guide, float* a, float* f) {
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
  // The weighted normal equations sum_j w_j phi_j phi_j^T and sum_j w_j phi_j z_j over the
  // basis phi = (1, x, y, x^2, xy, y^2), lower triangle only. Written out term by term so the sums
  // stay in registers (in arrays they went through memory); each is the sum of
  // (w phi_r) phi_c in neighbour order, where w phi_0 = w exactly.
  double m00 = 0, m10 = 0, m11 = 0, m20 = 0, m21 = 0, m22 = 0, m30 = 0, m31 = 0, m32 = 0,
         m33 = 0, m40 = 0, m41 = 0, m42 = 0, m43 = 0, m44 = 0, m50 = 0, m51 = 0, m52 = 0,
         m53 = 0, m54 = 0, m55 = 0;
  double b0 = 0, b1 = 0, b2 = 0, b3 = 0, b4 = 0, b5 = 0, zz = 0, w0 = 0;
  for (std::size_t j = 0; j < k; ++j) {
    const double q = double(dist[j]) / radius;
    const double w = (1.0 - q * q) * (1.0 - q * q);
    const double* v = u[j];
    const double x = (v[0] * t1[0] + v[1] * t1[1] + v[2] * t1[2]) / radius;
    const double y = (v[0] * t2[0] + v[1] * t2[1] + v[2] * t2[2]) / radius;
    const double z = (v[0] * n[0] + v[1] * n[1] + v[2] * n[2]) / radius;
    const double p1 = x, p2 = y, p3 = x * x, p4 = x * y, p5 = y * y;
    const double w1 = w * p1, w2 = w * p2, w3 = w * p3, w4 = w * p4, w5 = w * p5;
    b0 += w * z, b1 += w1 * z, b2 += w2 * z, b3 += w3 * z, b4 += w4 * z, b5 += w5 * z;
    m00 += w;
    m10 += w1, m11 += w1 * p1;
    m20 += w2, m21 += w2 * p1, m22 += w2 * p2;
    m30 += w3, m31 += w3 * p1, m32 += w3 * p2, m33 += w3 * p3;
    m40 += w4, m41 += w4 * p1, m42 += w4 * p2, m43 += w4 * p3, m44 += w4 * p4;
    m50 += w5, m51 += w5 * p1, m52 += w5 * p2, m53 += w5 * p3, m54 += w5 * p4, m55 += w5 * p5;
    zz += w * z * z;
    w0 += w;
  }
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
void fit_row(const double* xyz, const float* guides, std::size_t i, const std::int64_t* nb,
             const float* dist, float* axes, float* features) {
  constexpr std::size_t K = kScales[kScaleCount - 1];
  const double* o = xyz + 3 * i;
  const float* gi = guides + 3 * i;
  double u[K][3], agree4[K];
  for (std::size_t j = 0; j < K; ++j) {
    for (int d = 0; d < 3; ++d) u[j][d] = xyz[3 * nb[j] + d] - o[d];
    const float* gj = guides + 3 * nb[j];
    const double a = std::fabs(double(gi[0]) * gj[0] + double(gi[1]) * gj[1] + double(gi[2]) * gj[2]);
    agree4[j] = (a * a) * (a * a);
  }
  const double r0 = std::max(double(dist[kScales[0] - 1]), 1e-300);
  for (std::size_t s = 0; s < kScaleCount; ++s) {
    const std::size_t k = kScales[s];
    const double radius = std::max(double(dist[k - 1]), 1e-300);
    Moments plain, guided;
    weighted_moments(u, agree4, dist, k, radius, plain, guided);
    const std::size_t t = kScaleCount + s;
    fit_candidate(plain, radius, r0, plain.w0, gi, axes + 3 * s, features + kScaleFeatures * s);
    fit_candidate(guided, radius, r0, plain.w0, gi, axes + 3 * t, features + kScaleFeatures * t);
  }
  for (std::size_t j = 0; j < kJetCount; ++j) {
    const std::size_t s = kJetScale[j], t = 2 * kScaleCount + j, k = kScales[s];
    fit_jet(u, dist, k, std::max(double(dist[k - 1]), 1e-300), r0, axes + 3 * s, gi, axes + 3 * t,
            features + kScaleFeatures * t);
  }
  for (std::size_t s = 0; s < kCandidateCount; ++s) {
    float* f = features + kScaleFeatures * s + kOwnFeatures;
    const float* a = axes + 3 * s;
    for (std::size_t t = 0; t < kCandidateCount; ++t) {
      if (t == s) continue;
      const float* b = axes + 3 * t;
      const double cos = std::fabs(double(a[0]) * b[0] + double(a[1]) * b[1] + double(a[2]) * b[2]);
      *f++ = static_cast<float>(std::log(std::max(1.0 - cos, 1e-7)));
    }
  }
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
  if (rows == nullptr) {
    if (count != index.size()) throw std::invalid_argument("count must equal the cloud size");
    index.visit_self(k, num_threads, [&](std::size_t i, const std::int64_t* nb, const float* d) {
      fit_row(xyz, guides, i, nb, d, axes + A * i, features + F * i);
    });
    return;
  }
  for (std::size_t s = 0; s < count; ++s)
    if (rows[s] < 0 || static_cast<std::size_t>(rows[s]) >= index.size())
      throw std::invalid_argument("row " + std::to_string(rows[s]) + " is not a point index");
  index.visit_rows(rows, count, k, num_threads,
                   [&](std::size_t s, const std::int64_t* nb, const float* d) {
                     fit_row(xyz, guides, static_cast<std::size_t>(rows[s]), nb, d, axes + A * s,
                             features + F * s);
                   });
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
    const float* side = sides ? sides + 3 * p : a;
    const double dot = v[0] * side[0] + v[1] * side[1] + v[2] * side[2];
    const double sg = dot < 0 ? -1.0 : 1.0;
    for (int d = 0; d < 3; ++d) out[3 * p + d] = static_cast<float>(sg * v[d]);
  }
}

}  // namespace nglo
