#include "mlp.hpp"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <random>
#include <stdexcept>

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

// The two products the MLP needs, register-blocked for the widths it uses: four rows of the
// output times up to 64 columns (four 16-float vectors, 16 accumulators) stay in registers while
// the inner dimension streams through, so each weight row is loaded once per four samples. The
// per-element summation order is the plain loop's, whatever the blocking; widths that are not a
// multiple of 16 (the 3-wide input layer) take the plain loops.
typedef float Vec16 __attribute__((vector_size(64)));
constexpr int kLanes = 16;

inline Vec16 load16(const float* p) {
  Vec16 v;
  std::memcpy(&v, p, sizeof v);
  return v;
}
inline void store16(float* p, Vec16 v) { std::memcpy(p, &v, sizeof v); }

// out rows [r, r+R) x columns [c, c + 16 V) of A (m x k) * B (k x n) [+ bias].
template <int R, int V>
void gemm_tile(const float* A, const float* B, const float* bias, float* out, std::size_t r,
               int k, int n, int c) {
  Vec16 acc[R][V];
  for (int v = 0; v < V; ++v) {
    const Vec16 init = bias ? load16(bias + c + kLanes * v) : Vec16{};
    for (int i = 0; i < R; ++i) acc[i][v] = init;
  }
  for (int j = 0; j < k; ++j) {
    const float* b = B + std::size_t(j) * n + c;
    Vec16 bv[V];
    for (int v = 0; v < V; ++v) bv[v] = load16(b + kLanes * v);
    for (int i = 0; i < R; ++i) {
      const float s = A[(r + i) * k + j];
      for (int v = 0; v < V; ++v) acc[i][v] += s * bv[v];
    }
  }
  for (int i = 0; i < R; ++i)
    for (int v = 0; v < V; ++v) store16(out + (r + i) * n + c + kLanes * v, acc[i][v]);
}

template <int V>
void gemm_panel(const float* A, const float* B, const float* bias, float* out, std::size_t m,
                int k, int n, int c) {
  std::size_t r = 0;
  for (; r + 4 <= m; r += 4) gemm_tile<4, V>(A, B, bias, out, r, k, n, c);
  for (; r < m; ++r) gemm_tile<1, V>(A, B, bias, out, r, k, n, c);
}

// out (m x n) = A (m x k) * B (k x n) [+ bias].
void gemm_rows(const float* A, const float* B, const float* bias, float* out, std::size_t m,
               int k, int n) {
  if (n % kLanes == 0) {
    int c = 0;
    for (; c + 4 * kLanes <= n; c += 4 * kLanes) gemm_panel<4>(A, B, bias, out, m, k, n, c);
    switch ((n - c) / kLanes) {
      case 3: gemm_panel<3>(A, B, bias, out, m, k, n, c); break;
      case 2: gemm_panel<2>(A, B, bias, out, m, k, n, c); break;
      case 1: gemm_panel<1>(A, B, bias, out, m, k, n, c); break;
      default: break;
    }
    return;
  }
  for (std::size_t r = 0; r < m; ++r) {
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

// G rows [i, i+R) x columns [c, c + 16 V) += S^T A over all m samples.
template <int R, int V>
void outer_tile(const float* S, const float* A, float* G, std::size_t m, int n, int k, int i,
                int c) {
  Vec16 acc[R][V];
  for (int a = 0; a < R; ++a)
    for (int v = 0; v < V; ++v) acc[a][v] = load16(G + std::size_t(i + a) * k + c + kLanes * v);
  for (std::size_t r = 0; r < m; ++r) {
    const float* row = A + r * k + c;
    Vec16 av[V];
    for (int v = 0; v < V; ++v) av[v] = load16(row + kLanes * v);
    for (int a = 0; a < R; ++a) {
      const float s = S[r * n + i + a];
      for (int v = 0; v < V; ++v) acc[a][v] += s * av[v];
    }
  }
  for (int a = 0; a < R; ++a)
    for (int v = 0; v < V; ++v) store16(G + std::size_t(i + a) * k + c + kLanes * v, acc[a][v]);
}

template <int V>
void outer_panel(const float* S, const float* A, float* G, std::size_t m, int n, int k, int c) {
  int i = 0;
  for (; i + 4 <= n; i += 4) outer_tile<4, V>(S, A, G, m, n, k, i, c);
  for (; i < n; ++i) outer_tile<1, V>(S, A, G, m, n, k, i, c);
}

// G (n x k) += S^T (n x m) * A (m x k).
void accumulate_outer(const float* S, const float* A, float* G, std::size_t m, int n, int k) {
  if (k % kLanes == 0) {
    int c = 0;
    for (; c + 4 * kLanes <= k; c += 4 * kLanes) outer_panel<4>(S, A, G, m, n, k, c);
    switch ((k - c) / kLanes) {
      case 3: outer_panel<3>(S, A, G, m, n, k, c); break;
      case 2: outer_panel<2>(S, A, G, m, n, k, c); break;
      case 1: outer_panel<1>(S, A, G, m, n, k, c); break;
      default: break;
    }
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

}  // namespace

MlpWorkspace::MlpWorkspace(const MlpLayout& layout, std::size_t capacity)
    : L_(layout), cap_(capacity) {
  const int H = L_.width;
  a_.resize(L_.depth + 1);
  e_.resize(L_.depth + 1);
  s_.resize(L_.depth + 1);
  for (int l = 0; l <= L_.depth; ++l) {
    const int dim = l == 0 ? 3 : H;
    a_[l].resize(capacity * dim);
    e_[l].resize(capacity * dim);
    s_[l].resize(capacity * dim);
  }
  f_.resize(capacity);
  F_.resize(capacity);
  ebar_.resize(capacity * H);
  sbar_.resize(capacity * H);
  abar_.resize(capacity * H);
  zbar_.resize(capacity * H);
}

void MlpWorkspace::forward(const float* params, const MlpTransposed& t, const float* x,
                           std::size_t m) {
  std::copy(x, x + 3 * m, a_[0].begin());
  for (int l = 0; l < L_.depth; ++l) {
    const int in = L_.in_dim(l), out = L_.out_dim(l);
    float* z = a_[l + 1].data();
    gemm_rows(a_[l].data(), t.wt[l].data(), params + L_.b_offset[l], z, m, in, out);
    for (std::size_t i = 0; i < m * out; ++i) z[i] = std::max(z[i], 0.0f);
  }
  const int H = L_.width;
  const float* w = params + L_.w_offset[L_.depth];
  const float b = params[L_.b_offset[L_.depth]];
  for (std::size_t r = 0; r < m; ++r) {
    const float* a = a_[L_.depth].data() + r * H;
    float acc = b;
    for (int c = 0; c < H; ++c) acc += w[c] * a[c];
    f_[r] = acc;
  }
}

void MlpWorkspace::input_gradient(const float* params, std::size_t m) {
  const int H = L_.width, D = L_.depth;
  const float* w_out = params + L_.w_offset[D];
  for (std::size_t r = 0; r < m; ++r) std::copy(w_out, w_out + H, e_[D].data() + r * H);
  for (int l = D; l >= 1; --l) {
    const float* a = a_[l].data();
    float* s = s_[l].data();
    const float* e = e_[l].data();
    for (std::size_t i = 0; i < m * H; ++i) s[i] = a[i] > 0.0f ? e[i] : 0.0f;
    // e_{l-1} = s_l W_{l-1}  (W_{l-1}: H x in)
    gemm_rows(s, params + L_.w_offset[l - 1], nullptr, e_[l - 1].data(), m, H, L_.in_dim(l - 1));
  }
}

void MlpWorkspace::eval(const float* params, const MlpTransposed& t, const float* x,
                        std::size_t m, float* f, float* grad) {
  for (std::size_t b = 0; b < m; b += cap_) {
    const std::size_t c = std::min(cap_, m - b);
    forward(params, t, x + 3 * b, c);
    input_gradient(params, c);
    std::copy(f_.begin(), f_.begin() + c, f + b);
    std::copy(e_[0].begin(), e_[0].begin() + 3 * c, grad + 3 * b);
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
    const float* g = e_[0].data() + 3 * r;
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
    std::vector<float>& eb = ebar_;
    for (int l = 1; l <= D; ++l) {
      const int in = L_.in_dim(l - 1);
      accumulate_outer(s_[l].data(), eb.data(), grad + L_.w_offset[l - 1], m, H, in);
      // sbar (m x H) = ebar (m x in) * W_{l-1}^T (in x H) = rows of wt[l-1]
      gemm_rows(eb.data(), t.wt[l - 1].data(), nullptr, sbar_.data(), m, in, H);
      const float* a = a_[l].data();
      for (std::size_t i = 0; i < m * H; ++i) eb[i] = a[i] > 0.0f ? sbar_[i] : 0.0f;
    }
    float* gw_out = grad + L_.w_offset[D];
    for (std::size_t r = 0; r < m; ++r)
      for (int c = 0; c < H; ++c) gw_out[c] += eb[r * H + c];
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
    for (int l = D; l >= 1; --l) {
      const float* a = a_[l].data();
      for (std::size_t i = 0; i < m * H; ++i) zbar_[i] = a[i] > 0.0f ? abar_[i] : 0.0f;
      const int in = L_.in_dim(l - 1);
      accumulate_outer(zbar_.data(), a_[l - 1].data(), grad + L_.w_offset[l - 1], m, H, in);
      float* gb = grad + L_.b_offset[l - 1];
      for (std::size_t r = 0; r < m; ++r)
        for (int c = 0; c < H; ++c) gb[c] += zbar_[r * H + c];
      if (l > 1)  // abar_{l-1} = zbar W_{l-1}
        gemm_rows(zbar_.data(), params + L_.w_offset[l - 1], nullptr, abar_.data(), m, H, in);
    }
  }
  return loss * scale;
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
