// The elementwise passes of a frozen ReLU MLP critic evaluated on many rows, forward and input-gradient only
// (sb3_srl/srl/frozen_critic.py runs the matrix products between them): the bias and the ReLU in one pass, the
// output layer's dot product fused into the last of them, and backward the ReLU masks applied in place. Rows are
// float32 or bfloat16; biases and output weights float32.
#include <ATen/Parallel.h>

#include <cstdint>
#include <type_traits>

#include "kernels.h"

using namespace sb3_srl;

namespace {

// Rows per task: a row is a few hundred flops
constexpr int64_t kGrainRows = 64;

template <typename T>
void bias_relu_rows(T* z, const float* bias, int64_t rows, int64_t width) {
  at::parallel_for(0, rows, kGrainRows, [&](int64_t begin, int64_t end) {
    for (int64_t r = begin; r < end; ++r) {
      T* row = z + r * width;
#pragma omp simd
      for (int64_t k = 0; k < width; ++k) {
        const float value = load(row, k) + bias[k];
        store(row, k, value > 0.0f ? value : 0.0f);
      }
    }
  });
}

template <typename T>
void bias_relu_dot_rows(T* z, const float* bias, const float* weight_out, float bias_out, float* q, int64_t rows,
                        int64_t width) {
  at::parallel_for(0, rows, kGrainRows, [&](int64_t begin, int64_t end) {
    for (int64_t r = begin; r < end; ++r) {
      T* row = z + r * width;
      float acc = 0.0f;
#pragma omp simd reduction(+ : acc)
      for (int64_t k = 0; k < width; ++k) {
        const float value = load(row, k) + bias[k];
        const float relu = value > 0.0f ? value : 0.0f;
        store(row, k, relu);
        // The stored (rounded) activation, as the output layer's product would read it
        acc += rounded(row, relu) * weight_out[k];
      }
      q[r] = acc + bias_out;
    }
  });
}

template <typename T>
void relu_grad_outer_rows(const float* grad_q, const float* weight_out, const T* h, T* grad, int64_t rows, int64_t width) {
  at::parallel_for(0, rows, kGrainRows, [&](int64_t begin, int64_t end) {
    for (int64_t r = begin; r < end; ++r) {
      const T* hr = h + r * width;
      T* gr = grad + r * width;
      const float g = grad_q[r];
#pragma omp simd
      for (int64_t k = 0; k < width; ++k) {
        // Computed on both sides of the mask: a product only where h > 0 compiles to a branch, not a select
        const float value = g * weight_out[k];
        store(gr, k, load(hr, k) > 0.0f ? value : 0.0f);
      }
    }
  });
}

template <typename T>
void relu_grad_mask_rows(T* grad, const T* h, int64_t rows, int64_t width) {
  at::parallel_for(0, rows, kGrainRows, [&](int64_t begin, int64_t end) {
    for (int64_t r = begin; r < end; ++r) {
      const T* hr = h + r * width;
      T* gr = grad + r * width;
#pragma omp simd
      for (int64_t k = 0; k < width; ++k) {
        store(gr, k, load(hr, k) > 0.0f ? load(gr, k) : 0.0f);
      }
    }
  });
}

void check_rows(const at::Tensor& tensor, const char* name) {
  TORCH_CHECK(tensor.device().is_cpu() && tensor.is_contiguous() && tensor.dim() == 2, name,
              " must be a contiguous 2-d CPU tensor");
  TORCH_CHECK(tensor.scalar_type() == at::kFloat || tensor.scalar_type() == at::kBFloat16, name,
              " must be float32 or bfloat16, got ", tensor.scalar_type());
}

void check_vector(const at::Tensor& tensor, const char* name, int64_t size) {
  check(tensor, name, at::kFloat);
  TORCH_CHECK(tensor.dim() == 1 && tensor.size(0) == size, name, " must have shape (", size, ")");
}

// Calls `body` with the rows' data pointer as float* or as uint16_t* (bfloat16 bits)
template <typename Body>
void with_rows(const at::Tensor& rows, Body body) {
  if (rows.scalar_type() == at::kFloat) {
    body(rows.data_ptr<float>());
  } else {
    body(reinterpret_cast<uint16_t*>(rows.data_ptr<at::BFloat16>()));
  }
}

}  // namespace

void bias_relu(at::Tensor& z, const at::Tensor& bias) {
  check_rows(z, "z");
  check_vector(bias, "bias", z.size(1));
  with_rows(z, [&](auto* data) { bias_relu_rows(data, bias.data_ptr<float>(), z.size(0), z.size(1)); });
}

at::Tensor bias_relu_dot(at::Tensor& z, const at::Tensor& bias, const at::Tensor& weight_out, double bias_out) {
  check_rows(z, "z");
  check_vector(bias, "bias", z.size(1));
  check_vector(weight_out, "weight_out", z.size(1));
  at::Tensor q = at::empty({z.size(0)}, z.options().dtype(at::kFloat));
  with_rows(z, [&](auto* data) {
    bias_relu_dot_rows(data, bias.data_ptr<float>(), weight_out.data_ptr<float>(), static_cast<float>(bias_out),
                       q.data_ptr<float>(), z.size(0), z.size(1));
  });
  return q;
}

at::Tensor relu_grad_outer(const at::Tensor& grad_q, const at::Tensor& weight_out, const at::Tensor& h) {
  check_rows(h, "h");
  check_vector(grad_q, "grad_q", h.size(0));
  check_vector(weight_out, "weight_out", h.size(1));
  at::Tensor grad = at::empty_like(h);
  with_rows(h, [&](auto* data) {
    using T = std::remove_pointer_t<decltype(data)>;
    relu_grad_outer_rows(grad_q.data_ptr<float>(), weight_out.data_ptr<float>(), static_cast<const T*>(data),
                         reinterpret_cast<T*>(grad.data_ptr()), h.size(0), h.size(1));
  });
  return grad;
}

void relu_grad_mask(at::Tensor& grad, const at::Tensor& h) {
  check_rows(grad, "grad");
  check_rows(h, "h");
  TORCH_CHECK(grad.sizes() == h.sizes() && grad.scalar_type() == h.scalar_type(),
              "grad and h must have the same shape and dtype");
  with_rows(grad, [&](auto* data) {
    using T = std::remove_pointer_t<decltype(data)>;
    relu_grad_mask_rows(data, reinterpret_cast<const T*>(h.data_ptr()), grad.size(0), grad.size(1));
  });
}
