#include "normalise.hpp"

#include <algorithm>
#include <cmath>
#include <stdexcept>
#include <string>

namespace nglo::detail {

double checked_extent(const double* points, std::size_t n, double lo[3], double hi[3]) {
  if (points == nullptr) throw std::invalid_argument("points is a null pointer");
  if (n == 0) throw std::invalid_argument("points is empty");
  for (int d = 0; d < 3; ++d) lo[d] = hi[d] = points[d];
  for (std::size_t i = 0; i < 3 * n; ++i) {
    if (!std::isfinite(points[i]))
      throw std::invalid_argument("points contain a non-finite value at row " +
                                  std::to_string(i / 3));
    lo[i % 3] = std::min(lo[i % 3], points[i]);
    hi[i % 3] = std::max(hi[i % 3], points[i]);
  }
  double extent = 0;
  for (int d = 0; d < 3; ++d) extent = std::max(extent, hi[d] - lo[d]);
  if (!std::isfinite(extent))
    throw std::invalid_argument("points span more than the float64 range (extent overflows)");
  if (extent == 0) throw std::invalid_argument("all points coincide: normals are undefined");
  return extent;
}

std::vector<double> scaled_to_unit_extent(const double* points, std::size_t n, int* exponent) {
  double lo[3], hi[3];
  const double extent = checked_extent(points, n, lo, hi);
  const int e = std::ilogb(extent);  // extent * 2^-e in [1, 2)
  if (exponent != nullptr) *exponent = e;
  std::vector<double> out(3 * n);
  bool overflow = false;
  for (std::size_t i = 0; i < 3 * n; ++i) {
    out[i] = std::ldexp(points[i], -e);
    overflow |= std::isinf(out[i]);
  }
  // Distinct coordinates differ by at least 2^-52 of their magnitude, so only an axis without
  // spread (a flat cloud) can overflow here, e.g. z = 1e10 under x, y spanning 1e-300: such
  // axes are centred first (the others keep their exact scaling).
  if (overflow)
    for (std::size_t i = 0; i < 3 * n; ++i)
      if (hi[i % 3] == lo[i % 3]) out[i] = 0;
  return out;
}

}  // namespace nglo::detail
