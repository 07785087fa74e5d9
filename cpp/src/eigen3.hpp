// Eigen-decomposition of a symmetric 3x3 matrix by cyclic Jacobi rotations: slower than a closed
// form but accurate for the nearly degenerate spectra of flat neighbourhoods.
#pragma once

#include <cmath>
#include <utility>

namespace nglo::detail {

// a: symmetric 3x3 (row-major; overwritten). On return values[0] <= values[1] <= values[2] and
// vectors[j] (j-th row) is the unit eigenvector of values[j].
inline void symmetric_eigen3(double a[3][3], double values[3], double vectors[3][3]) {
  double v[3][3] = {{1, 0, 0}, {0, 1, 0}, {0, 0, 1}};  // columns are eigenvectors
  for (int sweep = 0; sweep < 32; ++sweep) {
    const double off = a[0][1] * a[0][1] + a[0][2] * a[0][2] + a[1][2] * a[1][2];
    const double diag = a[0][0] * a[0][0] + a[1][1] * a[1][1] + a[2][2] * a[2][2];
    if (off <= 1e-30 * diag || off == 0.0) break;
    for (int p = 0; p < 2; ++p) {
      for (int q = p + 1; q < 3; ++q) {
        if (a[p][q] == 0.0) continue;
        const double theta = (a[q][q] - a[p][p]) / (2.0 * a[p][q]);
        const double t = (theta >= 0 ? 1.0 : -1.0) / (std::fabs(theta) + std::sqrt(theta * theta + 1.0));
        const double c = 1.0 / std::sqrt(t * t + 1.0), s = t * c;
        for (int r = 0; r < 3; ++r) {  // A <- A J
          const double arp = a[r][p], arq = a[r][q];
          a[r][p] = c * arp - s * arq;
          a[r][q] = s * arp + c * arq;
        }
        for (int r = 0; r < 3; ++r) {  // A <- J^T A
          const double apr = a[p][r], aqr = a[q][r];
          a[p][r] = c * apr - s * aqr;
          a[q][r] = s * apr + c * aqr;
        }
        for (int r = 0; r < 3; ++r) {
          const double vrp = v[r][p], vrq = v[r][q];
          v[r][p] = c * vrp - s * vrq;
          v[r][q] = s * vrp + c * vrq;
        }
      }
    }
  }
  int order[3] = {0, 1, 2};
  for (int i = 0; i < 3; ++i)
    for (int j = i + 1; j < 3; ++j)
      if (a[order[j]][order[j]] < a[order[i]][order[i]]) std::swap(order[i], order[j]);
  for (int j = 0; j < 3; ++j) {
    values[j] = a[order[j]][order[j]];
    for (int r = 0; r < 3; ++r) vectors[j][r] = v[r][order[j]];
  }
}

// Unit least-variance axis of a covariance c (overwritten) into out, turned so that its largest
// component is positive (the sign rule of every PCA normal here), and the eigenvalues, ascending.
// A zero covariance (all points coincide) has no plane: out = (0, 0, 1), returns false.
inline bool least_variance_axis(double c[3][3], double values[3], float* out) {
  if (!(c[0][0] + c[1][1] + c[2][2] > 0.0)) {
    out[0] = 0.0f, out[1] = 0.0f, out[2] = 1.0f;
    return false;
  }
  double vectors[3][3];
  symmetric_eigen3(c, values, vectors);
  const double* n = vectors[0];
  int big = 0;
  for (int d = 1; d < 3; ++d)
    if (std::fabs(n[d]) > std::fabs(n[big])) big = d;
  const double sign = n[big] < 0 ? -1.0 : 1.0;
  const double len = std::sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2]);
  for (int d = 0; d < 3; ++d) out[d] = static_cast<float>(sign * n[d] / len);
  return true;
}

}  // namespace nglo::detail
