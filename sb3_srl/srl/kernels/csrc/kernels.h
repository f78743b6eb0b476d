// What the extension's sources share: bfloat16 loads and stores, the argument check, the functions it exports.
#pragma once

#include <torch/extension.h>

#include <cstdint>
#include <optional>

namespace sb3_srl {

// __builtin_bit_cast (GCC >= 11, clang >= 9) rather than memcpy, which keeps the loops from vectorising
inline float bf16_to_float(uint16_t value) { return __builtin_bit_cast(float, static_cast<uint32_t>(value) << 16); }

inline float load(const float* values, int64_t i) { return values[i]; }
inline float load(const uint16_t* values, int64_t i) { return bf16_to_float(values[i]); }

// Round to nearest even, as PyTorch's float -> bfloat16 conversion (NaN stays NaN)
inline uint16_t float_to_bf16(float value) {
  const uint32_t bits = __builtin_bit_cast(uint32_t, value);
  const uint32_t rounded = (bits + 0x7FFFu + ((bits >> 16) & 1u)) >> 16;
  return value != value ? static_cast<uint16_t>(0x7FC0) : static_cast<uint16_t>(rounded);
}

// The row loops over hidden units carry `omp simd`: they read and write more arrays than GCC checks for overlap
// at run time, so it would not vectorise them otherwise (none overlap)

inline void store(float* values, int64_t i, float value) { values[i] = value; }
inline void store(uint16_t* values, int64_t i, float value) { values[i] = float_to_bf16(value); }

// The value `store` would write, as a float
inline float rounded(const float*, float value) { return value; }
inline float rounded(const uint16_t*, float value) { return bf16_to_float(float_to_bf16(value)); }

// Raises unless `tensor` is a contiguous CPU tensor of `dtype`
inline void check(const at::Tensor& tensor, const char* name, at::ScalarType dtype) {
  TORCH_CHECK(tensor.device().is_cpu(), name, " must be on the CPU");
  TORCH_CHECK(tensor.scalar_type() == dtype, name, " must be ", c10::toString(dtype), ", got ", tensor.scalar_type());
  TORCH_CHECK(tensor.is_contiguous(), name, " must be contiguous");
}

}  // namespace sb3_srl

// gru_rollout_cpu.cpp
void forward_step(const at::Tensor& gates_h, const at::Tensor& x, const at::Tensor& weight_ih_t, const at::Tensor& bias_rz,
                  const at::Tensor& bias_hn, const at::Tensor& bias_in, const at::Tensor& h, const at::Tensor& weight_heads,
                  const at::Tensor& bias_heads, const at::Tensor& noise, at::Tensor& rz, at::Tensor& n, at::Tensor& hidden_n,
                  at::Tensor& h_new, const std::optional<at::Tensor>& h_new_bf16, at::Tensor& heads, at::Tensor& action,
                  double log_std_min, double log_std_max);
void backward_step(at::Tensor& grad_h, at::Tensor& grad_next_input, const at::Tensor& grad_action_direct,
                   const at::Tensor& one_minus_a2, const at::Tensor& grad_raw_per_u,
                   const std::optional<at::Tensor>& grad_raw_direct, const at::Tensor& weight_heads, const at::Tensor& h,
                   const at::Tensor& rz, const at::Tensor& n, const at::Tensor& hidden_n, const at::Tensor& x,
                   const at::Tensor& weight_ih_t, at::Tensor& grad_heads, at::Tensor& grad_gates, at::Tensor& sums);

// frozen_mlp_cpu.cpp
void bias_relu(at::Tensor& z, const at::Tensor& bias);
at::Tensor bias_relu_dot(at::Tensor& z, const at::Tensor& bias, const at::Tensor& weight_out, double bias_out);
at::Tensor relu_grad_outer(const at::Tensor& grad_q, const at::Tensor& weight_out, const at::Tensor& h);
void relu_grad_mask(at::Tensor& grad, const at::Tensor& h);
