#include "nglo_rt/pca.hpp"

#include <cmath>
#include <stdexcept>

#include "eigen3.hpp"

namespace nglo {

void pca_normals(const KnnIndex& index, std::size_t k, int num_threads, float* normals) {
  if (normals == nullptr) throw std::invalid_argument("normals is a null pointer");
  const double* xyz = index.centred_points();
  index.visit_self(k, num_threads, [&](std::size_t i, const std::int64_t* nb, const float*) {
    double mean[3] = {0, 0, 0};
    for (std::size_t j = 0; j < k; ++j)
      for (int d = 0; d < 3; ++d) mean[d] += xyz[3 * nb[j] + d];
    for (int d = 0; d < 3; ++d) mean[d] /= static_cast<double>(k);
    double c[3][3] = {{0, 0, 0}, {0, 0, 0}, {0, 0, 0}};
    for (std::size_t j = 0; j < k; ++j) {
      double u[3];
      for (int d = 0; d < 3; ++d) u[d] = xyz[3 * nb[j] + d] - mean[d];
      for (int r = 0; r < 3; ++r)
        for (int s = r; s < 3; ++s) c[r][s] += u[r] * u[s];
    }
    c[1][0] = c[0][1];
    c[2][0] = c[0][2];
    c[2][1] = c[1][2];
    float* out = normals + 3 * i;
    if (c[0][0] + c[1][1] + c[2][2] == 0.0) {  // all neighbours coincide: no plane
      out[0] = 0.0f, out[1] = 0.0f, out[2] = 1.0f;
      return;
    }
    double values[3], vectors[3][3];
    detail::symmetric_eigen3(c, values, vectors);
    const double* n = vectors[0];
    int big = 0;
    for (int d = 1; d < 3; ++d)
      if (std::fabs(n[d]) > std::fabs(n[big])) big = d;
    const double sign = n[big] < 0 ? -1.0 : 1.0;
    const double len = std::sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2]);
    for (int d = 0; d < 3; ++d) out[d] = static_cast<float>(sign * n[d] / len);
  });
}

}  // namespace nglo
