/* nglo_rt C API: oriented point-cloud normal estimation, embeddable from C and C++.
 *
 * Every function returns an nglo_status; on failure nglo_last_error() gives a message for the
 * calling thread. No C++ exception crosses this interface. Arrays are row-major and caller-owned.
 */
#ifndef NGLO_RT_H
#define NGLO_RT_H

#include <stddef.h>
#include <stdint.h>

#include "nglo_rt/export.h"

#ifdef __cplusplus
extern "C" {
#endif

typedef enum nglo_status {
  NGLO_OK = 0,
  NGLO_INVALID_ARGUMENT = 1, /* bad shape, value, or null pointer */
  NGLO_OUT_OF_MEMORY = 2,
  NGLO_INTERNAL_ERROR = 3
} nglo_status;

/* Library version, e.g. "0.1.0"; the same string as the Python package's __version__. */
NGLO_API const char* nglo_version(void);

/* Message describing the last failure on this thread ("" if none). Valid until the next call. */
NGLO_API const char* nglo_last_error(void);

/* Opaque kd-tree over a copy of a point set. */
typedef struct nglo_knn_index nglo_knn_index;

/* Builds an index over n points (n x 3 float64). *out receives the handle (NULL on failure). */
NGLO_API nglo_status nglo_knn_index_create(const double* points, size_t n, nglo_knn_index** out);

/* Frees an index; NULL is ignored. */
NGLO_API void nglo_knn_index_destroy(nglo_knn_index* index);

/* The k (1 <= k <= n) nearest indexed points of m queries (m x 3 float64), ascending by
 * Euclidean distance, ties by index. indices (m x k) and distances (m x k) are filled.
 * num_threads <= 0 means all hardware threads. */
NGLO_API nglo_status nglo_knn_index_query(const nglo_knn_index* index, const double* queries,
                                          size_t m, size_t k, int num_threads, int64_t* indices,
                                          float* distances);

/* Self query: the queries are the indexed points; each row i starts with i itself. */
NGLO_API nglo_status nglo_knn_index_query_self(const nglo_knn_index* index, size_t k,
                                               int num_threads, int64_t* indices,
                                               float* distances);

/* One-shot convenience: builds, queries (queries == NULL means a self query with m = n), frees. */
NGLO_API nglo_status nglo_knn(const double* points, size_t n, const double* queries, size_t m,
                              size_t k, int num_threads, int64_t* indices, float* distances);

/* Unoriented PCA normals (n x 3 float32, unit) from each point's k nearest neighbours
 * (3 <= k <= n, self included). */
NGLO_API nglo_status nglo_pca_normals(const double* points, size_t n, size_t k, int num_threads,
                                      float* normals);

/* Oriented, outward unit normals (n x 3 float32) from NGL with the default settings (the same
 * as Python's nglo_rt.estimate(points, refine=False, seed=seed)); n >= 16. */
NGLO_API nglo_status nglo_ngl_normals(const double* points, size_t n, uint64_t seed,
                                      int num_threads, float* normals);

/* The whole pipeline (NGL, then GVO on every point): a loaded model, reusable and safe to use
 * from several threads at once. */
typedef struct nglo_estimator nglo_estimator;

/* Loads the GVO model from model_dir (the Python package's models/ folder: `nglo-rt
 * --model-dir` prints it) with onnxruntime from onnxruntime_library (a path to
 * libonnxruntime.so, e.g. the onnxruntime wheel's, printed by `nglo-rt --onnxruntime-library`;
 * NULL or "" = the dynamic loader's search path). num_threads <= 0: all hardware threads; it
 * drives both nglo_rt's threads and onnxruntime's. *out receives the handle (NULL on failure). */
NGLO_API nglo_status nglo_estimator_create(const char* model_dir, const char* onnxruntime_library,
                                           int num_threads, nglo_estimator** out);

/* Frees an estimator; NULL is ignored. */
NGLO_API void nglo_estimator_destroy(nglo_estimator* estimator);

/* Oriented, outward unit normals (n x 3 float32) for n >= 512 points (n x 3 float64), and if
 * confidence is not NULL a per-point confidence in [0, 1] (n float32). The same result as
 * Python's nglo_rt.estimate(points, refine=True, seed=seed, num_threads=...) with the same
 * thread count. */
NGLO_API nglo_status nglo_estimate(const nglo_estimator* estimator, const double* points, size_t n,
                                   uint64_t seed, float* normals, float* confidence);

#ifdef __cplusplus
}
#endif

#endif /* NGLO_RT_H */
