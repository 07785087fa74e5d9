#include "nglo_rt/gvo.hpp"

#include <algorithm>
#include <cmath>
#include <fstream>
#include <stdexcept>
#include <string>
#include <vector>

#include "nglo_rt/scales.hpp"
#include "ort_runtime.hpp"
#include "stopwatch.hpp"
#include "thread_pool.hpp"

namespace nglo {

namespace {
constexpr std::size_t kScoreSlice = 1024;  // points per onnxruntime call
}  // namespace

struct GvoRefiner::Impl {
  GvoOptions options;
  int threads;
  std::unique_ptr<detail::OrtModel> net;
};

GvoRefiner::GvoRefiner(const GvoOptions& options, int num_threads) : impl_(new Impl) {
  Impl& s = *impl_;
  s.options = options;
  s.threads = resolve_threads(num_threads);
  if (options.chunk < 1) throw std::invalid_argument("chunk must be >= 1");
  if (options.model_dir.empty()) throw std::invalid_argument("GvoOptions.model_dir is empty");
  const std::string model = options.model_dir + "/gvo.onnx";
  if (!std::ifstream(model).good())
    throw std::invalid_argument("no readable GVO model at '" + model + "'");
  const OrtApi& api = detail::ort_api(options.onnxruntime_library);
  // onnxruntime gets no more threads than the machine has: more only cost memory, and a pool it
  // can only partly create makes it wait forever.
  const int ort_threads = std::min(s.threads, hardware_threads());
  s.net = std::make_unique<detail::OrtModel>(api, model, ort_threads,
                                             std::vector<std::string>{"features"},
                                             std::vector<std::string>{"angles", "weights"});
  if (s.net->output_dim(0, 1) != std::int64_t(kCandidateCount))
    throw std::runtime_error("GVO model: it scores " + std::to_string(s.net->output_dim(0, 1)) +
                             " candidates, the core fits " + std::to_string(kCandidateCount));
}

GvoRefiner::~GvoRefiner() = default;

const GvoOptions& GvoRefiner::options() const { return impl_->options; }
std::size_t GvoRefiner::min_points() const { return kScales[kScaleCount - 1]; }

void GvoRefiner::score(const float* features, std::size_t count, float* angles, float* weights) const {
  const auto c = static_cast<std::int64_t>(count);
  const auto S = static_cast<std::int64_t>(kCandidateCount);
  impl_->net->run({{const_cast<float*>(features), {c, S, std::int64_t(kScaleFeatures)}}},
                  {{angles, {c, S}}, {weights, {c, S}}});
}

void GvoRefiner::refine(const KnnIndex& index, const float* coarse, float* normals,
                        float* confidence, double seconds[2]) const {
  const Impl& s = *impl_;
  const std::size_t n = index.size(), S = kCandidateCount;
  if (n < min_points())
    throw std::invalid_argument("GVO needs at least " + std::to_string(min_points()) +
                                " points, got " + std::to_string(n));
  if (coarse == nullptr || normals == nullptr) throw std::invalid_argument("null pointer passed to refine");
  // Chunks follow the kd-tree's leaf order, so each chunk's neighbour searches stay in cache;
  // fits, scores and blends of one chunk at a time bound the memory. Rows go back by index.
  const std::size_t chunk = std::min(s.options.chunk, n);
  const std::size_t* order = index.leaf_order();
  std::vector<std::int64_t> rows(chunk);
  std::vector<float> axes(chunk * S * 3), features(chunk * S * kScaleFeatures), angles(chunk * S),
      weights(chunk * S), sides(chunk * 3), out(chunk * 3);
  for (std::size_t begin = 0; begin < n; begin += chunk) {
    detail::check_interrupt();
    const std::size_t c = std::min(chunk, n - begin);
    for (std::size_t j = 0; j < c; ++j) {
      rows[j] = static_cast<std::int64_t>(order[begin + j]);
      std::copy(coarse + 3 * rows[j], coarse + 3 * rows[j] + 3, sides.data() + 3 * j);
    }
    detail::Stopwatch clock;
    scale_fits(index, rows.data(), c, coarse, s.threads, axes.data(), features.data());
    const double fits = clock.lap();
    // The network runs on slices: onnxruntime keeps every layer's output of a call, so one call
    // per chunk would hold ~20 KB per point (12 candidates x 96 + 64 floats, several times).
    for (std::size_t b = 0; b < c; b += kScoreSlice) {
      const std::size_t m = std::min(kScoreSlice, c - b);
      score(features.data() + b * S * kScaleFeatures, m, angles.data() + b * S, weights.data() + b * S);
    }
    blend_axes(axes.data(), weights.data(), c, S, sides.data(), out.data());
    for (std::size_t j = 0; j < c; ++j) {
      std::copy(out.data() + 3 * j, out.data() + 3 * j + 3, normals + 3 * rows[j]);
      if (confidence == nullptr) continue;
      double a = 0;  // the network's own verdict on its blend
      for (std::size_t t = 0; t < S; ++t) a += double(weights[S * j + t]) * angles[S * j + t];
      confidence[rows[j]] = static_cast<float>(std::cos(std::fmin(std::fmax(a, 0.0), M_PI / 2)));
    }
    if (seconds != nullptr) seconds[0] += fits, seconds[1] += clock.lap();
  }
}

}  // namespace nglo
