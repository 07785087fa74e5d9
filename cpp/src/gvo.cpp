#include "nglo_rt/gvo.hpp"

#include <cmath>
#include <stdexcept>
#include <string>
#include <vector>

#include "nglo_rt/patch.hpp"
#include "nglo_rt/select.hpp"
#include "ort_runtime.hpp"
#include "parallel.hpp"

namespace nglo {

struct GvoRefiner::Impl {
  GvoOptions options;
  int threads;
  std::size_t m = 0;
  std::size_t code = 0;
  std::unique_ptr<detail::OrtModel> encoder, head;
};

GvoRefiner::GvoRefiner(const GvoOptions& options, int num_threads) : impl_(new Impl) {
  Impl& s = *impl_;
  s.options = options;
  s.threads = resolve_threads(num_threads);
  if (options.counts.empty() || options.counts.size() != options.factors.size())
    throw std::invalid_argument("GvoOptions: counts and factors must be non-empty, of equal length");
  for (std::size_t c : options.counts) s.m += c;
  if (options.candidates < 3 && options.selection == 0)
    throw std::invalid_argument("the least-squares selection needs at least 3 candidates");
  if (options.selection < 0 || options.selection > 2)
    throw std::invalid_argument("selection must be 0 (solve), 1 (argmin) or 2 (plane)");
  if (options.chunk < 1) throw std::invalid_argument("chunk must be >= 1");
  if (options.model_dir.empty()) throw std::invalid_argument("GvoOptions.model_dir is empty");
  const OrtApi& api = detail::ort_api(options.onnxruntime_library);
  s.encoder = std::make_unique<detail::OrtModel>(api, options.model_dir + "/gvo_encoder.onnx",
                                                 s.threads, std::vector<std::string>{"features"},
                                                 std::vector<std::string>{"code", "scores"});
  s.head = std::make_unique<detail::OrtModel>(api, options.model_dir + "/gvo_head.onnx", s.threads,
                                              std::vector<std::string>{"code", "candidates"},
                                              std::vector<std::string>{"angles"});
  const std::int64_t width = s.encoder->output_dim(0, 1);
  if (width <= 0) throw std::runtime_error("GVO encoder: its code output has no fixed width");
  s.code = static_cast<std::size_t>(width);
}

GvoRefiner::~GvoRefiner() = default;

const GvoOptions& GvoRefiner::options() const { return impl_->options; }
std::size_t GvoRefiner::code_size() const { return impl_->code; }
std::size_t GvoRefiner::patch_size() const { return impl_->m; }
std::size_t GvoRefiner::min_points() const { return 4 * impl_->m; }

void GvoRefiner::encode(const float* features, std::size_t count, float* code, float* scores) const {
  const auto m = static_cast<std::int64_t>(impl_->m);
  const auto c = static_cast<std::int64_t>(count);
  impl_->encoder->run({{const_cast<float*>(features), {c, m, std::int64_t(kPatchFeatures)}}},
                      {{code, {c, std::int64_t(impl_->code)}}, {scores, {c, m}}});
}

void GvoRefiner::angles(const float* code, const float* candidates, std::size_t count,
                        std::size_t K, float* angles) const {
  const auto c = static_cast<std::int64_t>(count);
  impl_->head->run({{const_cast<float*>(code), {c, std::int64_t(impl_->code)}},
                    {const_cast<float*>(candidates), {c, std::int64_t(K), 3}}},
                   {{angles, {c, std::int64_t(K)}}});
}

void GvoRefiner::refine(const KnnIndex& index, const float* coarse, std::uint64_t seed,
                        float* normals, float* confidence) const {
  const Impl& s = *impl_;
  const std::size_t n = index.size(), m = s.m, K = s.options.candidates;
  if (n < min_points())
    throw std::invalid_argument("GVO needs at least " + std::to_string(min_points()) +
                                " points, got " + std::to_string(n));
  const PatchBuilder builder(index, s.options.counts, s.options.factors);
  if (coarse == nullptr || normals == nullptr) throw std::invalid_argument("null pointer passed to refine");
  const std::size_t chunk = std::min(s.options.chunk, n);
  std::vector<std::int64_t> rows(chunk);
  std::vector<float> patches(chunk * m * 3), features(chunk * m * kPatchFeatures), frames(chunk * 9),
      code(chunk * s.code),
      scores(chunk * m), centre(chunk * 3), cand(chunk * K * 3), ang(chunk * K), best(chunk * 3),
      own(chunk);
  const double spread = s.options.spread_deg * M_PI / 180.0;
  // Chunks follow the kd-tree's leaf order: each chunk is a compact region, so its neighbour
  // searches stay in cache. Output rows are written back by point index.
  const std::size_t* order = index.leaf_order();
  for (std::size_t begin = 0; begin < n; begin += chunk) {
    const std::size_t c = std::min(chunk, n - begin);
    for (std::size_t j = 0; j < c; ++j) rows[j] = static_cast<std::int64_t>(order[begin + j]);
    builder.build(rows.data(), c, coarse, s.threads, patches.data(), features.data(), frames.data());
    encode(features.data(), c, code.data(), scores.data());
    detail::parallel_for(c, 256, s.threads, [&](std::size_t b, std::size_t e) {
      weighted_plane_normals(patches.data() + b * m * 3, scores.data() + b * m, e - b, m,
                             s.options.score_power, best.data() + 3 * b);
    });
    if (s.options.selection != 2) {
      cap_candidates(best.data(), c, K, spread, seed + begin, s.threads, cand.data());
      angles(code.data(), cand.data(), c, K, ang.data());
      if (s.options.selection == 0)
        solve_from_angles(cand.data(), ang.data(), c, K, best.data());
      else
        argmin_candidate(cand.data(), ang.data(), c, K, best.data());
    }
    if (confidence != nullptr) {  // the head's own verdict on the chosen normal
      angles(code.data(), best.data(), c, 1, own.data());
      for (std::size_t j = 0; j < c; ++j)
        confidence[rows[j]] =
            static_cast<float>(std::cos(std::fmin(std::fmax(double(own[j]), 0.0), M_PI / 2)));
    }
    for (std::size_t j = 0; j < c; ++j) {  // back to the cloud frame (R^T n), NGL's side, unit
      const float* R = frames.data() + 9 * j;
      const float* b = best.data() + 3 * j;
      const float* side = coarse + 3 * rows[j];
      double w[3];
      for (int d = 0; d < 3; ++d) w[d] = double(R[d]) * b[0] + double(R[3 + d]) * b[1] + double(R[6 + d]) * b[2];
      const double len = std::sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2]);
      const double dot = w[0] * side[0] + w[1] * side[1] + w[2] * side[2];
      const double k = (dot < 0 ? -1.0 : 1.0) / len;
      for (int d = 0; d < 3; ++d) normals[3 * rows[j] + d] = static_cast<float>(k * w[d]);
    }
  }
}

void estimate_normals(const double* points, std::size_t n, const NglOptions& ngl,
                      const GvoRefiner& gvo, std::uint64_t seed, int num_threads, float* normals,
                      float* confidence) {
  if (n < gvo.min_points())  // fail before the NGL fit, not after it
    throw std::invalid_argument("GVO needs at least " + std::to_string(gvo.min_points()) +
                                " points, got " + std::to_string(n));
  std::vector<float> coarse(3 * n);
  NglOptions options = ngl;
  options.seed = seed;
  ngl_normals(points, n, options, num_threads, coarse.data());
  KnnIndex index(points, n);
  gvo.refine(index, coarse.data(), seed, normals, confidence);
}

}  // namespace nglo
