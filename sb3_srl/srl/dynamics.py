"""The learned dynamics model, its trainer (owned by SRL) and a model-learning callback to fit one next to SAC."""

import functools
import io
import pathlib
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.preprocessing import get_action_dim, get_flattened_obs_dim
from stable_baselines3.common.torch_layers import create_mlp
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from stable_baselines3.common.utils import get_device, polyak_update
from stable_baselines3.common.vec_env import VecNormalize
from torch import nn
from torch.nn import functional as F

from sb3_srl.common.precision import matmul_precision
from sb3_srl.common.utils import check_layer_sizes, check_positive_int
from sb3_srl.srl.checks import MEMORY_EFFICIENT_BUFFER


def check_dynamics_args(net_arch: Sequence[int], learning_rate: float, tau: float) -> tuple[int, ...]:
    """
    :param net_arch: Hidden layer sizes of the model
    :param learning_rate: Its Adam learning rate
    :param tau: Soft-update coefficient of its target
    :return: ``net_arch`` as a tuple, after checking every argument
    :raises ValueError: naming the argument, what it got and what it takes
    """
    try:
        sizes = check_layer_sizes("net_arch", net_arch)
    except ValueError:
        raise ValueError(
            f"The dynamics model's hidden layer sizes must be integers >= 1, got {net_arch!r} "
            "(e.g. `dynamics_net_arch=(400, 300)`; an empty tuple gives a linear model)."
        ) from None
    if not 0.0 < tau <= 1.0:
        raise ValueError(f"The dynamics model's `tau` must be in (0, 1], got {tau}.")
    if learning_rate <= 0:
        raise ValueError(f"The dynamics model's `learning_rate` must be > 0, got {learning_rate}.")
    return tuple(int(n) for n in sizes)


class DynamicsModel(nn.Module):
    """
    Deterministic MLP dynamics model: (s, a) -> s' (the absolute next state, not a delta).

    Actions are the scaled actions in [-1, 1] that SB3 stores in its replay buffer, the same
    units the sequence actor's GRU is fed.

    :param observation_space: Observation space (a flat Box)
    :param action_space: Action space (a Box)
    :param net_arch: Hidden layer sizes (the authors' code uses 400-300)
    :param activation_fn: Activation function between hidden layers
    """

    def __init__(
        self,
        observation_space: spaces.Box,
        action_space: spaces.Box,
        net_arch: Sequence[int] = (400, 300),
        activation_fn: type[nn.Module] = nn.ReLU,
    ):
        super().__init__()
        self.obs_shape = observation_space.shape
        obs_dim = get_flattened_obs_dim(observation_space)
        self.net = nn.Sequential(*create_mlp(obs_dim + get_action_dim(action_space), obs_dim, list(net_arch), activation_fn))

    def forward(self, obs: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """
        :param obs: states, shape (batch, *obs_shape)
        :param actions: scaled actions, shape (batch, action_dim)
        :return: predicted next states, shape (batch, *obs_shape)
        """
        out = self.net(th.cat([obs.flatten(1).float(), actions.flatten(1).float()], dim=1))
        return out.view(-1, *self.obs_shape)

    def rollout(self, obs: th.Tensor, actions: th.Tensor, dtype: th.dtype = th.float32) -> list[th.Tensor]:
        """
        The states an open-loop action sequence leads to, each predicted from the one before.

        The linear layers run in ``dtype`` with their weights cast once for the whole sequence: what autocast
        computes at each step, without recasting the weights (autocast caches casts only of weights that require
        gradients, and a target model's do not).

        :param obs: the first states, shape (batch, *obs_shape)
        :param actions: scaled actions, shape (batch, n, action_dim)
        :param dtype: the dtype of the products (``th.bfloat16`` for SRL's ``precision="bf16"``)
        :return: the n predicted states s~_1 .. s~_n, float32, each of shape (batch, *obs_shape)
        """
        layers: list[Callable[[th.Tensor], th.Tensor]]
        if dtype == th.float32:
            layers = list(self.net)
        else:
            # Casts that keep the graph: with backprop_through_model the states carry the actions' gradient
            layers = [
                functools.partial(F.linear, weight=layer.weight.to(dtype), bias=layer.bias.to(dtype))
                if isinstance(layer, nn.Linear)
                else layer
                for layer in self.net
            ]
        states, state = [], obs.flatten(1).float()
        for j in range(actions.shape[1]):
            x = th.cat([state, actions[:, j].flatten(1).float()], dim=1).to(dtype)
            for layer in layers:
                x = layer(x)
            state = x.float()
            states.append(state.view(-1, *self.obs_shape))
        return states


class TerminationModel(nn.Module):
    """
    MLP classifier of terminations: s' -> logit of P(the episode terminated on arriving at s'). Trained on the
    replay buffer's ``dones``, which SB3 clears for time-limit truncations, so it learns terminations only.

    :param observation_space: Observation space (a flat Box)
    :param net_arch: Hidden layer sizes
    :param activation_fn: Activation function between hidden layers
    """

    def __init__(
        self, observation_space: spaces.Box, net_arch: Sequence[int] = (400, 300), activation_fn: type[nn.Module] = nn.ReLU
    ):
        super().__init__()
        self.net = nn.Sequential(*create_mlp(get_flattened_obs_dim(observation_space), 1, list(net_arch), activation_fn))

    def forward(self, obs: th.Tensor) -> th.Tensor:
        """
        :param obs: states, shape (batch, *obs_shape)
        :return: termination logits, shape (batch,)
        """
        return self.net(obs.flatten(1).float()).squeeze(1)


class DynamicsModelTrainer:
    """
    A :class:`DynamicsModel`, its EMA target (the one SRL's actor is trained through) and its optimizer,
    fitted by MSE on real transitions; optionally a :class:`TerminationModel` beside it, fitted by binary
    cross-entropy on the same minibatches. SRL owns one and calls :meth:`train_step` from its gradient step.

    :param observation_space: Observation space (a flat Box)
    :param action_space: Action space (a Box)
    :param net_arch: Hidden layer sizes of the model
    :param learning_rate: Adam learning rate of the model
    :param tau: Soft-update coefficient of the target model
    :param device: Torch device
    :param termination: Also learn a :class:`TerminationModel` (same hidden layers and learning rate)
    :param precision: ``"fp32"``, or ``"bf16"``: the models' products in bfloat16 (fp32 weights, losses and optimizer)

    Both are fitted with PyTorch's fused Adam (``fused=True``: the same update in one pass over each tensor).
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        net_arch: Sequence[int] = (400, 300),
        learning_rate: float = 3e-4,
        tau: float = 0.005,
        device: th.device | str = "auto",
        termination: bool = False,
        precision: str = "fp32",
    ):
        if not isinstance(observation_space, spaces.Box) or not isinstance(action_space, spaces.Box):
            raise TypeError(
                "The dynamics model needs Box observation and action spaces, "
                f"got {type(observation_space).__name__} and {type(action_space).__name__}."
            )
        self.net_arch = check_dynamics_args(net_arch, learning_rate, tau)
        self.learning_rate = learning_rate
        self.tau = tau
        device = get_device(device)
        self.dynamics = DynamicsModel(observation_space, action_space, self.net_arch).to(device)
        self.dynamics_target = DynamicsModel(observation_space, action_space, self.net_arch).to(device)
        self.dynamics_target.load_state_dict(self.dynamics.state_dict())
        self.dynamics_target.requires_grad_(False)
        self.optimizer = th.optim.Adam(self.dynamics.parameters(), lr=learning_rate, fused=True)
        self.termination: TerminationModel | None = None
        self.termination_optimizer: th.optim.Optimizer | None = None
        if termination:
            self.termination = TerminationModel(observation_space, self.net_arch).to(device)
            self.termination_optimizer = th.optim.Adam(self.termination.parameters(), lr=learning_rate, fused=True)
        self.device = device
        self.precision = precision

    def saved_members(self) -> list[str]:
        """:return: The networks and optimizers a saved model keeps, by attribute name (the rest is rebuilt)"""
        members = ["dynamics", "dynamics_target", "optimizer"]
        if self.termination is not None:
            members += ["termination", "termination_optimizer"]
        return members

    def train_step(self, replay_data: ReplayBufferSamples) -> th.Tensor:
        """
        One MSE step on real transitions, then the EMA update of the target model; with a termination model,
        one cross-entropy step of it on the same transitions (next states and terminations).

        :param replay_data: A minibatch of the replay buffer
        :return: The model loss (detached)
        """
        with matmul_precision(self.precision, self.device):
            predicted = self.dynamics(replay_data.observations, replay_data.actions)
        loss = F.mse_loss(predicted.float(), replay_data.next_observations.float())
        self.optimizer.zero_grad()
        loss.backward()
        self.optimizer.step()
        polyak_update(self.dynamics.parameters(), self.dynamics_target.parameters(), self.tau)
        self.termination_step(replay_data.next_observations, replay_data.dones)
        return loss.detach()

    def update(
        self, replay_buffer: ReplayBuffer, replay_data: ReplayBufferSamples, env: VecNormalize | None = None
    ) -> th.Tensor:
        """
        SRL's model step of one gradient step: here :meth:`train_step` on ``replay_data`` (a latent model draws
        windows from the buffer instead).

        :param replay_buffer: The replay buffer
        :param replay_data: The minibatch the actor is trained on
        :param env: VecNormalize of the observations
        :return: The model loss (detached)
        """
        return self.train_step(replay_data)

    def termination_step(self, next_states: th.Tensor, dones: th.Tensor) -> None:
        """
        One cross-entropy step of the termination model, if there is one.

        :param next_states: The states the transitions arrived at, shape (batch, *state_shape)
        :param dones: Their terminations (SB3's ``dones``, time-limit truncations excluded), shape (batch, 1)
        """
        if self.termination is None or self.termination_optimizer is None:
            return
        with matmul_precision(self.precision, self.device):
            logits = self.termination(next_states)
        termination_loss = F.binary_cross_entropy_with_logits(logits.float(), dones.flatten().float())
        self.termination_optimizer.zero_grad()
        termination_loss.backward()
        self.termination_optimizer.step()

    def survival(self, states: th.Tensor) -> th.Tensor:
        """
        :param states: A sequence of states s~_0 (real) .. s~_{n-1}, shape (batch, n, *obs_shape)
        :return: P(the episode is still running at s~_j), shape (batch, n): 1 at j = 0, then the product of
            ``1 - P(terminated at s~_i)`` over i = 1..j (no gradient); all ones without a termination model
        """
        batch, n = states.shape[:2]
        if self.termination is None:
            return states.new_ones(batch, n)
        with th.no_grad(), matmul_precision(self.precision, self.device):
            logits = self.termination(states[:, 1:].flatten(0, 1)).float().view(batch, n - 1)
        alive = th.sigmoid(-logits).cumprod(dim=1)
        return th.cat([alive.new_ones(batch, 1), alive], dim=1)

    @th.no_grad()
    def predict(self, obs: np.ndarray, actions: np.ndarray, target: bool = True) -> np.ndarray:
        """
        Predict next states with the (target) model.

        :param obs: states, shape (batch, *obs_shape)
        :param actions: scaled actions in [-1, 1], shape (batch, action_dim)
        :param target: use the EMA target model (the one SRL's actor is trained through)
        :return: predicted next states
        """
        net = self.dynamics_target if target else self.dynamics
        device = next(net.parameters()).device
        return net(th.as_tensor(obs, device=device), th.as_tensor(actions, device=device)).cpu().numpy()

    def state_dict(self) -> dict[str, Any]:
        """:return: Weights of the model, its target and the optimizer (and of the termination model), plus the settings."""
        data = {
            "net_arch": self.net_arch,
            "learning_rate": self.learning_rate,
            "tau": self.tau,
            "dynamics": self.dynamics.state_dict(),
            "dynamics_target": self.dynamics_target.state_dict(),
            "optimizer": self.optimizer.state_dict(),
        }
        if self.termination is not None and self.termination_optimizer is not None:
            data["termination"] = self.termination.state_dict()
            data["termination_optimizer"] = self.termination_optimizer.state_dict()
        return data

    def load_state_dict(self, data: dict[str, Any]) -> None:
        """
        :param data: What :meth:`state_dict` returned, for a model of the same spaces and layers
        """
        if tuple(data["net_arch"]) != self.net_arch:
            raise ValueError(f"The saved model has hidden layers {tuple(data['net_arch'])}, this one {self.net_arch}.")
        if ("termination" in data) != (self.termination is not None):
            raise ValueError(
                f"The saved trainer {'has a' if 'termination' in data else 'has no'} termination model, this one "
                f"{'has one' if self.termination is not None else 'has none'}: build it with the same `termination`."
            )
        if self.termination is not None and self.termination_optimizer is not None:
            self.termination.load_state_dict(data["termination"])
            self.termination_optimizer.load_state_dict(data["termination_optimizer"])
        self.dynamics.load_state_dict(data["dynamics"])
        self.dynamics_target.load_state_dict(data["dynamics_target"])
        self.optimizer.load_state_dict(data["optimizer"])


class DynamicsModelLearner(BaseCallback):
    """
    The model-learning callback: fits a dynamics model next to any off-policy algorithm with a replay buffer,
    e.g. SB3 SAC: ``SAC("MlpPolicy", env).learn(10_000, callback=DynamicsModelLearner())``. It does as many
    model updates as the algorithm does gradient steps, right before them, on minibatches of its own.
    (SRL trains its model itself, see :class:`DynamicsModelTrainer`; it needs no callback.)

    :param net_arch: Hidden layer sizes of the model
    :param learning_rate: Adam learning rate of the model
    :param tau: Soft update coefficient of the target model
    :param batch_size: Minibatch size (default: the algorithm's ``batch_size``)
    :param verbose: Verbosity level
    """

    trainer: DynamicsModelTrainer | None

    def __init__(
        self,
        net_arch: Sequence[int] = (400, 300),
        learning_rate: float = 3e-4,
        tau: float = 0.005,
        batch_size: int | None = None,
        verbose: int = 0,
    ):
        super().__init__(verbose)
        self.net_arch = check_dynamics_args(net_arch, learning_rate, tau)
        self.learning_rate = learning_rate
        self.tau = tau
        self.batch_size = (
            None if batch_size is None else check_positive_int("batch_size", batch_size, "or None for the algorithm's")
        )
        self.trainer = None
        self._rollout_steps = 0
        # The observation and action shapes the model is built for
        self._spaces: tuple[Any, Any] = (None, None)

    @property
    def dynamics(self) -> DynamicsModel | None:
        """The model (None before the first ``learn()``)."""
        return None if self.trainer is None else self.trainer.dynamics

    @property
    def dynamics_target(self) -> DynamicsModel | None:
        """Its EMA target (None before the first ``learn()``)."""
        return None if self.trainer is None else self.trainer.dynamics_target

    def _init_callback(self) -> None:
        if not isinstance(self.model, OffPolicyAlgorithm):
            # Before training, not at the end of the first rollout
            raise TypeError(
                "DynamicsModelLearner fits its model on an off-policy algorithm's replay buffer (SAC, TD3, DDPG, TQC, ...); "
                f"{type(self.model).__name__} has none."
            )
        if getattr(self.model.replay_buffer, "optimize_memory_usage", False):
            raise ValueError(
                f"DynamicsModelLearner cannot fit a model on a buffer with optimize_memory_usage=True: "
                f"{MEMORY_EFFICIENT_BUFFER} Use the standard buffer (the default)."
            )
        spaces_now = (self.model.observation_space.shape, self.model.action_space.shape)
        if self.trainer is not None and self._spaces != spaces_now:
            raise ValueError(
                f"This DynamicsModelLearner's model takes observations of shape {self._spaces[0]} and actions of shape "
                f"{self._spaces[1]}; this {type(self.model).__name__} has {spaces_now[0]} and {spaces_now[1]}. Give each "
                "model (of another env) a DynamicsModelLearner of its own."
            )
        if self.trainer is None:
            self.trainer = DynamicsModelTrainer(
                self.model.observation_space,
                self.model.action_space,
                self.net_arch,
                self.learning_rate,
                self.tau,
                self.model.device,
            )
            self._spaces = spaces_now

    def _on_step(self) -> bool:
        self._rollout_steps += self.model.n_envs
        return True

    def _on_rollout_end(self) -> None:
        # The algorithm trains right after this: as many model updates, so that the model follows its schedule
        model = self.model
        assert isinstance(model, OffPolicyAlgorithm)
        rollout_steps, self._rollout_steps = self._rollout_steps, 0
        if self.trainer is None or model.replay_buffer is None or model.num_timesteps <= model.learning_starts:
            return
        steps = model.gradient_steps if model.gradient_steps >= 0 else rollout_steps
        batch_size = self.batch_size or model.batch_size
        losses = [
            self.trainer.train_step(model.replay_buffer.sample(batch_size, env=model.get_vec_normalize_env()))
            for _ in range(steps)
        ]
        if losses:
            self.logger.record("train/dynamics_loss", th.stack(losses).mean().item())

    def predict(self, obs: np.ndarray, actions: np.ndarray, target: bool = True) -> np.ndarray:
        """
        Predict next states with the (target) model: see :meth:`DynamicsModelTrainer.predict`.

        :param obs: states, shape (batch, *obs_shape)
        :param actions: scaled actions in [-1, 1], shape (batch, action_dim)
        :param target: use the EMA target model
        :return: predicted next states
        """
        assert self.trainer is not None, "the model is built at the first learn()"
        return self.trainer.predict(obs, actions, target)

    def save(self, path: str | pathlib.Path | io.BufferedIOBase) -> None:
        """
        Save the model, its target and optimizer.

        :param path: File to write
        """
        assert self.trainer is not None, "nothing to save before the first learn()"
        th.save(self.trainer.state_dict(), path)  # type: ignore[arg-type]

    def load(
        self,
        path: str | pathlib.Path | io.BufferedIOBase,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        device: th.device | str = "auto",
    ) -> None:
        """
        Load what :meth:`save` wrote.

        :param path: File to read
        :param observation_space: Observation space the model was trained on
        :param action_space: Action space the model was trained on
        :param device: Where to put the model
        """
        data = th.load(path, map_location=get_device(device), weights_only=False)  # type: ignore[arg-type]
        self.net_arch, self.learning_rate, self.tau = tuple(data["net_arch"]), data["learning_rate"], data["tau"]
        self.trainer = DynamicsModelTrainer(
            observation_space, action_space, self.net_arch, self.learning_rate, self.tau, device, "termination" in data
        )
        self.trainer.load_state_dict(data)
        self._spaces = (observation_space.shape, action_space.shape)
