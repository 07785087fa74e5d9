// The NGL network on batches: forward pass, input gradient, and the NGL loss's parameter gradient
// (a double backward pass, written out by hand for ReLU, whose masks have zero derivative).
#pragma once

#include <cstddef>
#include <vector>

#include "nglo_rt/ngl.hpp"

namespace nglo::detail {

// Where each layer's W (out x in) and b (out) sit in the flat parameter vector.
struct MlpLayout {
  int width, depth;
  std::vector<std::size_t> w_offset, b_offset;  // layers 0..depth (depth = the output layer)
  std::size_t total;
  explicit MlpLayout(const MlpShape& s);
  int in_dim(int l) const { return l == 0 ? 3 : width; }
  int out_dim(int l) const { return l == depth ? 1 : width; }
};

// Transposed copies of the weight matrices (in x out), shared read-only by all chunks of a step.
struct MlpTransposed {
  std::vector<std::vector<float>> wt;
  void update(const MlpLayout& layout, const float* params);
};

// Per-thread scratch for one chunk of at most `capacity` samples.
class MlpWorkspace {
 public:
  MlpWorkspace(const MlpLayout& layout, std::size_t capacity);
  // f (m) and grad f (m x 3) at x (m x 3).
  void eval(const float* params, const MlpTransposed& t, const float* x, std::size_t m, float* f,
            float* grad);
  // Sum over the chunk of the NGL loss / scale, and its parameter gradient / scale added to grad.
  double loss_gradient(const float* params, const MlpTransposed& t, const float* q,
                       const float* targets, std::size_t m, double scale, float* grad);

 private:
  void forward(const float* params, const MlpTransposed& t, const float* x, std::size_t m);
  void input_gradient(const float* params, std::size_t m);

  const MlpLayout& L_;
  std::size_t cap_;
  std::vector<std::vector<float>> a_;  // activations a_0 = x, a_1..a_depth
  std::vector<std::vector<float>> s_;  // s_l = e_l * mask_l (l >= 1), with e_l = df/da_l
  std::vector<float> e0_;              // e_0 = grad f
  std::vector<float> f_;
  std::vector<float> ebar_, sbar_, abar_, zbar_, F_;
};

// g (n) += the m rows of x (m x n), added in row order (the per-chunk gradients' fixed-order sum).
void add_rows(const float* x, float* g, std::size_t m, std::size_t n);

// Adam's update (b1 0.9, b2 0.999, eps 1e-8; c1, c2 this step's bias corrections) of n parameters
// with moments m and v, at the CPU's vector width: the same bits on every kernel set.
void adam_update(float* params, const float* grad, double* m, double* v, std::size_t n, double lr,
                 double c1, double c2);

}  // namespace nglo::detail
