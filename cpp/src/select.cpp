#include "nglo_rt/select.hpp"

#include <cmath>
#include <stdexcept>

#include "eigen3.hpp"

namespace nglo {

void weighted_plane_normals(const float* patches, const float* weights, std::size_t count,
                            std::size_t m, double power, float* out) {
  constexpr std::size_t kMaxPatch = 1024;  // PatchBuilder's limit too
  if (m > kMaxPatch) throw std::invalid_argument("weighted_plane_normals: patches hold at most 1024 points");
  for (std::size_t p = 0; p < count; ++p) {
    const float* x = patches + p * m * 3;
    const float* w = weights + p * m;
    double wj[kMaxPatch];  // each weight's power, computed once
    double sw = 0, mean[3] = {0, 0, 0};
    for (std::size_t j = 0; j < m; ++j) {
      wj[j] = std::pow(std::fmax(double(w[j]), 0.0), power) + 1e-12;
      sw += wj[j];
      for (int d = 0; d < 3; ++d) mean[d] += wj[j] * x[3 * j + d];
    }
    for (double& v : mean) v /= sw;
    double c[3][3] = {{0, 0, 0}, {0, 0, 0}, {0, 0, 0}};
    for (std::size_t j = 0; j < m; ++j) {
      double u[3];
      for (int d = 0; d < 3; ++d) u[d] = x[3 * j + d] - mean[d];
      for (int r = 0; r < 3; ++r)
        for (int q = r; q < 3; ++q) c[r][q] += wj[j] / sw * u[r] * u[q];
    }
    for (int r = 0; r < 3; ++r)
      for (int q = 0; q < r; ++q) c[r][q] = c[q][r];
    double values[3], vec[3][3];
    detail::symmetric_eigen3(c, values, vec);
    const double s = vec[0][2] < 0 ? -1.0 : 1.0;
    for (int d = 0; d < 3; ++d) out[3 * p + d] = static_cast<float>(s * vec[0][d]);
  }
}

void argmin_candidate(const float* candidates, const float* angles, std::size_t count,
                      std::size_t K, float* out) {
  for (std::size_t p = 0; p < count; ++p) {
    std::size_t best = 0;
    for (std::size_t j = 1; j < K; ++j)
      if (angles[p * K + j] < angles[p * K + best]) best = j;
    for (int d = 0; d < 3; ++d) out[3 * p + d] = candidates[(p * K + best) * 3 + d];
  }
}

void solve_from_angles(const float* candidates, const float* angles, std::size_t count,
                       std::size_t K, float* out) {
  const double half_pi = 0.5 * M_PI;
  for (std::size_t p = 0; p < count; ++p) {
    const float* v = candidates + p * K * 3;
    double a[3][3] = {{1e-6, 0, 0}, {0, 1e-6, 0}, {0, 0, 1e-6}};  // a tiny ridge
    double b[3] = {0, 0, 0};
    for (std::size_t j = 0; j < K; ++j) {
      const double c = std::cos(std::fmin(std::fmax(double(angles[p * K + j]), 0.0), half_pi));
      for (int r = 0; r < 3; ++r) {
        b[r] += c * v[3 * j + r];
        for (int q = 0; q < 3; ++q) a[r][q] += double(v[3 * j + r]) * v[3 * j + q];
      }
    }
    // Cramer's rule on the 3x3 normal equations.
    const double det = a[0][0] * (a[1][1] * a[2][2] - a[1][2] * a[2][1]) -
                       a[0][1] * (a[1][0] * a[2][2] - a[1][2] * a[2][0]) +
                       a[0][2] * (a[1][0] * a[2][1] - a[1][1] * a[2][0]);
    double n[3];
    for (int col = 0; col < 3; ++col) {
      double m[3][3];
      for (int r = 0; r < 3; ++r)
        for (int q = 0; q < 3; ++q) m[r][q] = q == col ? b[r] : a[r][q];
      n[col] = (m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1]) -
                m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0]) +
                m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])) / det;
    }
    const double len = std::sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2]);
    float* o = out + 3 * p;
    if (!(len > 1e-3) || !std::isfinite(len)) {
      argmin_candidate(v, angles + p * K, 1, K, o);
      continue;
    }
    const double side = n[0] * v[0] + n[1] * v[1] + n[2] * v[2];
    const double s = (side < 0 ? -1.0 : 1.0) / len;
    for (int d = 0; d < 3; ++d) o[d] = static_cast<float>(s * n[d]);
  }
}

}  // namespace nglo
