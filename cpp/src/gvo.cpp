#include "nglo_rt/gvo.hpp"

#include <algorithm>
#include <cmath>
#include <fstream>
#include <stdexcept>
#include <string>
#include <vector>

#include "gvo_chunks.hpp"
#include "nglo_rt/scales.hpp"
#include "ort_runtime.hpp"
#include "parallel.hpp"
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
  // onnxruntime runs each call on its caller's thread (no pool of its own): the slices of a
  // chunk go to the core's threads (GvoChunks::work), and GVO can run on one thread beside
  // NGL's fit without onnxruntime's workers competing with the fit's.
  s.net = std::make_unique<detail::OrtModel>(api, model, 1,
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
  if (index.size() < min_points())
    throw std::invalid_argument("GVO needs at least " + std::to_string(min_points()) +
                                " points, got " + std::to_string(index.size()));
  if (coarse == nullptr || normals == nullptr) throw std::invalid_argument("null pointer passed to refine");
  detail::GvoChunks chunks(*this, index, coarse, normals, confidence);
  chunks.work(impl_->threads);
  if (seconds != nullptr) seconds[0] += chunks.fits_seconds(), seconds[1] += chunks.network_seconds();
}

namespace detail {

GvoChunks::GvoChunks(const GvoRefiner& gvo, const KnnIndex& index, const float* guides,
                     float* normals, float* confidence)
    : gvo_(gvo), index_(index), guides_(guides), normals_(normals), confidence_(confidence),
      chunk_(std::min(gvo.impl_->options.chunk, index.size())) {}

double GvoChunks::fits_seconds() const {
  std::lock_guard<std::mutex> lock(seconds_mutex_);
  return seconds_[0];
}

double GvoChunks::network_seconds() const {
  std::lock_guard<std::mutex> lock(seconds_mutex_);
  return seconds_[1];
}

void GvoChunks::work(int threads) {
  const std::size_t n = index_.size(), S = kCandidateCount;
  // Chunks follow the kd-tree's leaf order, so each chunk's neighbour searches stay in cache;
  // fits, scores and blends of one chunk at a time bound the memory. Rows go back by index.
  const std::size_t* order = index_.leaf_order();
  std::vector<std::int64_t> rows(chunk_);
  std::vector<float> axes(chunk_ * S * 3), features(chunk_ * S * kScaleFeatures),
      angles(chunk_ * S), weights(chunk_ * S), sides(chunk_ * 3), out(chunk_ * 3);
  double seconds[2] = {0, 0};
  for (;;) {
    detail::check_interrupt();
    const std::size_t begin = chunk_ * next_.fetch_add(1);
    if (begin >= n || stop_.load()) break;
    const std::size_t c = std::min(chunk_, n - begin);
    for (std::size_t j = 0; j < c; ++j) {
      rows[j] = static_cast<std::int64_t>(order[begin + j]);
      std::copy(guides_ + 3 * rows[j], guides_ + 3 * rows[j] + 3, sides.data() + 3 * j);
    }
    detail::Stopwatch clock;
    scale_fits(index_, rows.data(), c, guides_, threads, axes.data(), features.data());
    seconds[0] += clock.lap();
    // The network runs on slices: onnxruntime keeps every layer's output of a call, so one call
    // per chunk would hold ~20 KB per point (16 candidates x 96 + 64 floats, several times).
    detail::parallel_for(c, kScoreSlice, threads, [&](std::size_t b, std::size_t e) {
      gvo_.score(features.data() + b * S * kScaleFeatures, e - b, angles.data() + b * S,
                 weights.data() + b * S);
    });
    blend_axes(axes.data(), weights.data(), c, S, sides.data(), out.data());
    for (std::size_t j = 0; j < c; ++j) {
      std::copy(out.data() + 3 * j, out.data() + 3 * j + 3, normals_ + 3 * rows[j]);
      if (confidence_ == nullptr) continue;
      double a = 0;  // the network's own verdict on its blend
      for (std::size_t t = 0; t < S; ++t) a += double(weights[S * j + t]) * angles[S * j + t];
      confidence_[rows[j]] = static_cast<float>(std::cos(std::fmin(std::fmax(a, 0.0), M_PI / 2)));
    }
    seconds[1] += clock.lap();
  }
  std::lock_guard<std::mutex> lock(seconds_mutex_);
  seconds_[0] += seconds[0];
  seconds_[1] += seconds[1];
}

}  // namespace detail

}  // namespace nglo
