// C ABI over the C++ core: every entry point catches everything and maps it to a status code.
#include "nglo_rt/nglo_rt.h"

#include <cstddef>
#include <cstring>
#include <new>
#include <stdexcept>
#include <string>

#include "nglo_rt/estimator.hpp"
#include "nglo_rt/knn.hpp"
#include "nglo_rt/ngl.hpp"
#include "nglo_rt/pca.hpp"
#include "nglo_rt/version.hpp"

struct nglo_knn_index {
  nglo::KnnIndex impl;
  nglo_knn_index(const double* p, size_t n) : impl(p, n) {}
};

struct nglo_estimator {
  nglo::Estimator impl;
  explicit nglo_estimator(const nglo::EstimatorOptions& o) : impl(o) {}
};

static_assert(NGLO_DEFAULT_TILE_POINTS == nglo::kDefaultTilePoints &&
                  NGLO_MIN_TILE_POINTS == nglo::kMinTilePoints,
              "the C API's tile limits are the core's");

namespace {

thread_local std::string g_last_error;

nglo_status fail(nglo_status s, const char* msg) {
  try {
    g_last_error = msg;
  } catch (...) {
    // Out of memory while storing the message: keep the status.
  }
  return s;
}

template <class F>
nglo_status guarded(F&& f) {
  try {
    g_last_error.clear();
    f();
    return NGLO_OK;
  } catch (const nglo::Cancelled&) {
    return fail(NGLO_CANCELLED, "cancelled");
  } catch (const std::invalid_argument& e) {
    return fail(NGLO_INVALID_ARGUMENT, e.what());
  } catch (const std::bad_alloc&) {
    return fail(NGLO_OUT_OF_MEMORY, "out of memory");
  } catch (const std::exception& e) {
    return fail(NGLO_INTERNAL_ERROR, e.what());
  } catch (...) {
    return fail(NGLO_INTERNAL_ERROR, "unknown internal error");
  }
}

void require(bool ok, const char* msg) {
  if (!ok) throw std::invalid_argument(msg);
}

}  // namespace

extern "C" {

const char* nglo_version(void) { return NGLO_RT_VERSION; }

const char* nglo_last_error(void) { return g_last_error.c_str(); }

nglo_status nglo_knn_index_create(const double* points, size_t n, nglo_knn_index** out) {
  if (out != nullptr) *out = nullptr;
  return guarded([&] {
    require(out != nullptr, "out is a null pointer");
    *out = new nglo_knn_index(points, n);
  });
}

void nglo_knn_index_destroy(nglo_knn_index* index) { delete index; }

nglo_status nglo_knn_index_query(const nglo_knn_index* index, const double* queries, size_t m,
                                 size_t k, int num_threads, int64_t* indices, float* distances) {
  return guarded([&] {
    require(index != nullptr, "index is a null pointer");
    index->impl.query(queries, m, k, num_threads, indices, distances);
  });
}

nglo_status nglo_knn_index_query_self(const nglo_knn_index* index, size_t k, int num_threads,
                                      int64_t* indices, float* distances) {
  return guarded([&] {
    require(index != nullptr, "index is a null pointer");
    index->impl.query_self(k, num_threads, indices, distances);
  });
}

nglo_status nglo_knn(const double* points, size_t n, const double* queries, size_t m, size_t k,
                     int num_threads, int64_t* indices, float* distances) {
  return guarded([&] {
    nglo::KnnIndex index(points, n);
    if (queries == nullptr) {
      require(m == n || m == 0, "with queries == NULL, m must equal n");
      index.query_self(k, num_threads, indices, distances);
    } else {
      index.query(queries, m, k, num_threads, indices, distances);
    }
  });
}

nglo_status nglo_pca_normals(const double* points, size_t n, size_t k, int num_threads,
                             float* normals) {
  return guarded([&] {
    require(k >= 3, "k must be at least 3 for PCA normals");
    nglo::KnnIndex index(points, n);
    nglo::pca_normals(index, k, num_threads, normals);
  });
}

nglo_status nglo_ngl_normals(const double* points, size_t n, uint64_t seed, int num_threads,
                             float* normals) {
  return guarded([&] {
    nglo::EstimatorOptions e;
    e.refine = false;
    e.num_threads = num_threads;
    nglo::EstimateOptions o;
    o.seed = seed;
    nglo::Estimator(e).estimate(points, n, o, normals);
  });
}

nglo_status nglo_estimator_create(const char* model_dir, const char* onnxruntime_library,
                                  int num_threads, nglo_estimator** out) {
  if (out != nullptr) *out = nullptr;
  return guarded([&] {
    require(out != nullptr, "out is a null pointer");
    require(model_dir != nullptr, "model_dir is a null pointer");
    nglo::EstimatorOptions o;
    o.model_dir = model_dir;
    o.onnxruntime_library = onnxruntime_library ? onnxruntime_library : "";
    o.num_threads = num_threads;
    *out = new nglo_estimator(o);
  });
}

void nglo_estimator_destroy(nglo_estimator* estimator) { delete estimator; }

namespace {
// The layouts nglo_estimate_options has had: 0.1.0's ended where tile_points begins.
constexpr size_t kOptionsWithoutTiles = offsetof(nglo_estimate_options, tile_points);
}  // namespace

void nglo_estimate_options_init_sized(nglo_estimate_options* options, size_t struct_size) {
  if (options == nullptr || struct_size < sizeof(size_t)) return;
  if (struct_size != sizeof(nglo_estimate_options) && struct_size != kOptionsWithoutTiles) {
    options->struct_size = struct_size;  // unknown layout: nglo_estimate_ex refuses it
    return;
  }
  nglo_estimate_options full{};
  full.struct_size = struct_size;
  full.orient = NGLO_ORIENT_AUTO;
  full.direction[2] = 1.0;
  full.tile_points = NGLO_DEFAULT_TILE_POINTS;
  std::memcpy(options, &full, struct_size);  // only the caller's own fields
}

void(nglo_estimate_options_init)(nglo_estimate_options* options) {
  nglo_estimate_options_init_sized(options, kOptionsWithoutTiles);
}

nglo_status nglo_estimate_ex(const nglo_estimator* estimator, const double* points, size_t n,
                             const nglo_estimate_options* options, float* normals,
                             float* confidence, nglo_estimate_info* info) {
  return guarded([&] {
    require(estimator != nullptr, "estimator is a null pointer");
    nglo_estimate_options defaults;
    nglo_estimate_options_init(&defaults);
    const nglo_estimate_options& c = options ? *options : defaults;
    // The struct before tile_points was appended is accepted too (it ends where that begins).
    require(c.struct_size == sizeof(nglo_estimate_options) ||
                c.struct_size == kOptionsWithoutTiles,
            "options.struct_size is not sizeof(nglo_estimate_options): call "
            "nglo_estimate_options_init first");
    nglo::EstimateOptions o;
    o.seed = c.seed;
    o.tile_points = c.struct_size >= sizeof(nglo_estimate_options) ? c.tile_points
                                                                   : nglo::kDefaultTilePoints;
    switch (c.orient) {
      case NGLO_ORIENT_AUTO: o.orient = nglo::Orient::Auto; break;
      case NGLO_ORIENT_OUTWARD: o.orient = nglo::Orient::Outward; break;
      case NGLO_ORIENT_DIRECTION: o.orient = nglo::Orient::Direction; break;
      case NGLO_ORIENT_VIEWPOINT: o.orient = nglo::Orient::Viewpoint; break;
      default: throw std::invalid_argument("options.orient is not an nglo_orient value");
    }
    for (int d = 0; d < 3; ++d) o.direction[d] = c.direction[d];
    o.viewpoints = c.viewpoints;
    o.viewpoint_count = c.viewpoint_count;
    if (c.cancel != nullptr) {
      const volatile int* flag = c.cancel;
      o.interrupted = [flag] { return *flag != 0; };
    }
    const nglo::EstimateInfo r = estimator->impl.estimate(points, n, o, normals, confidence);
    if (info != nullptr) {
      info->side = nglo::side_rule_name(r.side);
      info->closed = r.closed ? 1 : 0;
      info->rays_decided = r.rays_decided;
      info->turned = r.turned;
    }
  });
}

nglo_status nglo_estimate(const nglo_estimator* estimator, const double* points, size_t n,
                          uint64_t seed, float* normals, float* confidence) {
  nglo_estimate_options o;
  nglo_estimate_options_init(&o);
  o.seed = seed;
  return nglo_estimate_ex(estimator, points, n, &o, normals, confidence, nullptr);
}

}  // extern "C"
