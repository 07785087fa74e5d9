// libFuzzer harness for the C API entry points that need no model: kNN (one-shot and index
// create/query/query_self/destroy) and PCA; built with -DNGLO_FUZZ_NGL it drives NGL alone
// (ngl_fuzzer: one NGL call runs 1200 Adam steps whatever the size, seconds under the
// sanitizers, so it gets its own harness and a longer timeout).
//
// Input layout: 8 header bytes, then the payload read as float64 coordinates (points, then
// queries). Header: [0] entry point, [1] n, [2] k, [3] threads (1..4), [4] m (queries),
// [5..7] NGL seed. n and m are cut to what the payload holds, so short inputs stay valid.
//
// A finding is anything other than "NGLO_OK with outputs that keep the header's promises" or "an
// error status with a message": sanitizer reports, crashes, a status outside the enum, a
// failure without a message, a handle left set on failure, indices out of range or unordered
// rows, non-unit normals.
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <algorithm>
#include <vector>

#include "nglo_rt/nglo_rt.h"

namespace {

// Sizes stay small so that one input runs in milliseconds (NGL fits per point).
constexpr std::size_t kMaxPoints = 48;
constexpr std::size_t kMaxQueries = 8;
constexpr std::size_t kMaxK = 20;

[[noreturn]] void finding(const char* what) {
  std::fprintf(stderr, "c_api_fuzzer finding: %s (last error: '%s')\n", what, nglo_last_error());
  std::abort();
}

// Returns true on NGLO_OK; on an error status checks the error contract.
bool ok(nglo_status s) {
  if (s == NGLO_OK) return true;
  if (s != NGLO_INVALID_ARGUMENT && s != NGLO_OUT_OF_MEMORY && s != NGLO_INTERNAL_ERROR)
    finding("status outside the nglo_status enum");
  if (nglo_last_error()[0] == '\0') finding("error status without a message");
  // Internal errors mean a bug or an unexpected state; the documented failures for bad input
  // are invalid-argument ones (out of memory is not expected at these sizes either).
  if (s != NGLO_INVALID_ARGUMENT) finding("status other than INVALID_ARGUMENT");
  return false;
}

// kNN rows: indices in [0, n), distinct within a row, distances finite, >= 0 and ascending;
// in a self query row i starts with i.
void check_knn(const std::vector<int64_t>& idx, const std::vector<float>& dist, std::size_t rows,
               std::size_t k, std::size_t n, bool self) {
  for (std::size_t r = 0; r < rows; ++r) {
    const int64_t* ri = &idx[r * k];
    const float* rd = &dist[r * k];
    if (self && ri[0] != static_cast<int64_t>(r)) finding("self query row not led by self");
    for (std::size_t j = 0; j < k; ++j) {
      if (ri[j] < 0 || ri[j] >= static_cast<int64_t>(n)) finding("kNN index out of range");
      if (std::isnan(rd[j]) || rd[j] < 0) finding("kNN distance NaN or negative");
      if (j > 0 && rd[j] < rd[j - 1]) finding("kNN distances not ascending");
      for (std::size_t i = 0; i < j; ++i)
        if (ri[i] == ri[j]) finding("kNN row repeats an index");
    }
  }
}

void check_normals(const std::vector<float>& nrm, std::size_t n) {
  for (std::size_t i = 0; i < n; ++i) {
    const double x = nrm[3 * i], y = nrm[3 * i + 1], z = nrm[3 * i + 2];
    const double len = std::sqrt(x * x + y * y + z * z);
    if (!(std::fabs(len - 1.0) < 1e-3)) finding("normal is not a finite unit vector");
  }
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  if (size < 8) return 0;
#ifdef NGLO_FUZZ_NGL
  const unsigned op = 4;
#else
  const unsigned op = data[0] % 4;
#endif
  std::size_t n = data[1] % (kMaxPoints + 1);
  const std::size_t k = data[2] % (kMaxK + 1);
  const int threads = 1 + data[3] % 4;
  std::size_t m = data[4] % (kMaxQueries + 1);
  uint64_t seed = 0;
  std::memcpy(&seed, data + 5, 3);

  // The payload as doubles, copied so that alignment does not matter.
  std::vector<double> xyz((size - 8) / sizeof(double));
  if (!xyz.empty()) std::memcpy(xyz.data(), data + 8, xyz.size() * sizeof(double));
  n = std::min(n, xyz.size() / 3);
  m = std::min(m, (xyz.size() - 3 * n) / 3);
  const double* points = xyz.data();
  const double* queries = xyz.data() + 3 * n;

  std::vector<int64_t> idx(std::max<std::size_t>(n, m) * k + 1);
  std::vector<float> dist(idx.size()), nrm(3 * n + 3);
  switch (op) {
    case 0:
      if (ok(nglo_knn(points, n, nullptr, n, k, threads, idx.data(), dist.data())))
        check_knn(idx, dist, n, k, n, true);
      break;
    case 1:
      if (ok(nglo_knn(points, n, queries, m, k, threads, idx.data(), dist.data())))
        check_knn(idx, dist, m, k, n, false);
      break;
    case 2: {
      nglo_knn_index* index = reinterpret_cast<nglo_knn_index*>(&seed);  // must be reset
      if (!ok(nglo_knn_index_create(points, n, &index))) {
        if (index != nullptr) finding("failed index create left the handle set");
        break;
      }
      if (ok(nglo_knn_index_query(index, queries, m, k, threads, idx.data(), dist.data())))
        check_knn(idx, dist, m, k, n, false);
      if (ok(nglo_knn_index_query_self(index, k, threads, idx.data(), dist.data())))
        check_knn(idx, dist, n, k, n, true);
      nglo_knn_index_destroy(index);
      break;
    }
    case 3:
      if (ok(nglo_pca_normals(points, n, k, threads, nrm.data()))) check_normals(nrm, n);
      break;
    default:
      if (ok(nglo_ngl_normals(points, n, seed, threads, nrm.data()))) check_normals(nrm, n);
      break;
  }
  return 0;
}
