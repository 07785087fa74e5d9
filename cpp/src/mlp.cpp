#include "mlp.hpp"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <random>
#include <stdexcept>

#include "cpu_level.hpp"

#ifdef NGLO_RT_X86_KERNELS
#include <immintrin.h>
#endif

namespace nglo {

std::size_t MlpShape::parameter_count() const { return detail::MlpLayout(*this).total; }

std::vector<float> mlp_initial_parameters(const MlpShape& shape, double radius,
                                          std::uint64_t seed) {
  // Geometric initialisation (Atzmon & Lipman, SAL) for ReLU nets: f starts close to |x| - r,
  // negative inside a sphere, so the gradient starts out pointing outward.
  const detail::MlpLayout L(shape);
  std::vector<float> p(L.total, 0.0f);
  std::mt19937_64 rng(seed ^ 0x6e676c5f696e6974ULL);
  const double pi = 3.14159265358979323846;
  for (int l = 0; l <= L.depth; ++l) {
    const int out = L.out_dim(l), in = L.in_dim(l);
    float* w = p.data() + L.w_offset[l];
    if (l < L.depth) {
      std::normal_distribution<double> g(0.0, std::sqrt(2.0) / std::sqrt(double(out)));
      for (int i = 0; i < out * in; ++i) w[i] = static_cast<float>(g(rng));
    } else {
      std::normal_distribution<double> g(std::sqrt(pi) / std::sqrt(double(in)), 1e-4);
      for (int i = 0; i < in; ++i) w[i] = static_cast<float>(g(rng));
      p[L.b_offset[l]] = static_cast<float>(-radius);
    }
  }
  return p;
}

namespace detail {

MlpLayout::MlpLayout(const MlpShape& s) : width(s.width), depth(s.depth) {
  if (s.width < 1 || s.depth < 1) throw std::invalid_argument("MLP width and depth must be >= 1");
  std::size_t off = 0;
  for (int l = 0; l <= depth; ++l) {
    w_offset.push_back(off);
    off += std::size_t(out_dim(l)) * in_dim(l);
    b_offset.push_back(off);
    off += out_dim(l);
  }
  total = off;
}

void MlpTransposed::update(const MlpLayout& L, const float* params) {
  wt.resize(L.depth + 1);
  for (int l = 0; l <= L.depth; ++l) {
    const int out = L.out_dim(l), in = L.in_dim(l);
    const float* w = params + L.w_offset[l];
    wt[l].resize(std::size_t(in) * out);
    for (int o = 0; o < out; ++o)
      for (int i = 0; i < in; ++i) wt[l][std::size_t(i) * out + o] = w[std::size_t(o) * in + i];
  }
}

namespace {

// The two products the MLP needs, register-blocked for the widths it uses: R rows of the output
// times NV vectors of columns (R x NV accumulators) stay in registers while the inner dimension
// streams through, so each weight row is loaded once per R samples. Each element is the plain
// loop's sum in the plain loop's order whatever the vector width and blocking, so kernel sets
// that round the products the same way give the same bits; widths that are not a multiple of
// the vector (the 3-wide input layer) take the plain loops.
typedef float Vec4 __attribute__((vector_size(16)));
typedef float Vec8 __attribute__((vector_size(32)));
typedef float Vec16 __attribute__((vector_size(64)));

// The helpers take vectors by reference: compiled outside their kernel's instruction set (before
// inlining), a 32- or 64-byte vector passed by value would have no agreed ABI.
template <class V>
constexpr int lanes() { return int(sizeof(V) / sizeof(float)); }
template <class V>
inline void load(V& v, const float* p) { std::memcpy(&v, p, sizeof v); }
template <class V>
inline void store(float* p, const V& v) { std::memcpy(p, &v, sizeof v); }

// acc += s b, rounded twice (the library is built with -ffp-contract=off, so the compiler never
// fuses on its own and every build gives the same bits on the same CPU).
template <class V>
inline void madd(V& acc, float s, const V& b) { acc += s * b; }

#ifdef NGLO_RT_X86_KERNELS
// Fused (one rounding) in the AVX2 and AVX-512 sets: explicit, so that it does not depend on the
// compiler's contraction rules; both sets give the same bits.
__attribute__((target("avx2,fma"))) inline void madd(Vec8& acc, float s, const Vec8& b) {
  acc = _mm256_fmadd_ps(_mm256_set1_ps(s), b, acc);
}
__attribute__((target("avx512f"))) inline void madd(Vec16& acc, float s, const Vec16& b) {
  acc = _mm512_fmadd_ps(_mm512_set1_ps(s), b, acc);
}
#endif

// What a product's output goes through on its way to memory (saves a pass over it): nothing,
// the ReLU (max(x, 0)), or the ReLU's derivative of a gate (x where gate > 0, else 0), the same
// selections as the elementwise loops below, so the same bits.
enum class Post { none, relu, mask };

template <Post P, class V>
inline void post(V& x, const float* gate) {
  typedef decltype(x < x) Mask;
  if constexpr (P == Post::relu) {
    x = (V)((Mask)x & ~(x < V{}));
  } else if constexpr (P == Post::mask) {
    V g;
    load(g, gate);
    x = (V)((Mask)x & (g > V{}));
  }
}

// out rows [r, r+R) x columns [c, c + NV lanes) of A (m x k) * B (k x n) [+ bias], through P.
template <class V, int R, int NV, Post P>
inline void gemm_tile(const float* A, const float* B, const float* bias, float* out,
                      const float* gate, std::size_t r, int k, int n, int c) {
  constexpr int L = lanes<V>();
  V acc[R][NV];
  for (int v = 0; v < NV; ++v) {
    V init{};
    if (bias) load(init, bias + c + L * v);
    for (int i = 0; i < R; ++i) acc[i][v] = init;
  }
  for (int j = 0; j < k; ++j) {
    const float* b = B + std::size_t(j) * n + c;
    V bv[NV];
    for (int v = 0; v < NV; ++v) load(bv[v], b + L * v);
    for (int i = 0; i < R; ++i) {
      const float s = A[(r + i) * k + j];
      for (int v = 0; v < NV; ++v) madd(acc[i][v], s, bv[v]);
    }
  }
  for (int i = 0; i < R; ++i)
    for (int v = 0; v < NV; ++v) {
      const std::size_t at = (r + i) * n + c + L * v;
      post<P>(acc[i][v], gate + at);
      store(out + at, acc[i][v]);
    }
}

template <class V, int R, int NV, Post P>
inline void gemm_panel(const float* A, const float* B, const float* bias, float* out,
                       const float* gate, std::size_t m, int k, int n, int c) {
  std::size_t r = 0;
  for (; r + R <= m; r += R) gemm_tile<V, R, NV, P>(A, B, bias, out, gate, r, k, n, c);
  for (; r < m; ++r) gemm_tile<V, 1, NV, P>(A, B, bias, out, gate, r, k, n, c);
}

// The elementwise loops of a step, written plainly: exact operations, so every vector width
// the compiler picks gives the same bits. Compiled inside each kernel set below (flatten), they
// run at its width instead of the baseline's 4 lanes.

// z = max(z, 0) (the ReLU).
inline void relu_rows(float* z, std::size_t count) {
  for (std::size_t i = 0; i < count; ++i) z[i] = std::max(z[i], 0.0f);
}

// out = in where a > 0, else 0 (the ReLU's derivative). Both loads are unconditional, so the
// compiler emits compares and selects for any vector unit; a branch per element mispredicts
// half the time (measured: 16 % of NGL's fit time in a baseline x86-64 build).
inline void relu_mask_rows(const float* a, const float* in, float* out, std::size_t count) {
  for (std::size_t i = 0; i < count; ++i) {
    const float x = in[i];
    out[i] = a[i] > 0.0f ? x : 0.0f;
  }
}

// Rows [r0, r1) of out = A B [+ bias], one sample at a time: the order every kernel keeps.
inline void gemm_plain(const float* A, const float* B, const float* bias, float* out,
                       std::size_t r0, std::size_t r1, int k, int n) {
  for (std::size_t r = r0; r < r1; ++r) {
    float* o = out + r * n;
    if (bias) std::copy(bias, bias + n, o); else std::fill(o, o + n, 0.0f);
    const float* a = A + r * k;
    for (int j = 0; j < k; ++j) {
      const float s = a[j];
      const float* b = B + std::size_t(j) * n;
      for (int c = 0; c < n; ++c) o[c] += s * b[c];
    }
  }
}

// out (m x N) = A (m x k) * B (k x N) [+ bias] for outputs narrower than a vector (e_0's 3
// columns, f's 1): a vector holds one output column of L samples, whose rows go through a
// transposed copy (a j-block x L). Each element is still the plain loop's sum, in its order and
// unfused (mul, then add), so these give the plain loop's bits; one sample at a time, each sum
// was a chain of dependent adds through memory (26 % of a step, measured).
template <class V, int N>
inline void gemm_narrow(const float* A, const float* B, const float* bias, float* out,
                        std::size_t m, int k) {
  constexpr int L = lanes<V>();
  constexpr int J = 64;  // columns of A per transposed block
  alignas(64) float T[J * L];
  std::size_t r = 0;
  for (; r + L <= m; r += L) {
    V acc[N];
    for (int c = 0; c < N; ++c) {
      float init[L];
      std::fill(init, init + L, bias ? bias[c] : 0.0f);  // exactly, -0 included
      load(acc[c], init);
    }
    for (int j0 = 0; j0 < k; j0 += J) {
      const int jn = std::min(J, k - j0);
      for (int i = 0; i < L; ++i) {
        const float* a = A + (r + i) * k + j0;
        for (int j = 0; j < jn; ++j) T[j * L + i] = a[j];
      }
      for (int j = 0; j < jn; ++j) {
        V a;
        load(a, T + j * L);
        const float* b = B + std::size_t(j0 + j) * N;
        for (int c = 0; c < N; ++c) acc[c] = acc[c] + a * b[c];
      }
    }
    for (int c = 0; c < N; ++c) {
      float column[L];
      store(column, acc[c]);
      for (int i = 0; i < L; ++i) out[(r + i) * N + c] = column[i];
    }
  }
  gemm_plain(A, B, bias, out, r, m, k, N);
}

template <class V, int R, int NV, Post P>
inline void gemm_panels(const float* A, const float* B, const float* bias, float* out,
                        const float* gate, std::size_t m, int k, int n) {
  constexpr int L = lanes<V>();
  int c = 0;
  for (; c + NV * L <= n; c += NV * L) gemm_panel<V, R, NV, P>(A, B, bias, out, gate, m, k, n, c);
  for (; c < n; c += L) gemm_panel<V, R, 1, P>(A, B, bias, out, gate, m, k, n, c);
}

// out (m x n) = A (m x k) * B (k x n) [+ bias], through `post` (gate: m x n, for Post::mask).
template <class V, int R, int NV>
inline void gemm_rows_with(const float* A, const float* B, const float* bias, float* out,
                           std::size_t m, int k, int n, Post p, const float* gate) {
  constexpr int L = lanes<V>();
  if (n % L == 0) {
    if (p == Post::relu) return gemm_panels<V, R, NV, Post::relu>(A, B, bias, out, gate, m, k, n);
    if (p == Post::mask) return gemm_panels<V, R, NV, Post::mask>(A, B, bias, out, gate, m, k, n);
    return gemm_panels<V, R, NV, Post::none>(A, B, bias, out, gate, m, k, n);
  }
  if (n == 1) {
    gemm_narrow<V, 1>(A, B, bias, out, m, k);
  } else if (n == 3) {
    gemm_narrow<V, 3>(A, B, bias, out, m, k);
  } else {
    gemm_plain(A, B, bias, out, 0, m, k, n);
  }
  if (p == Post::relu) relu_rows(out, m * n);
  if (p == Post::mask) relu_mask_rows(gate, out, out, m * n);
}

// G rows [i, i+R) x columns [c, c + NV lanes) += S^T A over all m samples.
template <class V, int R, int NV>
inline void outer_tile(const float* S, const float* A, float* G, std::size_t m, int n, int k,
                       int i, int c) {
  constexpr int L = lanes<V>();
  V acc[R][NV];
  for (int a = 0; a < R; ++a)
    for (int v = 0; v < NV; ++v) load(acc[a][v], G + std::size_t(i + a) * k + c + L * v);
  for (std::size_t r = 0; r < m; ++r) {
    const float* row = A + r * k + c;
    V av[NV];
    for (int v = 0; v < NV; ++v) load(av[v], row + L * v);
    for (int a = 0; a < R; ++a) {
      const float s = S[r * n + i + a];
      for (int v = 0; v < NV; ++v) madd(acc[a][v], s, av[v]);
    }
  }
  for (int a = 0; a < R; ++a)
    for (int v = 0; v < NV; ++v) store(G + std::size_t(i + a) * k + c + L * v, acc[a][v]);
}

template <class V, int R, int NV>
inline void outer_panel(const float* S, const float* A, float* G, std::size_t m, int n, int k,
                        int c) {
  int i = 0;
  for (; i + R <= n; i += R) outer_tile<V, R, NV>(S, A, G, m, n, k, i, c);
  for (; i < n; ++i) outer_tile<V, 1, NV>(S, A, G, m, n, k, i, c);
}

// G rows [i, i + NV lanes) += S^T A for G narrower than a vector (k columns, the input layer's
// 3): a vector runs down a column of G, so the m-sample sums go on in the plain loop's order and
// unfused, and give its bits (a row at a time, they were chains of adds through memory).
template <class V, int NV>
inline void outer_narrow(const float* S, const float* A, float* G, std::size_t m, int n, int k,
                         int i) {
  constexpr int L = lanes<V>();
  for (int c = 0; c < k; ++c) {
    V acc[NV];
    float column[L];
    for (int v = 0; v < NV; ++v) {
      for (int a = 0; a < L; ++a) column[a] = G[std::size_t(i + L * v + a) * k + c];
      load(acc[v], column);
    }
    for (std::size_t r = 0; r < m; ++r) {
      const float s = A[r * k + c];
      const float* row = S + r * n + i;
      for (int v = 0; v < NV; ++v) {
        V sv;
        load(sv, row + L * v);
        acc[v] = acc[v] + sv * s;
      }
    }
    for (int v = 0; v < NV; ++v) {
      store(column, acc[v]);
      for (int a = 0; a < L; ++a) G[std::size_t(i + L * v + a) * k + c] = column[a];
    }
  }
}

// G (n x k) += S^T (n x m) * A (m x k).
template <class V, int R, int NV>
inline void accumulate_outer_with(const float* S, const float* A, float* G, std::size_t m, int n,
                                  int k) {
  constexpr int L = lanes<V>();
  if (k % L == 0) {
    int c = 0;
    for (; c + NV * L <= k; c += NV * L) outer_panel<V, R, NV>(S, A, G, m, n, k, c);
    for (; c < k; c += L) outer_panel<V, R, 1>(S, A, G, m, n, k, c);
    return;
  }
  if (n % L == 0) {
    int i = 0;
    for (; i + NV * L <= n; i += NV * L) outer_narrow<V, NV>(S, A, G, m, n, k, i);
    for (; i < n; i += L) outer_narrow<V, 1>(S, A, G, m, n, k, i);
    return;
  }
  for (std::size_t r = 0; r < m; ++r) {
    const float* s = S + r * n;
    const float* a = A + r * k;
    for (int i = 0; i < n; ++i) {
      const float v = s[i];
      float* g = G + std::size_t(i) * k;
      for (int c = 0; c < k; ++c) g[c] += v * a[c];
    }
  }
}

// g (n) += the m rows of x (m x n), in row order.
inline void add_rows_plain(const float* x, float* g, std::size_t m, std::size_t n) {
  for (std::size_t r = 0; r < m; ++r) {
    const float* row = x + r * n;
    for (std::size_t c = 0; c < n; ++c) g[c] += row[c];
  }
}

// Adam (b1 0.9, b2 0.999, eps 1e-8) in float64, D doubles at a time (the square root has no
// generic vector form; the compiler keeps std::sqrt scalar for errno). IEEE arithmetic, division
// and square root are exact to the element, so every width gives the plain loop's bits.
typedef double VecD2 __attribute__((vector_size(16)));
typedef double VecD4 __attribute__((vector_size(32)));
typedef double VecD8 __attribute__((vector_size(64)));
#ifdef NGLO_RT_X86_KERNELS
inline void vsqrt(VecD2& x) { x = (VecD2)_mm_sqrt_pd((__m128d)x); }
__attribute__((target("avx2"))) inline void vsqrt(VecD4& x) {
  x = (VecD4)_mm256_sqrt_pd((__m256d)x);
}
__attribute__((target("avx512f"))) inline void vsqrt(VecD8& x) {
  x = (VecD8)_mm512_maskz_sqrt_pd(0xff, (__m512d)x);  // (no undefined source lanes)
}
#endif

inline void adam_element(float* params, const float* grad, double* m, double* v, std::size_t i,
                         double lr, double c1, double c2) {
  const double b1 = 0.9, b2 = 0.999, eps = 1e-8;
  m[i] = b1 * m[i] + (1 - b1) * grad[i];
  v[i] = b2 * v[i] + (1 - b2) * double(grad[i]) * grad[i];
  params[i] -= static_cast<float>(lr * (m[i] / c1) / (std::sqrt(v[i] / c2) + eps));
}

template <class VD>
inline void adam_with(float* params, const float* grad, double* m, double* v, std::size_t n,
                      double lr, double c1, double c2) {
  std::size_t i = 0;
#ifdef NGLO_RT_X86_KERNELS
  constexpr int D = int(sizeof(VD) / sizeof(double));
  typedef float VF __attribute__((vector_size(D * sizeof(float))));
  const double b1 = 0.9, b2 = 0.999, eps = 1e-8;
  for (; i + D <= n; i += D) {
    VF gf, pf;
    VD mv, vv;
    std::memcpy(&gf, grad + i, sizeof gf);
    std::memcpy(&pf, params + i, sizeof pf);
    std::memcpy(&mv, m + i, sizeof mv);
    std::memcpy(&vv, v + i, sizeof vv);
    const VD g = __builtin_convertvector(gf, VD);
    mv = b1 * mv + (1 - b1) * g;
    vv = b2 * vv + (1 - b2) * g * g;
    VD root = vv / c2;
    vsqrt(root);
    const VD step = lr * (mv / c1) / (root + eps);
    pf -= __builtin_convertvector(step, VF);
    std::memcpy(m + i, &mv, sizeof mv);
    std::memcpy(v + i, &vv, sizeof vv);
    std::memcpy(params + i, &pf, sizeof pf);
  }
#endif
  for (; i < n; ++i) adam_element(params, grad, m, v, i, lr, c1, c2);
}

// One kernel set per instruction set, each compiled for it (flatten: the templates above are
// inlined, so they take the set's registers and instructions) and picked once at run time from
// the CPU, so a portable build runs them as fast as a -march=native one. Tiles fill the
// register file without spilling: 4 x 4 zmm (32 registers), 4 x 2 ymm and 4 x 2 xmm (16).
struct KernelSet {
  void (*gemm)(const float*, const float*, const float*, float*, std::size_t, int, int, Post,
               const float*);
  void (*outer)(const float*, const float*, float*, std::size_t, int, int);
  void (*mask)(const float*, const float*, float*, std::size_t);
  void (*add_rows)(const float*, float*, std::size_t, std::size_t);
  void (*adam)(float*, const float*, double*, double*, std::size_t, double, double, double);
};

// A width that fills the half vector W but not V (24 for V of 16 lanes) takes W's fused
// kernels, so AVX-512 gives AVX2's bits at every width (V's unfused loop would differ).
#define NGLO_RT_KERNEL_SET(NAME, ATTR, V, NV, W, NW, VD)                                       \
  ATTR void NAME##_gemm(const float* A, const float* B, const float* bias, float* out,        \
                        std::size_t m, int k, int n, Post p, const float* gate) {             \
    if (n % lanes<V>() != 0 && n % lanes<W>() == 0)                                           \
      return gemm_rows_with<W, 4, NW>(A, B, bias, out, m, k, n, p, gate);                     \
    gemm_rows_with<V, 4, NV>(A, B, bias, out, m, k, n, p, gate);                              \
  }                                                                                           \
  ATTR void NAME##_outer(const float* S, const float* A, float* G, std::size_t m, int n,      \
                         int k) {                                                             \
    if (k % lanes<V>() != 0 && k % lanes<W>() == 0)                                           \
      return accumulate_outer_with<W, 4, NW>(S, A, G, m, n, k);                               \
    accumulate_outer_with<V, 4, NV>(S, A, G, m, n, k);                                        \
  }                                                                                           \
  ATTR void NAME##_mask(const float* a, const float* in, float* out, std::size_t count) {     \
    relu_mask_rows(a, in, out, count);                                                        \
  }                                                                                           \
  ATTR void NAME##_add_rows(const float* x, float* g, std::size_t m, std::size_t n) {         \
    add_rows_plain(x, g, m, n);                                                               \
  }                                                                                           \
  ATTR void NAME##_adam(float* p, const float* g, double* m, double* v, std::size_t n,        \
                        double lr, double c1, double c2) {                                    \
    adam_with<VD>(p, g, m, v, n, lr, c1, c2);                                                 \
  }                                                                                           \
  constexpr KernelSet NAME##_set{NAME##_gemm, NAME##_outer, NAME##_mask, NAME##_add_rows,    \
                                 NAME##_adam};

NGLO_RT_KERNEL_SET(baseline, __attribute__((flatten)), Vec4, 2, Vec4, 2, VecD2)
#ifdef NGLO_RT_X86_KERNELS
NGLO_RT_KERNEL_SET(avx2, __attribute__((target("avx2,fma"), flatten)), Vec8, 2, Vec8, 2, VecD4)
NGLO_RT_KERNEL_SET(avx512, __attribute__((target("avx512f,avx2,fma"), flatten)), Vec16, 4, Vec8, 2,
                   VecD8)
#endif
#undef NGLO_RT_KERNEL_SET

// The best set the CPU runs (cpu_level.hpp: NGLO_RT_KERNELS caps it).
KernelSet pick_kernels() {
#ifdef NGLO_RT_X86_KERNELS
  if (kernel_level() == kAvx512) return avx512_set;
  if (kernel_level() == kAvx2) return avx2_set;
#endif
  return baseline_set;
}

const KernelSet& kernels() {
  static const KernelSet set = pick_kernels();
  return set;
}

void gemm_rows(const float* A, const float* B, const float* bias, float* out, std::size_t m,
               int k, int n, Post p = Post::none, const float* gate = nullptr) {
  kernels().gemm(A, B, bias, out, m, k, n, p, gate);
}

void accumulate_outer(const float* S, const float* A, float* G, std::size_t m, int n, int k) {
  kernels().outer(S, A, G, m, n, k);
}

void relu_mask(const float* a, const float* in, float* out, std::size_t count) {
  kernels().mask(a, in, out, count);
}

}  // namespace

MlpWorkspace::MlpWorkspace(const MlpLayout& layout, std::size_t capacity)
    : L_(layout), cap_(capacity) {
  const int H = L_.width;
  a_.resize(L_.depth + 1);
  s_.resize(L_.depth + 1);
  for (int l = 0; l <= L_.depth; ++l) {
    const int dim = l == 0 ? 3 : H;
    a_[l].resize(capacity * dim);
    if (l > 0) s_[l].resize(capacity * dim);
  }
  e0_.resize(capacity * 3);
  f_.resize(capacity);
  F_.resize(capacity);
  ebar_.resize(capacity * std::max(H, 3));  // first dL/de_0 (m x 3), then m x H
  sbar_.resize(capacity * std::max(H, 3));
  abar_.resize(capacity * H);
  zbar_.resize(capacity * H);
}

void MlpWorkspace::forward(const float* params, const MlpTransposed& t, const float* x,
                           std::size_t m) {
  std::copy(x, x + 3 * m, a_[0].begin());
  for (int l = 0; l < L_.depth; ++l) {
    const int in = L_.in_dim(l), out = L_.out_dim(l);
    float* z = a_[l + 1].data();
    gemm_rows(a_[l].data(), t.wt[l].data(), params + L_.b_offset[l], z, m, in, out, Post::relu);
  }
  // f = a_depth w_out + b (w_out: 1 x H, i.e. an H x 1 matrix)
  gemm_rows(a_[L_.depth].data(), params + L_.w_offset[L_.depth], params + L_.b_offset[L_.depth],
            f_.data(), m, L_.width, 1);
}

void MlpWorkspace::input_gradient(const float* params, std::size_t m) {
  const int H = L_.width, D = L_.depth;
  const float* w_out = params + L_.w_offset[D];
  float* e_top = sbar_.data();  // e_depth = w_out in every row (scratch: sbar_ is free here)
  for (std::size_t r = 0; r < m; ++r) std::copy(w_out, w_out + H, e_top + r * H);
  relu_mask(a_[D].data(), e_top, s_[D].data(), m * H);
  // e_{l-1} = s_l W_{l-1} (W_{l-1}: H x in), and s_{l-1} = e_{l-1} * mask_{l-1} as it is stored.
  for (int l = D; l > 1; --l)
    gemm_rows(s_[l].data(), params + L_.w_offset[l - 1], nullptr, s_[l - 1].data(), m, H, H,
              Post::mask, a_[l - 1].data());
  gemm_rows(s_[1].data(), params + L_.w_offset[0], nullptr, e0_.data(), m, H, 3);
}

void MlpWorkspace::eval(const float* params, const MlpTransposed& t, const float* x,
                        std::size_t m, float* f, float* grad) {
  for (std::size_t b = 0; b < m; b += cap_) {
    const std::size_t c = std::min(cap_, m - b);
    forward(params, t, x + 3 * b, c);
    input_gradient(params, c);
    std::copy(f_.begin(), f_.begin() + c, f + b);
    std::copy(e0_.begin(), e0_.begin() + 3 * c, grad + 3 * b);
  }
}

double MlpWorkspace::loss_gradient(const float* params, const MlpTransposed& t, const float* q,
                                   const float* targets, std::size_t m, double scale,
                                   float* grad) {
  if (m > cap_) throw std::invalid_argument("chunk larger than the workspace");
  const int H = L_.width, D = L_.depth;
  forward(params, t, q, m);
  input_gradient(params, m);

  // Per sample: L = |f v - t| with v = g/|g|. F = dL/df, G = dL/dg (written into ebar_ as e_0).
  double loss = 0;
  float* G = ebar_.data();
  for (std::size_t r = 0; r < m; ++r) {
    const float* g = e0_.data() + 3 * r;
    const double gn = std::max(1e-12, std::sqrt(double(g[0]) * g[0] + double(g[1]) * g[1] +
                                                 double(g[2]) * g[2]));
    const double v[3] = {g[0] / gn, g[1] / gn, g[2] / gn};
    const double f = f_[r];
    double d[3], dn2 = 0;
    for (int c = 0; c < 3; ++c) {
      d[c] = f * v[c] - targets[3 * r + c];
      dn2 += d[c] * d[c];
    }
    const double dn = std::sqrt(dn2);
    loss += dn;
    const double inv = scale / std::max(dn, 1e-12);
    const double u[3] = {d[0] * inv, d[1] * inv, d[2] * inv};  // dL/d(fv), scaled
    F_[r] = static_cast<float>(u[0] * v[0] + u[1] * v[1] + u[2] * v[2]);
    // dL/dv = f u; project out v and divide by |g| for dL/dg.
    const double uv = u[0] * v[0] + u[1] * v[1] + u[2] * v[2];
    for (int c = 0; c < 3; ++c) G[3 * r + c] = static_cast<float>(f * (u[c] - uv * v[c]) / gn);
  }

  // Reverse of the input-gradient chain: e_{l-1} = s_l W_{l-1}, s_l = e_l * mask_l, e_D = w_out.
  // ebar holds dL/de_{l-1}; sbar = dL/ds_l = ebar W_{l-1}^T.
  {
    float* eb = ebar_.data();
    float* next = sbar_.data();
    for (int l = 1; l <= D; ++l) {
      const int in = L_.in_dim(l - 1);
      accumulate_outer(s_[l].data(), eb, grad + L_.w_offset[l - 1], m, H, in);
      // sbar (m x H) = ebar (m x in) * W_{l-1}^T (in x H) = rows of wt[l-1], and the next
      // ebar = sbar * mask_l as it is stored.
      gemm_rows(eb, t.wt[l - 1].data(), nullptr, next, m, in, H, Post::mask, a_[l].data());
      std::swap(eb, next);
    }
    kernels().add_rows(eb, grad + L_.w_offset[D], m, H);
  }

  // Ordinary backpropagation of F through the forward pass.
  {
    const float* w_out = params + L_.w_offset[D];
    float* gw_out = grad + L_.w_offset[D];
    double gb_out = 0;
    for (std::size_t r = 0; r < m; ++r) {
      const float Fr = F_[r];
      gb_out += Fr;
      const float* a = a_[D].data() + r * H;
      for (int c = 0; c < H; ++c) {
        gw_out[c] += Fr * a[c];
        abar_[r * H + c] = Fr * w_out[c];
      }
    }
    grad[L_.b_offset[D]] += static_cast<float>(gb_out);
    float* zbar = zbar_.data();
    float* next = abar_.data();
    relu_mask(a_[D].data(), abar_.data(), zbar, m * H);
    for (int l = D; l >= 1; --l) {
      const int in = L_.in_dim(l - 1);
      accumulate_outer(zbar, a_[l - 1].data(), grad + L_.w_offset[l - 1], m, H, in);
      kernels().add_rows(zbar, grad + L_.b_offset[l - 1], m, H);
      if (l > 1) {  // zbar_{l-1} = (zbar W_{l-1}) * mask_{l-1}
        gemm_rows(zbar, params + L_.w_offset[l - 1], nullptr, next, m, H, in, Post::mask,
                  a_[l - 1].data());
        std::swap(zbar, next);
      }
    }
  }
  return loss * scale;
}

void add_rows(const float* x, float* g, std::size_t m, std::size_t n) {
  kernels().add_rows(x, g, m, n);
}

void adam_update(float* params, const float* grad, double* m, double* v, std::size_t n, double lr,
                 double c1, double c2) {
  kernels().adam(params, grad, m, v, n, lr, c1, c2);
}

}  // namespace detail

void mlp_eval(const MlpShape& shape, const float* params, const float* x, std::size_t m, float* f,
              float* grad) {
  const detail::MlpLayout L(shape);
  detail::MlpTransposed t;
  t.update(L, params);
  detail::MlpWorkspace ws(L, 256);
  ws.eval(params, t, x, m, f, grad);
}

double mlp_loss_and_gradient(const MlpShape& shape, const float* params, const float* q,
                             const float* targets, std::size_t m, float* param_grad) {
  const detail::MlpLayout L(shape);
  detail::MlpTransposed t;
  t.update(L, params);
  std::fill(param_grad, param_grad + L.total, 0.0f);
  const std::size_t chunk = 256;
  detail::MlpWorkspace ws(L, chunk);
  double loss = 0;
  for (std::size_t b = 0; b < m; b += chunk) {
    const std::size_t c = std::min(chunk, m - b);
    loss += ws.loss_gradient(params, t, q + 3 * b, targets + 3 * b, c, 1.0 / double(m), param_grad);
  }
  return loss;
}

}  // namespace nglo
