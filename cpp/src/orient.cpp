#include "orient.hpp"

#include <algorithm>
#include <cmath>
#include <stdexcept>
#include <vector>

#include "open_sky.hpp"
#include "sheets.hpp"
#include "single_view.hpp"

namespace nglo::detail {

double vertical_share(const float* normals, std::size_t n) {
  constexpr double kCos30 = 0.8660254037844386;
  std::size_t vertical = 0;
  for (std::size_t i = 0; i < n; ++i) vertical += std::fabs(normals[3 * i + 2]) >= kCos30;
  return n ? double(vertical) / double(n) : 0.0;
}

namespace {

void turn_all(float* normals, std::size_t n) {
  for (std::size_t i = 0; i < 3 * n; ++i) normals[i] = -normals[i];
}

// Faces the normals towards target(i) (a vector, any length; zero or non-finite: no opinion):
// the whole field turns if most face away; then normals facing away by more than `tolerance`
// (a cosine) are turned one by one.
template <class Target>
double face_targets(std::size_t n, Target&& target, float* normals, double tolerance = kGrazing) {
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
    if (cosine(i) >= -tolerance) continue;
    float* v = normals + 3 * i;
    for (int d = 0; d < 3; ++d) v[d] = -v[d];
    ++turned;
  }
  return double(turned) / double(n);
}

// The side an open scan's parts face. The largest connected part faces the side it bulges to:
// on a cap of a sphere, outward normals n satisfy n . (p - c) > 0 at every point p for the
// cap's centroid c. A smaller part (cut off by occlusion) is often too flat, or concave (the
// inside of an ear), to show a bulge of its own; when the largest part looks like one view (its
// mean normal is at least kViewLike long), the others face that mean normal, as everything a
// single sensor sees does; otherwise each faces its own bulge. An empty `part_of` is one part.
void face_bulge(const double* points, std::size_t n, const std::vector<std::uint32_t>& part_of,
                float* normals) {
  auto part = [&part_of](std::size_t i) { return part_of.empty() ? 0u : part_of[i]; };
  std::uint32_t parts = 1;
  for (std::uint32_t p : part_of) parts = std::max(parts, p + 1);
  std::vector<double> centre(3 * parts, 0.0), bulge(parts, 0.0), mean(3 * parts, 0.0);
  std::vector<std::size_t> count(parts, 0);
  for (std::size_t i = 0; i < n; ++i) {
    ++count[part(i)];
    for (int d = 0; d < 3; ++d) centre[3 * part(i) + d] += points[3 * i + d];
  }
  for (std::uint32_t p = 0; p < parts; ++p)
    for (int d = 0; d < 3; ++d) centre[3 * p + d] /= double(count[p]);
  for (std::size_t i = 0; i < n; ++i)
    for (int d = 0; d < 3; ++d) {
      bulge[part(i)] += normals[3 * i + d] * (points[3 * i + d] - centre[3 * part(i) + d]);
      mean[3 * part(i) + d] += normals[3 * i + d] / double(count[part(i)]);
    }
  const auto main = static_cast<std::uint32_t>(
      std::max_element(count.begin(), count.end()) - count.begin());
  const double s_main = bulge[main] < 0 ? -1.0 : 1.0;
  const double* m = &mean[3 * main];
  const bool view_like = std::sqrt(m[0] * m[0] + m[1] * m[1] + m[2] * m[2]) >= kViewLike;
  std::vector<double> side(parts);
  for (std::uint32_t p = 0; p < parts; ++p) {
    const double* q = &mean[3 * p];
    const double towards_main = s_main * (q[0] * m[0] + q[1] * m[1] + q[2] * m[2]);
    side[p] = p == main ? s_main : view_like ? towards_main : bulge[p];
  }
  for (std::size_t i = 0; i < n; ++i)
    if (side[part(i)] < 0)
      for (int d = 0; d < 3; ++d) normals[3 * i + d] = -normals[3 * i + d];
}

std::vector<std::uint32_t> consistent_sheets(const KnnIndex& index, int threads, float* normals,
                                             EstimateInfo& info) {
  std::size_t turned = 0;
  std::vector<std::uint32_t> part = make_sheets_consistent(index, threads, normals, &turned);
  info.sheet_turned = double(turned) / double(index.size());
  return part;
}

}  // namespace

void face_single_view(const KnnIndex& layers, int threads, float* normals, std::size_t n,
                      EstimateInfo& info, double* direction) {
  double mean[3] = {0, 0, 0};
  for (std::size_t i = 0; i < n; ++i)
    for (int d = 0; d < 3; ++d) mean[d] += normals[3 * i + d];
  const double len = std::sqrt(mean[0] * mean[0] + mean[1] * mean[1] + mean[2] * mean[2]);
  if (!(len >= kViewLike * double(n))) return;
  const double dir[3] = {mean[0] / len, mean[1] / len, mean[2] / len};
  if (two_layer_share(layers, threads, dir) > kSingleViewLayers) return;
  info.side = SideRule::View;
  if (direction != nullptr)
    for (int d = 0; d < 3; ++d) direction[d] = dir[d];
  info.turned = face_targets(n, [&dir](std::size_t, double* t) {
    for (int d = 0; d < 3; ++d) t[d] = dir[d];
  }, normals);
}

namespace {

// Auto's rules for an open cloud: the sheet pass, then up for a terrain-like cloud, else the
// bulge and single-view rules (the view's direction into view_dir when it applies).
void open_rule(const double* points, std::size_t n, const KnnIndex* index, int threads,
               float* normals, EstimateInfo& info, double* view_dir) {
  info.vertical_share = vertical_share(normals, n);
  const std::vector<std::uint32_t> part =
      index ? consistent_sheets(*index, threads, normals, info) : std::vector<std::uint32_t>();
  if (info.vertical_share >= kTerrainShare) {
    info.side = SideRule::Up;
    info.turned = face_targets(n, [](std::size_t, double* t) {
      t[0] = 0, t[1] = 0, t[2] = 1;
    }, normals, kClearlyDown);
  } else {
    info.side = SideRule::Bulge;
    face_bulge(points, n, part, normals);
    if (index) face_single_view(*index, threads, normals, n, info, view_dir);
  }
}

// The side rules; `index` null for a tiled cloud (no whole-cloud index: no sheet pass, whose work
// each tile did, and the bulge of the cloud as one part); `field` as apply_side_rule's.
void side_rule(const double* points, std::size_t n, const KnnIndex* index, int threads,
               const EstimateOptions& options, float* normals, EstimateInfo& info,
               const float* field, AutoSide auto_side) {
  info.vertical_share = vertical_share(normals, n);
  info.turned = 0;
  auto sheets = [&] {
    return index ? consistent_sheets(*index, threads, normals, info) : std::vector<std::uint32_t>();
  };
  switch (options.orient) {
    case Orient::Outward:
      info.side = SideRule::Outward;
      return;
    case Orient::Direction: {
      const double* v = options.direction;
      info.side = SideRule::Direction;
      sheets();
      info.turned = face_targets(n, [v](std::size_t, double* t) {
        for (int d = 0; d < 3; ++d) t[d] = v[d];
      }, normals);
      return;
    }
    case Orient::Viewpoint: {
      const double* s = options.viewpoints;
      const std::size_t stride = options.viewpoint_count == 1 ? 0 : 3;
      info.side = SideRule::Viewpoint;
      sheets();
      auto towards_sensor = [&](std::size_t i, double* t) {
        for (int d = 0; d < 3; ++d) t[d] = s[stride * i + d] - points[3 * i + d];
      };
      info.turned = face_targets(n, towards_sensor, normals);
      if (index)
        info.turned +=
            double(settle_grazing(*index, nullptr, n, threads, points, options, normals)) /
            double(n);
      return;
    }
    case Orient::Auto:
      break;
  }
  if (auto_side == AutoSide::Outward) {  // an inside, or too noisy to tell, not terrain-like
    info.side = SideRule::Outward;
    return;
  }
  if (auto_side == AutoSide::Inward) {  // an inside open to the sky: a scene seen from within
    info.side = SideRule::Inward;
    turn_all(normals, n);
    return;
  }
  if (field == nullptr) {
    open_rule(points, n, index, threads, normals, info, nullptr);
    return;
  }
  // The rule is decided on NGL's field, whose sides the refined normals were given: the sheet
  // pass links patches by how their normals agree, and sharper refined normals across thin
  // parts (legs, ears) split and turned parts that NGL's smoother field keeps together (one view
  // of a thin-legged shape came out half inside-out). Its turns carry over point by point; the
  // per-point facing of the up and view rules then runs on the refined normals, which are
  // closer to the truth where a surface is seen at a grazing angle.
  std::vector<float> decided(field, field + 3 * n);
  double view_dir[3] = {0, 0, 0};
  open_rule(points, n, index, threads, decided.data(), info, view_dir);
  for (std::size_t i = 0; i < n; ++i) {
    float* v = normals + 3 * i;
    const float* u = decided.data() + 3 * i;
    if (double(v[0]) * u[0] + double(v[1]) * u[1] + double(v[2]) * u[2] < 0)
      for (int d = 0; d < 3; ++d) v[d] = -v[d];
  }
  if (info.side == SideRule::Up)
    info.turned += face_targets(n, [](std::size_t, double* t) {
      t[0] = 0, t[1] = 0, t[2] = 1;
    }, normals, kClearlyDown);
  else if (info.side == SideRule::View)
    info.turned += face_targets(n, [&view_dir](std::size_t, double* t) {
      for (int d = 0; d < 3; ++d) t[d] = view_dir[d];
    }, normals);
}

}  // namespace

std::size_t settle_grazing(const KnnIndex& index, const std::uint32_t* ids, std::size_t decide,
                           int threads, const double* points, const EstimateOptions& options,
                           float* normals) {
  const std::size_t m = index.size();
  auto id = [ids](std::size_t j) { return ids ? std::size_t(ids[j]) : j; };
  const double* s = options.viewpoints;
  const std::size_t stride = options.viewpoint_count == 1 ? 0 : 3;
  std::vector<double> clear(m, 0.0);  // (|cosine| - band) of the clear normals, else 0
  std::vector<std::int64_t> band;     // subset rows of the normals near grazing, to decide
  for (std::size_t j = 0; j < m; ++j) {
    const std::size_t i = id(j);
    double t[3];
    for (int d = 0; d < 3; ++d) t[d] = s[stride * i + d] - points[3 * i + d];
    const double len = std::sqrt(t[0] * t[0] + t[1] * t[1] + t[2] * t[2]);
    if (!(len > 0) || !std::isfinite(len)) continue;  // at the sensor: neither votes nor decided
    const float* v = normals + 3 * i;
    const double c = std::fabs(v[0] * t[0] + v[1] * t[1] + v[2] * t[2]) / len;
    if (c >= kGrazingBand)
      clear[j] = c - kGrazingBand;
    else if (j < decide)
      band.push_back(static_cast<std::int64_t>(j));
  }
  const std::size_t k = std::min<std::size_t>(kGrazingVoters + 1, m);
  if (band.empty() || k < 2) return 0;
  std::vector<signed char> turn(band.size(), 0);
  index.visit_rows(band.data(), band.size(), k, threads,
                   [&](std::size_t r, const std::int64_t* nb, const float*) {
                     const float* a = normals + 3 * id(std::size_t(band[r]));
                     double vote = 0, total = 0, weight = 0;
                     for (std::size_t j = 1; j < k; ++j) {
                       const float* b = normals + 3 * id(std::size_t(nb[j]));
                       const double d = double(a[0]) * b[0] + double(a[1]) * b[1] +
                                        double(a[2]) * b[2];
                       vote += clear[nb[j]] * d * d * d;
                       total += clear[nb[j]] * std::fabs(d * d * d);
                       weight += clear[nb[j]];
                     }
                     // against: (total - vote) / 2 > kGrazingMajority * total
                     turn[r] = total > kGrazingAgreement * weight &&
                               vote < (1 - 2 * kGrazingMajority) * total;
                   });
  std::size_t turned = 0;
  for (std::size_t r = 0; r < band.size(); ++r) {
    if (!turn[r]) continue;
    float* v = normals + 3 * id(std::size_t(band[r]));
    for (int d = 0; d < 3; ++d) v[d] = -v[d];
    ++turned;
  }
  return turned;
}

void apply_side_rule(const double* points, std::size_t n, const KnnIndex& index, int threads,
                     const EstimateOptions& options, float* normals, EstimateInfo& info,
                     const float* field) {
  const AutoSide side = options.orient == Orient::Auto
                            ? auto_side(index, threads, field ? field : normals, info)
                            : AutoSide::Open;  // not used: the rule is the one asked for
  side_rule(points, n, &index, threads, options, normals, info, field, side);
}

void apply_tiled_side_rule(const double* points, std::size_t n, const EstimateOptions& options,
                           float* normals, EstimateInfo& info, AutoSide side) {
  side_rule(points, n, nullptr, 1, options, normals, info, nullptr, side);
}

AutoSide auto_side(const KnnIndex& index, int threads, const float* field, EstimateInfo& info) {
  const bool terrain_like = vertical_share(field, index.size()) >= kTerrainShare;
  if (!info.parity_checked) return terrain_like ? AutoSide::Open : AutoSide::Outward;
  if (!info.closed) return AutoSide::Open;
  if (terrain_like) {
    if (info.ngl.parity_scattered || sky_share(index, threads, field) >= kSkyOpen) {
      info.closed = false;
      return AutoSide::Open;
    }
    return AutoSide::Outward;
  }
  const double h = point_spacing(index, threads);
  const SkyOpen sky = sky_open_points(index, h, field);
  if (!sky.points.empty() && double(sky.points.size()) >= kSkyInside * double(sky.down) &&
      enclosed_share(index, h, sky.points) >= kEnclosedInside) {
    info.closed = false;
    return AutoSide::Inward;
  }
  return AutoSide::Outward;
}

}  // namespace nglo::detail
