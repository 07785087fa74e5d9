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
  NGLO_INTERNAL_ERROR = 3,
  NGLO_CANCELLED = 4 /* nglo_estimate_options.cancel was set during the call */
} nglo_status;

/* Thread counts: num_threads <= 0 means all hardware threads; above NGLO_MAX_THREADS a call
 * fails with NGLO_INVALID_ARGUMENT. */
#define NGLO_MAX_THREADS 256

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

/* Oriented unit normals (n x 3 float32) from NGL alone with the default settings and side rule
 * (the same as Python's nglo_rt.estimate(points, refine=False, seed=seed)); n >= 16. */
NGLO_API nglo_status nglo_ngl_normals(const double* points, size_t n, uint64_t seed,
                                      int num_threads, float* normals);

/* The whole pipeline (NGL, the side rule, then GVO on every point): a loaded model, reusable
 * and safe to use from several threads at once. It keeps its worker threads between calls. */
typedef struct nglo_estimator nglo_estimator;

/* Loads the GVO model from model_dir (the Python package's models/ folder: `nglo-rt
 * --model-dir` prints it) with onnxruntime from onnxruntime_library (a path to
 * libonnxruntime.so, e.g. the onnxruntime wheel's, printed by `nglo-rt --onnxruntime-library`;
 * NULL or "" = the dynamic loader's search path). num_threads drives both nglo_rt's threads and
 * onnxruntime's (which gets at most the hardware threads). *out receives the handle (NULL on
 * failure); a missing model is NGLO_INVALID_ARGUMENT. */
NGLO_API nglo_status nglo_estimator_create(const char* model_dir, const char* onnxruntime_library,
                                           int num_threads, nglo_estimator** out);

/* Frees an estimator; NULL is ignored. */
NGLO_API void nglo_estimator_destroy(nglo_estimator* estimator);

/* How the side of the normals is chosen (Python's orient=/viewpoint=). */
typedef enum nglo_orient {
  NGLO_ORIENT_AUTO = 0,      /* closed clouds outward, scenes seen from within (an inside
                                open to the sky) inward; open terrain-like sheets up (+z);
                                other open surfaces towards the side they bulge to, and single
                                views (one layer of surface) each normal towards the viewer */
  NGLO_ORIENT_OUTWARD = 1,   /* closed surfaces: away from the inside */
  NGLO_ORIENT_DIRECTION = 2, /* towards direction[] (up: 0, 0, 1) */
  NGLO_ORIENT_VIEWPOINT = 3  /* towards the sensor: viewpoints (1 or n positions, x y z) */
} nglo_orient;

typedef struct nglo_estimate_options {
  size_t struct_size;         /* sizeof(nglo_estimate_options): nglo_estimate_options_init sets it */
  uint64_t seed;              /* 0 by default; the same seed and thread count give the same bits */
  nglo_orient orient;         /* NGLO_ORIENT_AUTO by default */
  double direction[3];        /* NGLO_ORIENT_DIRECTION: a non-zero vector; default 0, 0, 1 */
  const double* viewpoints;   /* NGLO_ORIENT_VIEWPOINT: viewpoint_count x 3 float64 */
  size_t viewpoint_count;     /* 1 (one sensor) or n (one per point) */
  const volatile int* cancel; /* optional: another thread (or a signal handler) sets *cancel to
                                 non-zero to end the call early with NGLO_CANCELLED (within a
                                 few milliseconds) */
  /* Appended after cancel (struct_size tells the two layouts apart): clouds of more points
   * are estimated in spatial tiles of at most this many points plus an overlap margin, their
   * sides reconciled (memory bounded by the tile). NGLO_DEFAULT_TILE_POINTS by default; 0:
   * never tile; otherwise at least NGLO_MIN_TILE_POINTS. A caller built against the older
   * struct (struct_size without this field) gets the default. */
  size_t tile_points;
} nglo_estimate_options;

#define NGLO_DEFAULT_TILE_POINTS 2000000
#define NGLO_MIN_TILE_POINTS 10000

/* Fills the first struct_size bytes of *options with the defaults and sets options->struct_size
 * (always call it first: later versions may add fields). Call it through the macro below, which
 * passes the size of the struct the caller was compiled with; a size that is no version's
 * layout only sets struct_size, which nglo_estimate_ex then refuses. */
NGLO_API void nglo_estimate_options_init_sized(nglo_estimate_options* options, size_t struct_size);
#define nglo_estimate_options_init(options) \
  nglo_estimate_options_init_sized((options), sizeof *(options))
/* The 0.1.0 entry point, kept for programs built against it: it fills the 0.1.0 layout only
 * (up to cancel), so an older, shorter struct is never written past its end. */
NGLO_API void(nglo_estimate_options_init)(nglo_estimate_options* options);

/* What the side rule decided for one call. */
typedef struct nglo_estimate_info {
  const char* side;    /* "outward", "inward", "up", "view", "bulge", "direction" or
                          "viewpoint" */
  int closed;          /* 1 if the ray check found an inside (see EstimateInfo::closed) */
  double rays_decided; /* share of the ray check's rays that decided a side */
  double turned;       /* share of normals the side rule turned round one by one */
} nglo_estimate_info;

/* Oriented unit normals (n x 3 float32) for n >= 512 points (n x 3 float64), in input order,
 * and if confidence is not NULL a per-point confidence in [0, 1] (n float32). options may be
 * NULL (the defaults), info may be NULL. The same result as Python's nglo_rt.estimate(points,
 * seed=..., num_threads=...) with the same options and thread count. */
NGLO_API nglo_status nglo_estimate_ex(const nglo_estimator* estimator, const double* points,
                                      size_t n, const nglo_estimate_options* options,
                                      float* normals, float* confidence, nglo_estimate_info* info);

/* nglo_estimate_ex with the default options and the given seed. */
NGLO_API nglo_status nglo_estimate(const nglo_estimator* estimator, const double* points, size_t n,
                                   uint64_t seed, float* normals, float* confidence);

#ifdef __cplusplus
}
#endif

#endif /* NGLO_RT_H */
