// Which vector instruction set the hand-vectorised kernels (mlp.cpp, scales.cpp) use: the best
// the CPU runs, picked once per process; NGLO_RT_KERNELS=baseline|avx2 caps it (tests,
// comparisons).
#pragma once

#include <cstdlib>
#include <cstring>

#if defined(__x86_64__) || defined(__i386__)
#define NGLO_RT_X86_KERNELS 1
#endif

namespace nglo::detail {

enum KernelLevel { kBaseline = 0, kAvx2 = 1, kAvx512 = 2 };  // AVX2 includes FMA

inline int detect_kernel_level() {
  int level = kBaseline;
#ifdef NGLO_RT_X86_KERNELS
  __builtin_cpu_init();
  if (__builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma")) level = kAvx2;
  if (level == kAvx2 && __builtin_cpu_supports("avx512f")) level = kAvx512;
#endif
  if (const char* cap = std::getenv("NGLO_RT_KERNELS")) {
    if (std::strcmp(cap, "baseline") == 0) level = kBaseline;
    if (std::strcmp(cap, "avx2") == 0 && level > kAvx2) level = kAvx2;
  }
  return level;
}

inline int kernel_level() {
  static const int level = detect_kernel_level();
  return level;
}

}  // namespace nglo::detail
