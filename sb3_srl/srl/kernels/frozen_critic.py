"""
The twin critic evaluated on the actor update's J x batch (state, action) pairs with its weights frozen, through
the extension's fused CPU passes: only dQ/d(input) is computed, the bias and ReLU of each layer run in one pass
over the rows, and the output layer's product is fused into the last one.
"""

import torch as th
from stable_baselines3.common.policies import ContinuousCritic
from stable_baselines3.common.torch_layers import FlattenExtractor
from torch import nn

from sb3_srl.srl.kernels.build import load_kernels

# One critic's layers as the passes take them: (weight in the products' dtype, bias as float32) per hidden layer,
# then the output layer's weight row and bias as float32
CriticLayers = tuple[list[tuple[th.Tensor, th.Tensor]], tuple[th.Tensor, float]]


def fusable_critic(critic: ContinuousCritic) -> bool:
    """
    :param critic: SB3's twin critic
    :return: Whether :func:`frozen_critic_q` can evaluate it: flat observations (``FlattenExtractor``), every
        Q-network ``Linear`` -> ``ReLU`` (one or more times) -> ``Linear`` to one output, on the CPU
    """
    if not isinstance(critic.features_extractor, FlattenExtractor):
        return False
    for q_net in critic.q_networks:
        layers = list(q_net)  # type: ignore[call-overload]
        hidden, last = layers[:-1], layers[-1]
        if len(hidden) < 2 or len(hidden) % 2 or not isinstance(last, nn.Linear) or last.out_features != 1:
            return False
        if not all(isinstance(linear, nn.Linear) and type(relu) is nn.ReLU for linear, relu in zip(hidden[::2], hidden[1::2])):
            return False
    return all(param.device.type == "cpu" for param in critic.parameters())


def _layers(critic: ContinuousCritic, dtype: th.dtype) -> list[CriticLayers]:
    nets = []
    for q_net in critic.q_networks:
        linears = [layer for layer in q_net if isinstance(layer, nn.Linear)]  # type: ignore[attr-defined]
        # Weights and biases rounded to the products' dtype, as autocast would feed them; the biases are added in float32
        hidden = [(linear.weight.detach().to(dtype), linear.bias.detach().to(dtype).float()) for linear in linears[:-1]]
        out = linears[-1]
        nets.append((hidden, (out.weight.detach().to(dtype).float().view(-1), float(out.bias.detach().to(dtype)))))
    return nets


class FrozenCriticFunction(th.autograd.Function):
    """
    Q_k(x) of every critic k of a ReLU MLP twin critic, for input rows x = (s, a), with the gradient with respect
    to x only (the weights are constants). Forward per hidden layer: ``z = x @ W.T`` (a product in ``dtype``),
    then ``relu(z + b)`` in place, the output layer's ``h @ w + b`` in the same pass as the last ReLU; backward:
    ``g * w`` masked by the last layer's ReLU, then per layer down a product with ``W`` and the mask of the layer
    below, and last a product with the first layer's weight. The activations are kept in ``dtype``.
    """

    @staticmethod
    def forward(  # type: ignore[override]
        ctx: th.autograd.function.FunctionCtx, inputs: th.Tensor, nets: list[CriticLayers], dtype: th.dtype
    ) -> th.Tensor:
        kernels = load_kernels()
        x = inputs.to(dtype).contiguous()
        q_values, activations = [], []
        for hidden, (weight_out, bias_out) in nets:
            h, acts = x, []
            for i, (weight, bias) in enumerate(hidden):
                z = th.mm(h, weight.t())
                if i < len(hidden) - 1:
                    kernels.bias_relu(z, bias)
                else:
                    q_values.append(kernels.bias_relu_dot(z, bias, weight_out, bias_out))
                acts.append(z)
                h = z
            activations.append(acts)
        ctx.nets = nets  # type: ignore[attr-defined]
        ctx.save_for_backward(*[act for acts in activations for act in acts])
        ctx.input_dtype = inputs.dtype  # type: ignore[attr-defined]
        return th.stack(q_values, dim=1)

    @staticmethod
    def backward(ctx: th.autograd.function.FunctionCtx, grad_q: th.Tensor) -> tuple[th.Tensor, None, None]:  # type: ignore[override]
        kernels = load_kernels()
        nets = ctx.nets  # type: ignore[attr-defined]
        saved = list(ctx.saved_tensors)  # type: ignore[attr-defined]
        grad_inputs = None
        for k, (hidden, (weight_out, _)) in enumerate(nets):
            acts, saved = saved[: len(hidden)], saved[len(hidden) :]
            grad = kernels.relu_grad_outer(grad_q[:, k].float().contiguous(), weight_out, acts[-1])
            for i in range(len(hidden) - 1, 0, -1):
                grad = th.mm(grad, hidden[i][0])
                kernels.relu_grad_mask(grad, acts[i - 1])
            grad_k = th.mm(grad, hidden[0][0]).float()
            grad_inputs = grad_k if grad_inputs is None else grad_inputs.add_(grad_k)
        assert grad_inputs is not None
        return grad_inputs.to(ctx.input_dtype), None, None  # type: ignore[attr-defined]


def frozen_critic_q(critic: ContinuousCritic, observations: th.Tensor, actions: th.Tensor, dtype: th.dtype) -> th.Tensor:
    """
    :param critic: SB3's twin critic, for which :func:`fusable_critic` holds
    :param observations: flat states, shape (n, obs_dim), float32
    :param actions: scaled actions, shape (n, action_dim), float32
    :param dtype: the products' dtype (``th.bfloat16`` for SRL's ``precision="bf16"``)
    :return: Q-values of every critic, shape (n, n_critics), float32, differentiable with respect to the observations
        and the actions only (the critic's weights are constants here, whatever their ``requires_grad``)
    :raises ValueError: for a critic the passes would compute wrongly (see :func:`fusable_critic`)
    """
    if not fusable_critic(critic):
        raise ValueError(
            "frozen_critic_q takes a CPU critic of ReLU MLPs on flat observations; evaluate any other critic with "
            "critic(observations, actions)."
        )
    inputs = th.cat([observations.flatten(1).float(), actions.float()], dim=1)
    return FrozenCriticFunction.apply(inputs, _layers(critic, dtype), dtype)  # type: ignore[no-untyped-call]
