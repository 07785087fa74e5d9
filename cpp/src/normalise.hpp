// Brings a cloud to a scale where every later float32 and float64 step is safe.
#pragma once

#include <cstddef>
#include <vector>

namespace nglo::detail {

// A copy of `points` (n x 3 float64, finite) multiplied by a power of two so that its largest
// bounding-box extent lies in [1, 2): exact (no rounding) for all but subnormal inputs, so
// ordinary clouds give the same bits as before, and clouds of any scale in the float64 range
// (1e-310 ... 1e308) give the same normals; an axis without spread whose scaled value would
// overflow is set to 0. Throws std::invalid_argument when the points are not
// finite, all coincide (no extent) or span more than the float64 range. *exponent, if not null,
// receives e with scaled = points * 2^-e.
std::vector<double> scaled_to_unit_extent(const double* points, std::size_t n,
                                          int* exponent = nullptr);

// The checks above without the copy: the largest bounding-box extent of the points (finite,
// > 0), with the box in lo and hi.
double checked_extent(const double* points, std::size_t n, double lo[3], double hi[3]);

}  // namespace nglo::detail
