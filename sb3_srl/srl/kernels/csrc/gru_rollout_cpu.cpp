// The elementwise work of one step of the sequence actor's GRU rollout, forward and backward, fused into one pass
// over each batch row (CPU, float32, optional bfloat16 copies for the products). sb3_srl/srl/fused_rollout.py
// runs the loop over steps and the matrix products; the maths are those of GRURolloutFunction's docstring
// (sb3_srl/srl/rollout.py), and the tests check this path against the plain nn.GRUCell loop.
#include <ATen/Parallel.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <vector>

#include "kernels.h"

using namespace sb3_srl;

namespace {

// Rows per task: a row is a few thousand flops, so small chunks already amortise the thread pool
constexpr int64_t kGrainRows = 16;

// exp, tanh and sigmoid written without calls or branches so that the compiler vectorises the row loops
// (Cephes' single-precision polynomials, within a few float32 ulp of libm)
inline float exp_f32(float x) {
  x = std::min(std::max(x, -87.3f), 88.3f);
  // Round to nearest by adding and removing 1.5 * 2^23 (std::floor does not vectorise under GCC's default flags)
  const float n = (x * 1.44269504088896341f + 12582912.0f) - 12582912.0f;
  float r = x - n * 0.693359375f;
  r = r + n * 2.12194440e-4f;
  float p = 1.9875691500e-4f;
  p = p * r + 1.3981999507e-3f;
  p = p * r + 8.3334519073e-3f;
  p = p * r + 4.1665795894e-2f;
  p = p * r + 1.6666665459e-1f;
  p = p * r + 5.0000001201e-1f;
  p = p * r * r + r + 1.0f;
  return p * __builtin_bit_cast(float, static_cast<uint32_t>(static_cast<int32_t>(n) + 127) << 23);
}

inline float sigmoid_f32(float x) { return 1.0f / (1.0f + exp_f32(-x)); }

inline float tanh_f32(float x) {
  const float a = std::fabs(x);
  const float z = x * x;
  // Small |x|: the odd polynomial keeps the relative precision that 1 - 2 / (e^2x + 1) loses near zero
  float p = -5.70498872745e-3f;
  p = p * z + 2.06390887954e-2f;
  p = p * z - 5.37397155531e-2f;
  p = p * z + 1.33314422036e-1f;
  p = p * z - 3.33332819422e-1f;
  const float small = p * z * x + x;
  const float large = std::copysign(1.0f - 2.0f / (exp_f32(2.0f * a) + 1.0f), x);
  return a < 0.625f ? small : large;
}

template <typename Gate>
void forward_rows(const Gate* gates_h, const float* x, const float* weight_ih_t, const float* bias_rz, const float* bias_hn,
                  const float* bias_in, const float* h, const float* weight_heads, const float* bias_heads, const float* noise,
                  float* rz, float* n, float* hidden_n, float* h_new, uint16_t* h_new_bf16, float* heads, float* action,
                  int64_t batch, int64_t hidden, int64_t action_dim, float log_std_min, float log_std_max) {
  const int64_t gates = 3 * hidden;
  at::parallel_for(0, batch, kGrainRows, [&](int64_t begin, int64_t end) {
    std::vector<float> pre(gates);
    float* s = pre.data();
    for (int64_t b = begin; b < end; ++b) {
      const Gate* g = gates_h + b * gates;
      const float* xb = x + b * action_dim;
#pragma omp simd
      for (int64_t k = 0; k < 2 * hidden; ++k) {
        s[k] = load(g, k) + bias_rz[k];
      }
#pragma omp simd
      for (int64_t k = 0; k < hidden; ++k) {
        s[2 * hidden + k] = bias_in[k];
      }
      // The input side: the action is a few numbers, so this is a rank-action_dim update of the row
      for (int64_t a = 0; a < action_dim; ++a) {
        const float xa = xb[a];
        const float* w = weight_ih_t + a * gates;
#pragma omp simd
        for (int64_t k = 0; k < gates; ++k) {
          s[k] += xa * w[k];
        }
      }
      float* rzb = rz + b * 2 * hidden;
#pragma omp simd
      for (int64_t k = 0; k < 2 * hidden; ++k) {
        rzb[k] = sigmoid_f32(s[k]);
      }
      const float* hb = h + b * hidden;
      float* nb = n + b * hidden;
      float* hnb = hidden_n + b * hidden;
      float* hob = h_new + b * hidden;
#pragma omp simd
      for (int64_t k = 0; k < hidden; ++k) {
        const float hn = load(g, 2 * hidden + k) + bias_hn[k];
        const float cand = tanh_f32(s[2 * hidden + k] + rzb[k] * hn);
        hnb[k] = hn;
        nb[k] = cand;
        hob[k] = cand + rzb[hidden + k] * (hb[k] - cand);
      }
      if (h_new_bf16 != nullptr) {
        uint16_t* out = h_new_bf16 + b * hidden;
#pragma omp simd
        for (int64_t k = 0; k < hidden; ++k) {
          out[k] = float_to_bf16(hob[k]);
        }
      }
      float* head = heads + b * 2 * action_dim;
      for (int64_t o = 0; o < 2 * action_dim; ++o) {
        const float* w = weight_heads + o * hidden;
        float acc = 0.0f;
#pragma omp simd reduction(+ : acc)
        for (int64_t k = 0; k < hidden; ++k) {
          acc += w[k] * hob[k];
        }
        head[o] = acc + bias_heads[o];
      }
      for (int64_t a = 0; a < action_dim; ++a) {
        const float std = exp_f32(std::min(std::max(head[action_dim + a], log_std_min), log_std_max));
        action[b * action_dim + a] = tanh_f32(head[a] + std * noise[b * action_dim + a]);
      }
    }
  });
}

template <typename Gate>
void backward_rows(float* grad_h, float* grad_next_input, const float* grad_action_direct, const float* one_minus_a2,
                   const float* grad_raw_per_u, const float* grad_raw_direct, const float* weight_heads, const float* h,
                   const float* rz, const float* n, const float* hidden_n, const float* x, const float* weight_ih_t,
                   float* grad_heads, Gate* grad_gates, float* sums, int64_t batch, int64_t hidden, int64_t action_dim) {
  const int64_t gates = 3 * hidden;
  const int64_t chunks = (batch + kGrainRows - 1) / kGrainRows;
  // One chunk of rows per task, each adding into its own slice of ``sums``: the same sums in the same order
  // whatever the number of threads
  at::parallel_for(0, chunks, 1, [&](int64_t chunk_begin, int64_t chunk_end) {
    std::vector<float> scratch(5 * hidden);
    float* gt = scratch.data();
    float* gg = gt + hidden;
    for (int64_t c = chunk_begin; c < chunk_end; ++c) {
      float* sum = sums + c * (action_dim + 1) * 4 * hidden;
      for (int64_t b = c * kGrainRows; b < std::min(batch, (c + 1) * kGrainRows); ++b) {
        // d loss / d (mean | raw log-std) of this step: from a_j directly and through the next step's input
        float* gh = grad_heads + b * 2 * action_dim;
        for (int64_t a = 0; a < action_dim; ++a) {
          const int64_t i = b * action_dim + a;
          const float grad_u = (grad_next_input[i] + grad_action_direct[i]) * one_minus_a2[i];
          gh[a] = grad_u;
          gh[action_dim + a] = grad_u * grad_raw_per_u[i] - (grad_raw_direct != nullptr ? grad_raw_direct[i] : 0.0f);
        }
        float* ghb = grad_h + b * hidden;
#pragma omp simd
        for (int64_t k = 0; k < hidden; ++k) {
          gt[k] = ghb[k];
        }
        for (int64_t o = 0; o < 2 * action_dim; ++o) {
          const float go = gh[o];
          const float* w = weight_heads + o * hidden;
#pragma omp simd
          for (int64_t k = 0; k < hidden; ++k) {
            gt[k] += go * w[k];
          }
        }
        // The cell: h_new = n + z (h - n), n = tanh(x_n + r hidden_n); the gate gradients [r | z | hidden_n | n-pre]
        const float* hb = h + b * hidden;
        const float* rzb = rz + b * 2 * hidden;
        const float* nb = n + b * hidden;
        const float* hnb = hidden_n + b * hidden;
#pragma omp simd
        for (int64_t k = 0; k < hidden; ++k) {
          const float r = rzb[k], z = rzb[hidden + k], cand = nb[k];
          const float grad_n_pre = gt[k] * (1.0f - z) * (1.0f - cand * cand);
          gg[k] = grad_n_pre * hnb[k] * r * (1.0f - r);
          gg[hidden + k] = gt[k] * (hb[k] - cand) * z * (1.0f - z);
          gg[2 * hidden + k] = grad_n_pre * r;
          gg[3 * hidden + k] = grad_n_pre;
          // What passes straight to h_{j-1}; the caller adds the W_hh^T product of the gate gradients
          ghb[k] = gt[k] * z;
        }
        Gate* out = grad_gates + b * gates;
#pragma omp simd
        for (int64_t k = 0; k < gates; ++k) {
          store(out, k, gg[k]);
        }
        // The input weights' and the biases' gradients: the gate gradients times (a_{j-1} | 1), summed over rows
        const float* xb = x + b * action_dim;
        for (int64_t a = 0; a <= action_dim; ++a) {
          const float weight = a < action_dim ? xb[a] : 1.0f;
          float* row = sum + a * 4 * hidden;
#pragma omp simd
          for (int64_t k = 0; k < 4 * hidden; ++k) {
            row[k] += weight * gg[k];
          }
        }
        // Through the previous action, the GRU input of this step: r|z and the input-side candidate
        for (int64_t a = 0; a < action_dim; ++a) {
          const float* w = weight_ih_t + a * gates;
          float acc = 0.0f;
#pragma omp simd reduction(+ : acc)
          for (int64_t k = 0; k < 2 * hidden; ++k) {
            acc += gg[k] * w[k];
          }
#pragma omp simd reduction(+ : acc)
          for (int64_t k = 0; k < hidden; ++k) {
            acc += gg[3 * hidden + k] * w[2 * hidden + k];
          }
          grad_next_input[b * action_dim + a] = acc;
        }
      }
    }
  });
}

}  // namespace

void forward_step(const at::Tensor& gates_h, const at::Tensor& x, const at::Tensor& weight_ih_t, const at::Tensor& bias_rz,
                  const at::Tensor& bias_hn, const at::Tensor& bias_in, const at::Tensor& h, const at::Tensor& weight_heads,
                  const at::Tensor& bias_heads, const at::Tensor& noise, at::Tensor& rz, at::Tensor& n, at::Tensor& hidden_n,
                  at::Tensor& h_new, const std::optional<at::Tensor>& h_new_bf16, at::Tensor& heads, at::Tensor& action,
                  double log_std_min, double log_std_max) {
  const auto f32 = at::kFloat;
  TORCH_CHECK(gates_h.scalar_type() == f32 || gates_h.scalar_type() == at::kBFloat16, "gates_h must be float32 or bfloat16");
  TORCH_CHECK(gates_h.is_contiguous() && gates_h.device().is_cpu(), "gates_h must be a contiguous CPU tensor");
  for (const auto& [tensor, name] : {std::pair{x, "x"},
                                     {weight_ih_t, "weight_ih_t"},
                                     {bias_rz, "bias_rz"},
                                     {bias_hn, "bias_hn"},
                                     {bias_in, "bias_in"},
                                     {h, "h"},
                                     {weight_heads, "weight_heads"},
                                     {bias_heads, "bias_heads"},
                                     {noise, "noise"},
                                     {rz, "rz"},
                                     {n, "n"},
                                     {hidden_n, "hidden_n"},
                                     {h_new, "h_new"},
                                     {heads, "heads"},
                                     {action, "action"}}) {
    check(tensor, name, f32);
  }
  const int64_t batch = h.size(0), hidden = h.size(1), action_dim = x.size(1);
  TORCH_CHECK(gates_h.size(0) == batch && gates_h.size(1) == 3 * hidden, "gates_h must be (batch, 3 * hidden)");
  TORCH_CHECK(weight_ih_t.size(0) == action_dim && weight_ih_t.size(1) == 3 * hidden,
              "weight_ih_t must be (action_dim, 3 * hidden)");
  TORCH_CHECK(weight_heads.size(0) == 2 * action_dim && weight_heads.size(1) == hidden,
              "weight_heads must be (2 * action_dim, hidden)");
  uint16_t* out_bf16 = nullptr;
  if (h_new_bf16.has_value()) {
    check(*h_new_bf16, "h_new_bf16", at::kBFloat16);
    out_bf16 = reinterpret_cast<uint16_t*>(h_new_bf16->data_ptr<at::BFloat16>());
  }
  const auto common = [&](auto* gates) {
    forward_rows(gates, x.data_ptr<float>(), weight_ih_t.data_ptr<float>(), bias_rz.data_ptr<float>(),
                 bias_hn.data_ptr<float>(), bias_in.data_ptr<float>(), h.data_ptr<float>(), weight_heads.data_ptr<float>(),
                 bias_heads.data_ptr<float>(), noise.data_ptr<float>(), rz.data_ptr<float>(), n.data_ptr<float>(),
                 hidden_n.data_ptr<float>(), h_new.data_ptr<float>(), out_bf16, heads.data_ptr<float>(),
                 action.data_ptr<float>(), batch, hidden, action_dim, static_cast<float>(log_std_min),
                 static_cast<float>(log_std_max));
  };
  if (gates_h.scalar_type() == f32) {
    common(gates_h.data_ptr<float>());
  } else {
    // bfloat16 as its bits: the conversion is a shift, which vectorises where c10::BFloat16's operators may not
    common(reinterpret_cast<const uint16_t*>(gates_h.data_ptr<at::BFloat16>()));
  }
}

void backward_step(at::Tensor& grad_h, at::Tensor& grad_next_input, const at::Tensor& grad_action_direct,
                   const at::Tensor& one_minus_a2, const at::Tensor& grad_raw_per_u,
                   const std::optional<at::Tensor>& grad_raw_direct, const at::Tensor& weight_heads, const at::Tensor& h,
                   const at::Tensor& rz, const at::Tensor& n, const at::Tensor& hidden_n, const at::Tensor& x,
                   const at::Tensor& weight_ih_t, at::Tensor& grad_heads, at::Tensor& grad_gates, at::Tensor& sums) {
  const auto f32 = at::kFloat;
  for (const auto& [tensor, name] : {std::pair{grad_h, "grad_h"},
                                     {grad_next_input, "grad_next_input"},
                                     {grad_action_direct, "grad_action_direct"},
                                     {one_minus_a2, "one_minus_a2"},
                                     {grad_raw_per_u, "grad_raw_per_u"},
                                     {weight_heads, "weight_heads"},
                                     {h, "h"},
                                     {rz, "rz"},
                                     {n, "n"},
                                     {hidden_n, "hidden_n"},
                                     {x, "x"},
                                     {weight_ih_t, "weight_ih_t"},
                                     {grad_heads, "grad_heads"},
                                     {sums, "sums"}}) {
    check(tensor, name, f32);
  }
  TORCH_CHECK(grad_gates.scalar_type() == f32 || grad_gates.scalar_type() == at::kBFloat16,
              "grad_gates must be float32 or bfloat16");
  TORCH_CHECK(grad_gates.is_contiguous() && grad_gates.device().is_cpu(), "grad_gates must be a contiguous CPU tensor");
  const int64_t batch = h.size(0), hidden = h.size(1), action_dim = grad_next_input.size(1);
  const int64_t chunks = (batch + kGrainRows - 1) / kGrainRows;
  TORCH_CHECK(grad_gates.size(0) == batch && grad_gates.size(1) == 3 * hidden, "grad_gates must be (batch, 3 * hidden)");
  TORCH_CHECK(weight_ih_t.size(0) == action_dim && weight_ih_t.size(1) == 3 * hidden,
              "weight_ih_t must be (action_dim, 3 * hidden)");
  TORCH_CHECK(sums.numel() == chunks * (action_dim + 1) * 4 * hidden, "sums must hold (", chunks,
              ", action_dim + 1, 4 * hidden)");
  const float* raw_direct = nullptr;
  if (grad_raw_direct.has_value()) {
    check(*grad_raw_direct, "grad_raw_direct", f32);
    raw_direct = grad_raw_direct->data_ptr<float>();
  }
  const auto common = [&](auto* gates) {
    backward_rows(grad_h.data_ptr<float>(), grad_next_input.data_ptr<float>(), grad_action_direct.data_ptr<float>(),
                  one_minus_a2.data_ptr<float>(), grad_raw_per_u.data_ptr<float>(), raw_direct, weight_heads.data_ptr<float>(),
                  h.data_ptr<float>(), rz.data_ptr<float>(), n.data_ptr<float>(), hidden_n.data_ptr<float>(),
                  x.data_ptr<float>(), weight_ih_t.data_ptr<float>(), grad_heads.data_ptr<float>(), gates,
                  sums.data_ptr<float>(), batch, hidden, action_dim);
  };
  if (grad_gates.scalar_type() == f32) {
    common(grad_gates.data_ptr<float>());
  } else {
    common(reinterpret_cast<uint16_t*>(grad_gates.data_ptr<at::BFloat16>()));
  }
}
