// onnxruntime through its C API, loaded at run time with dlopen: libnglo_rt has no link-time
// dependency on it, so the library shipped by the onnxruntime wheel (or a system one) serves
// whichever build embeds nglo_rt. The headers (API version 21, Debian's libonnxruntime-dev
// 1.21) are only needed to compile; newer runtimes serve older API versions.
#pragma once

#include <onnxruntime_c_api.h>

#include <cstdint>
#include <string>
#include <vector>

namespace nglo::detail {

// The process-wide OrtApi of the library at `path` ("" = the dynamic loader's search path).
// Throws std::runtime_error naming the library when it cannot be loaded or is too old.
const OrtApi& ort_api(const std::string& path);

// Throws std::runtime_error with onnxruntime's message if `status` is an error.
void ort_check(const OrtApi& api, OrtStatus* status, const char* what);

// One inference session with float32 inputs and outputs; Run is safe from several threads.
class OrtModel {
 public:
  OrtModel(const OrtApi& api, const std::string& model_path, int num_threads,
           std::vector<std::string> inputs, std::vector<std::string> outputs);
  ~OrtModel();
  OrtModel(const OrtModel&) = delete;
  OrtModel& operator=(const OrtModel&) = delete;

  struct Tensor {
    float* data;
    std::vector<std::int64_t> shape;
  };
  // The size of dimension `dim` of output `index` as the model declares it (-1: dynamic).
  std::int64_t output_dim(std::size_t index, std::size_t dim) const;

  // Runs with caller-owned input and output buffers (no copies, no allocation by onnxruntime).
  void run(const std::vector<Tensor>& in, const std::vector<Tensor>& out) const;

 private:
  const OrtApi& api_;
  OrtEnv* env_ = nullptr;
  OrtSession* session_ = nullptr;
  OrtMemoryInfo* memory_ = nullptr;
  std::vector<std::string> inputs_, outputs_;
};

}  // namespace nglo::detail
