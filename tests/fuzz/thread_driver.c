/* The threaded C API paths (kNN one-shot and through an index, PCA, NGL) at 1 to 4 threads, for
 * the ThreadSanitizer build of .ci/sanitize; the results must also be identical at every thread
 * count. Prints "thread_driver ok" and exits 0 on success.
 * Usage: thread_driver [N_NGL [NGL_THREADS ...]]: N_NGL points (default 600) for NGL, fitted at
 * each NGL_THREADS count (default 1 2 4; NGL takes seconds per fit under the sanitizers). */
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "nglo_rt/nglo_rt.h"

#define N 3000
#define M 500
#define K 16

static double next_uniform(uint64_t* s) { /* xorshift64*: reproducible without libc rand() */
  *s ^= *s >> 12; *s ^= *s << 25; *s ^= *s >> 27;
  return (double)((*s * 2685821657736338717ULL) >> 11) / 9007199254740992.0;
}

static int fail(const char* what, int threads) {
  fprintf(stderr, "thread_driver FAILED: %s at %d threads (%s)\n", what, threads, nglo_last_error());
  return 1;
}

int main(int argc, char** argv) {
  const size_t n_ngl = argc > 1 ? (size_t)atoi(argv[1]) : 600;
  static double pts[N * 3], queries[M * 3];
  static int64_t idx[N * K], idx1[N * K];
  static float dist[N * K], nrm[N * 3], nrm1[N * 3];
  uint64_t seed = 7;
  for (int i = 0; i < N; ++i) { /* a unit sphere, with every 10th point duplicated (ties) */
    double v[3], len = 0;
    for (int c = 0; c < 3; ++c) { v[c] = next_uniform(&seed) - 0.5; len += v[c] * v[c]; }
    for (int c = 0; c < 3; ++c) pts[3 * i + c] = i % 10 == 9 ? pts[3 * (i - 1) + c] : v[c] / sqrt(len);
  }
  for (int i = 0; i < M * 3; ++i) queries[i] = 2 * next_uniform(&seed) - 1;

  for (int t = 1; t <= 4; ++t) {
    if (nglo_knn(pts, N, NULL, N, K, t, idx, dist) != NGLO_OK) return fail("nglo_knn", t);
    if (t == 1) memcpy(idx1, idx, sizeof idx);
    else if (memcmp(idx, idx1, sizeof idx) != 0) return fail("self kNN differs from 1 thread", t);

    nglo_knn_index* index = NULL;
    if (nglo_knn_index_create(pts, N, &index) != NGLO_OK) return fail("index create", t);
    if (nglo_knn_index_query(index, queries, M, K, t, idx, dist) != NGLO_OK)
      return fail("index query", t);
    if (nglo_knn_index_query_self(index, K, t, idx, dist) != NGLO_OK) return fail("query_self", t);
    if (memcmp(idx, idx1, sizeof idx) != 0) return fail("index self query differs", t);
    nglo_knn_index_destroy(index);

    if (nglo_pca_normals(pts, N, 12, t, nrm) != NGLO_OK) return fail("nglo_pca_normals", t);
    if (t == 1) memcpy(nrm1, nrm, sizeof nrm);
    else if (memcmp(nrm, nrm1, sizeof nrm) != 0) return fail("PCA normals differ", t);
  }
  /* NGL: the first thread count given is the reference for the others. */
  const int defaults[3] = {1, 2, 4};
  const int fits = argc > 2 ? argc - 2 : 3;
  for (int j = 0; j < fits; ++j) {
    const int t = argc > 2 ? atoi(argv[2 + j]) : defaults[j];
    if (nglo_ngl_normals(pts, n_ngl, 3, t, nrm) != NGLO_OK) return fail("nglo_ngl_normals", t);
    if (j == 0) memcpy(nrm1, nrm, n_ngl * 3 * sizeof(float));
    else if (memcmp(nrm, nrm1, n_ngl * 3 * sizeof(float)) != 0) return fail("NGL normals differ", t);
  }
  printf("thread_driver ok\n");
  return 0;
}
