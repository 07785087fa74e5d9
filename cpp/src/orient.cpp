#include "orient.hpp"

#include <cmath>
#include <stdexcept>

namespace nglo::detail {

namespace {

constexpr double kCos30 = 0.8660254037844386;

void turn_all(float* normals, std::size_t n) {
  for (std::size_t i = 0; i < 3 * n; ++i) normals[i] = -normals[i];
}

// Faces each normal towards target(i) (a vector, any length; zero or non-finite: no opinion).
template <class Target>
double face_targets(std::size_t n, Target&& target, float* normals) {
  auto cosine = [&](std::size_t i) {
    double t[3];
    target(i, t);
    const double len = std::sqrt(t[0] * t[0] + t[1] * t[1] + t[2] * t[2]);
    if (!(len > 0) || !std::isfinite(len)) return 0.0;
    const float* v = normals + 3 * i;
    return (v[0] * t[0] + v[1] * t[1] + v[2] * t[2]) / len;
  };
  double sum = 0;
  for (std::size_t i = 0; i < n; ++i) sum += cosine(i);
  if (sum < 0) turn_all(normals, n);
  std::size_t turned = 0;
  for (std::size_t i = 0; i < n; ++i) {
    if (cosine(i) >= -kGrazing) continue;
    float* v = normals + 3 * i;
    for (int d = 0; d < 3; ++d) v[d] = -v[d];
    ++turned;
  }
  return double(turned) / double(n);
}

double vertical_share(const float* normals, std::size_t n) {
  std::size_t vertical = 0;
  for (std::size_t i = 0; i < n; ++i) vertical += std::fabs(normals[3 * i + 2]) >= kCos30;
  return double(vertical) / double(n);
}

// Turns the field so that it faces the side the cloud bulges to: on a cap of a sphere, outward
// normals n satisfy n . (p - c) > 0 at every point p for the cap's centroid c.
void face_bulge(const double* points, std::size_t n, float* normals) {
  double c[3] = {0, 0, 0};
  for (std::size_t i = 0; i < n; ++i)
    for (int d = 0; d < 3; ++d) c[d] += points[3 * i + d] / double(n);
  double sum = 0;
  for (std::size_t i = 0; i < n; ++i)
    for (int d = 0; d < 3; ++d) sum += normals[3 * i + d] * (points[3 * i + d] - c[d]);
  if (sum < 0) turn_all(normals, n);
}

}  // namespace

void apply_side_rule(const double* points, std::size_t n, const EstimateOptions& options,
                     float* normals, EstimateInfo& info) {
  info.vertical_share = vertical_share(normals, n);
  info.turned = 0;
  switch (options.orient) {
    case Orient::Outward:
      info.side = SideRule::Outward;
      return;
    case Orient::Direction: {
      const double* v = options.direction;
      info.side = SideRule::Direction;
      info.turned = face_targets(n, [v](std::size_t, double* t) {
        for (int d = 0; d < 3; ++d) t[d] = v[d];
      }, normals);
      return;
    }
    case Orient::Viewpoint: {
      const double* s = options.viewpoints;
      const std::size_t stride = options.viewpoint_count == 1 ? 0 : 3;
      info.side = SideRule::Viewpoint;
      info.turned = face_targets(n, [&](std::size_t i, double* t) {
        for (int d = 0; d < 3; ++d) t[d] = s[stride * i + d] - points[3 * i + d];
      }, normals);
      return;
    }
    case Orient::Auto:
      break;
  }
  if (info.closed || !info.parity_checked) {  // an inside, or too noisy to tell: outward
    info.side = SideRule::Outward;
  } else if (info.vertical_share >= kTerrainShare) {
    info.side = SideRule::Up;
    info.turned = face_targets(n, [](std::size_t, double* t) {
      t[0] = 0, t[1] = 0, t[2] = 1;
    }, normals);
  } else {
    info.side = SideRule::Bulge;
    face_bulge(points, n, normals);
  }
}

}  // namespace nglo::detail
