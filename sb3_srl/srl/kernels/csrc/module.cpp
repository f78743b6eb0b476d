// The extension's Python module: the GRU rollout steps and the frozen critic's passes (kernels.h)
#include "kernels.h"

PYBIND11_MODULE(TORCH_EXTENSION_NAME, m) {
  m.def("forward_step", &forward_step, "One rollout step's gates, new hidden state, heads and action, fused");
  m.def("backward_step", &backward_step, "One rollout step's head and gate gradients, fused");
  m.def("bias_relu", &bias_relu, "z = relu(z + bias), in place");
  m.def("bias_relu_dot", &bias_relu_dot, "z = relu(z + bias) in place; returns z @ weight_out + bias_out");
  m.def("relu_grad_outer", &relu_grad_outer, "grad_q[:, None] * weight_out where h > 0, else 0");
  m.def("relu_grad_mask", &relu_grad_mask, "grad = 0 where h <= 0, in place");
}
