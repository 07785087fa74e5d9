// The whole pipeline from C++ through the C API: reads n x 3 float64 points from a raw file,
// writes n x 3 float32 normals and n float32 confidences to raw files.
// Usage: estimate_consumer MODEL_DIR ONNXRUNTIME_LIB POINTS.f64 NORMALS.f32 CONFIDENCE.f32 SEED THREADS
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <iostream>
#include <string>
#include <vector>

#include "nglo_rt/nglo_rt.h"

static int fail(const std::string& what) {
  std::cerr << "estimate_consumer FAILED: " << what << " (" << nglo_last_error() << ")\n";
  return 1;
}

int main(int argc, char** argv) {
  if (argc != 8) {
    std::cerr << "usage: estimate_consumer MODEL_DIR ORT_LIB POINTS NORMALS CONFIDENCE SEED THREADS\n";
    return 2;
  }
  std::ifstream in(argv[3], std::ios::binary | std::ios::ate);
  if (!in) return fail("cannot open points file");
  const std::size_t bytes = static_cast<std::size_t>(in.tellg());
  std::vector<double> points(bytes / sizeof(double));
  in.seekg(0);
  in.read(reinterpret_cast<char*>(points.data()), static_cast<std::streamsize>(bytes));
  const std::size_t n = points.size() / 3;

  nglo_estimator* est = nullptr;
  // A missing model folder is an error status with a message, not a crash.
  if (nglo_estimator_create("/nonexistent", argv[2], 1, &est) == NGLO_OK || est != nullptr)
    return fail("a missing model folder was accepted");
  if (nglo_estimator_create(argv[1], argv[2], std::atoi(argv[7]), &est) != NGLO_OK)
    return fail("nglo_estimator_create");
  std::vector<float> normals(3 * n), confidence(n);
  if (nglo_estimate(est, points.data(), 100, 0, normals.data(), nullptr) != NGLO_INVALID_ARGUMENT)
    return fail("100 points were accepted");
  if (nglo_estimate(est, points.data(), n, std::strtoull(argv[6], nullptr, 10), normals.data(),
                    confidence.data()) != NGLO_OK)
    return fail("nglo_estimate");
  nglo_estimator_destroy(est);
  std::ofstream(argv[4], std::ios::binary)
      .write(reinterpret_cast<const char*>(normals.data()), static_cast<std::streamsize>(normals.size() * 4));
  std::ofstream(argv[5], std::ios::binary)
      .write(reinterpret_cast<const char*>(confidence.data()), static_cast<std::streamsize>(n * 4));
  std::cout << "estimate_consumer ok " << n << "\n";
  return 0;
}
