/* Calls the nglo_rt C API: kNN on a fixed pseudo-random cloud, checked against brute force,
 * the error path, and NGL normals on a sphere. Prints "knn_consumer ok <version>" and exits 0 on success. */
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "nglo_rt/nglo_rt.h"

#define N 500
#define K 8

static double next_uniform(uint64_t* s) { /* xorshift64*: reproducible, no libc rand() */
  *s ^= *s >> 12; *s ^= *s << 25; *s ^= *s >> 27;
  return (double)((*s * 2685821657736338717ULL) >> 11) / 9007199254740992.0;
}

static int fail(const char* what) {
  fprintf(stderr, "knn_consumer FAILED: %s (%s)\n", what, nglo_last_error());
  return 1;
}

int main(void) {
  static double pts[N * 3];
  static int64_t idx[N * K];
  static float dist[N * K];
  uint64_t seed = 42;
  for (int i = 0; i < N * 3; ++i) pts[i] = next_uniform(&seed);

  if (nglo_knn(pts, N, NULL, N, K, 2, idx, dist) != NGLO_OK) return fail("nglo_knn");

  for (int i = 0; i < N; ++i) {
    if (idx[i * K] != i) return fail("self not first");
    /* brute force: the K-th smallest distance must equal ours, and rows must be ascending */
    double best[K];
    for (int j = 0; j < K; ++j) best[j] = INFINITY;
    for (int j = 0; j < N; ++j) {
      double d = 0;
      for (int c = 0; c < 3; ++c) d += (pts[3 * i + c] - pts[3 * j + c]) * (pts[3 * i + c] - pts[3 * j + c]);
      d = sqrt(d);
      for (int s = 0; s < K; ++s) {
        if (d < best[s]) { memmove(best + s + 1, best + s, (K - 1 - s) * sizeof(double)); best[s] = d; break; }
      }
    }
    for (int s = 0; s < K; ++s) {
      if (fabs(best[s] - dist[i * K + s]) > 1e-6) return fail("distance differs from brute force");
      if (s > 0 && dist[i * K + s] < dist[i * K + s - 1]) return fail("row not ascending");
    }
  }

  /* Reusable index with separate queries. */
  nglo_knn_index* index = NULL;
  if (nglo_knn_index_create(pts, N, &index) != NGLO_OK) return fail("index create");
  double q[3] = {pts[30], pts[31], pts[32]};
  int64_t qi[K];
  float qd[K];
  if (nglo_knn_index_query(index, q, 1, K, 1, qi, qd) != NGLO_OK) return fail("index query");
  if (qi[0] != 10 || qd[0] != 0.0f) return fail("query at a point did not find it");

  /* Errors come back as status + message, never as an exception or a crash. */
  if (nglo_knn_index_query(index, q, 1, N + 1, 1, qi, qd) != NGLO_INVALID_ARGUMENT)
    return fail("k > n was accepted");
  if (strstr(nglo_last_error(), "k must be") == NULL) return fail("unexpected error message");
  nglo_knn_index_destroy(index);
  if (nglo_knn_index_create(NULL, 3, &index) != NGLO_INVALID_ARGUMENT || index != NULL)
    return fail("null points were accepted");

  /* Oriented normals on a sphere face outward. */
  static float nrm[N * 3];
  for (int i = 0; i < N; ++i) { /* project the cloud onto the unit sphere around (0.5, 0.5, 0.5) */
    double v[3], len = 0;
    for (int c = 0; c < 3; ++c) { v[c] = pts[3 * i + c] - 0.5; len += v[c] * v[c]; }
    len = sqrt(len);
    for (int c = 0; c < 3; ++c) pts[3 * i + c] = 0.5 + v[c] / len;
  }
  if (nglo_ngl_normals(pts, N, 0, 2, nrm) != NGLO_OK) return fail("nglo_ngl_normals");
  int outward = 0;
  for (int i = 0; i < N; ++i) {
    double d = 0;
    for (int c = 0; c < 3; ++c) d += (pts[3 * i + c] - 0.5) * nrm[3 * i + c];
    outward += d > 0;
  }
  if (outward < N * 95 / 100) return fail("NGL normals do not face outward");
  if (nglo_ngl_normals(pts, 10, 0, 2, nrm) != NGLO_INVALID_ARGUMENT) return fail("n < 16 accepted");

  printf("knn_consumer ok %s\n", nglo_version());
  return 0;
}
