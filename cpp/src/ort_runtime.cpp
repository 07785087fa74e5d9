#include "ort_runtime.hpp"

#include <dlfcn.h>

#include <map>
#include <memory>
#include <mutex>
#include <stdexcept>

namespace nglo::detail {

const OrtApi& ort_api(const std::string& path) {
  static std::mutex mutex;
  static std::map<std::string, const OrtApi*> loaded;  // libraries stay loaded for the process
  std::lock_guard<std::mutex> lock(mutex);
  auto it = loaded.find(path);
  if (it != loaded.end()) return *it->second;
  const std::string name = path.empty() ? "libonnxruntime.so.1" : path;
  void* handle = dlopen(name.c_str(), RTLD_NOW | RTLD_LOCAL);
  if (handle == nullptr) {
    const char* why = dlerror();
    throw std::runtime_error("cannot load onnxruntime from '" + name + "': " + (why ? why : "?") +
                             " (install the onnxruntime wheel and pass its libonnxruntime.so)");
  }
  using GetApiBase = const OrtApiBase* (*)();
  auto get_base = reinterpret_cast<GetApiBase>(dlsym(handle, "OrtGetApiBase"));
  if (get_base == nullptr) throw std::runtime_error("'" + name + "' does not export OrtGetApiBase");
  const OrtApiBase* base = get_base();
  const OrtApi* api = base->GetApi(ORT_API_VERSION);
  if (api == nullptr)
    throw std::runtime_error("onnxruntime " + std::string(base->GetVersionString()) + " at '" + name +
                             "' does not serve C API version " + std::to_string(ORT_API_VERSION) +
                             " (1.21 or newer is needed)");
  loaded[path] = api;
  return *api;
}

void ort_check(const OrtApi& api, OrtStatus* status, const char* what) {
  if (status == nullptr) return;
  std::string message = std::string(what) + ": " + api.GetErrorMessage(status);
  api.ReleaseStatus(status);
  throw std::runtime_error(message);
}

OrtModel::OrtModel(const OrtApi& api, const std::string& model_path, int num_threads,
                   std::vector<std::string> inputs, std::vector<std::string> outputs)
    : api_(api), inputs_(std::move(inputs)), outputs_(std::move(outputs)) {
  OrtSessionOptions* options = nullptr;
  try {
    ort_check(api_, api_.CreateEnv(ORT_LOGGING_LEVEL_ERROR, "nglo_rt", &env_), "onnxruntime env");
    ort_check(api_, api_.CreateSessionOptions(&options), "onnxruntime options");
    ort_check(api_, api_.SetIntraOpNumThreads(options, num_threads), "onnxruntime threads");
    ort_check(api_, api_.SetInterOpNumThreads(options, 1), "onnxruntime threads");
    ort_check(api_, api_.SetSessionExecutionMode(options, ORT_SEQUENTIAL), "onnxruntime mode");
    ort_check(api_, api_.SetSessionGraphOptimizationLevel(options, ORT_ENABLE_ALL), "onnxruntime opt");
    // Idle onnxruntime workers must not spin: our own C++ threads run between the calls.
    ort_check(api_, api_.AddSessionConfigEntry(options, "session.intra_op.allow_spinning", "0"),
              "onnxruntime spinning");
    ort_check(api_, api_.CreateSession(env_, model_path.c_str(), options, &session_),
              ("loading model " + model_path).c_str());
    ort_check(api_, api_.CreateCpuMemoryInfo(OrtArenaAllocator, OrtMemTypeDefault, &memory_),
              "onnxruntime memory info");
  } catch (...) {
    if (options) api_.ReleaseSessionOptions(options);
    if (memory_) api_.ReleaseMemoryInfo(memory_);
    if (session_) api_.ReleaseSession(session_);
    if (env_) api_.ReleaseEnv(env_);
    throw;
  }
  api_.ReleaseSessionOptions(options);
}

OrtModel::~OrtModel() {
  api_.ReleaseMemoryInfo(memory_);
  api_.ReleaseSession(session_);
  api_.ReleaseEnv(env_);
}

std::int64_t OrtModel::output_dim(std::size_t index, std::size_t dim) const {
  OrtTypeInfo* info = nullptr;
  ort_check(api_, api_.SessionGetOutputTypeInfo(session_, index, &info), "onnxruntime output info");
  std::int64_t result = -1;
  try {
    const OrtTensorTypeAndShapeInfo* tensor = nullptr;
    ort_check(api_, api_.CastTypeInfoToTensorInfo(info, &tensor), "onnxruntime output info");
    std::size_t rank = 0;
    ort_check(api_, api_.GetDimensionsCount(tensor, &rank), "onnxruntime output rank");
    std::vector<std::int64_t> dims(rank);
    ort_check(api_, api_.GetDimensions(tensor, dims.data(), rank), "onnxruntime output dims");
    if (dim >= rank) throw std::runtime_error("model output has fewer dimensions than expected");
    result = dims[dim];
  } catch (...) {
    api_.ReleaseTypeInfo(info);
    throw;
  }
  api_.ReleaseTypeInfo(info);
  return result;
}

void OrtModel::run(const std::vector<Tensor>& in, const std::vector<Tensor>& out) const {
  std::vector<OrtValue*> values(in.size() + out.size(), nullptr);
  auto release = [&] {
    for (OrtValue* v : values)
      if (v) api_.ReleaseValue(v);
  };
  try {
    auto wrap = [&](const Tensor& t, OrtValue** v) {
      std::size_t count = 1;
      for (std::int64_t d : t.shape) count *= static_cast<std::size_t>(d);
      ort_check(api_, api_.CreateTensorWithDataAsOrtValue(
                          memory_, t.data, count * sizeof(float), t.shape.data(), t.shape.size(),
                          ONNX_TENSOR_ELEMENT_DATA_TYPE_FLOAT, v), "onnxruntime tensor");
    };
    for (std::size_t i = 0; i < in.size(); ++i) wrap(in[i], &values[i]);
    for (std::size_t i = 0; i < out.size(); ++i) wrap(out[i], &values[in.size() + i]);
    std::vector<const char*> in_names, out_names;
    for (const auto& s : inputs_) in_names.push_back(s.c_str());
    for (const auto& s : outputs_) out_names.push_back(s.c_str());
    ort_check(api_, api_.Run(session_, nullptr, in_names.data(), values.data(), in.size(),
                             out_names.data(), out.size(), values.data() + in.size()),
              "onnxruntime run");
  } catch (...) {
    release();
    throw;
  }
  release();
}

}  // namespace nglo::detail
