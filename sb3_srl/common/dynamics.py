"""The learned dynamics model and the callback that fits it ("model-learning callback")."""

import io
import pathlib
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.preprocessing import get_action_dim, get_flattened_obs_dim
from stable_baselines3.common.torch_layers import create_mlp
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from stable_baselines3.common.utils import get_device, polyak_update
from torch import nn
from torch.nn import functional as F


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
        out = self.net(th.cat([obs.flatten(1).float(), actions.float()], dim=1))
        return out.view(-1, *self.obs_shape)


class DynamicsModelLearner(BaseCallback):
    """
    The model-learning callback: fits a :class:`DynamicsModel` by MSE on the algorithm's replay buffer
    and keeps an EMA target copy of it.

    SRL installs one for itself and calls :meth:`train_step` from its gradient step, so that the model
    sees the same minibatch as the actor. On its own it works with any off-policy algorithm that has a
    replay buffer, e.g. next to SB3 SAC: ``SAC("MlpPolicy", env).learn(10_000, callback=DynamicsModelLearner())``.
    It then does as many model updates as the algorithm does gradient steps, right before them.

    :param net_arch: Hidden layer sizes of the model
    :param learning_rate: Adam learning rate of the model
    :param tau: Soft update coefficient of the target model
    :param batch_size: Minibatch size when it samples by itself (default: the algorithm's ``batch_size``)
    :param verbose: Verbosity level
    """

    dynamics: DynamicsModel | None
    dynamics_target: DynamicsModel | None
    optimizer: th.optim.Optimizer | None

    def __init__(
        self,
        net_arch: Sequence[int] = (400, 300),
        learning_rate: float = 3e-4,
        tau: float = 0.005,
        batch_size: int | None = None,
        verbose: int = 0,
    ):
        super().__init__(verbose)
        if not 0.0 < tau <= 1.0:
            raise ValueError(f"The dynamics model's `tau` must be in (0, 1], got {tau}.")
        if learning_rate <= 0:
            raise ValueError(f"The dynamics model's `learning_rate` must be > 0, got {learning_rate}.")
        self.net_arch = tuple(net_arch)
        self.learning_rate = learning_rate
        self.tau = tau
        self.batch_size = batch_size
        self.dynamics = None
        self.dynamics_target = None
        self.optimizer = None
        # True when an algorithm drives the updates through train_step() (SRL does)
        self.driven_by_algorithm = False
        self._losses: list[th.Tensor] = []
        self._rollout_steps = 0

    def build(self, observation_space: spaces.Space, action_space: spaces.Space, device: th.device | str = "auto") -> None:
        """
        Create the model, its target and the optimizer (done for you on the first ``learn()``).

        :param observation_space: Observation space of the env (a flat Box)
        :param action_space: Action space of the env (a Box)
        :param device: Torch device
        """
        if not isinstance(observation_space, spaces.Box) or not isinstance(action_space, spaces.Box):
            raise TypeError(
                "DynamicsModelLearner needs Box observation and action spaces, "
                f"got {type(observation_space).__name__} and {type(action_space).__name__}."
            )
        device = get_device(device)
        self.dynamics = DynamicsModel(observation_space, action_space, self.net_arch).to(device)
        self.dynamics_target = DynamicsModel(observation_space, action_space, self.net_arch).to(device)
        self.dynamics_target.load_state_dict(self.dynamics.state_dict())
        self.dynamics_target.requires_grad_(False)
        self.optimizer = th.optim.Adam(self.dynamics.parameters(), lr=self.learning_rate)

    def train_step(self, replay_data: ReplayBufferSamples) -> th.Tensor:
        """
        One MSE step on real transitions, then the EMA update of the target model.

        :param replay_data: A minibatch of the replay buffer
        :return: The model loss (detached)
        """
        assert self.dynamics is not None and self.optimizer is not None, "call build() first"
        loss = F.mse_loss(self.dynamics(replay_data.observations, replay_data.actions), replay_data.next_observations.float())
        self.optimizer.zero_grad()
        loss.backward()
        self.optimizer.step()
        polyak_update(self.dynamics.parameters(), self.dynamics_target.parameters(), self.tau)  # type: ignore[union-attr]
        loss = loss.detach()
        self._losses.append(loss)
        return loss

    def _init_callback(self) -> None:
        if self.dynamics is None:
            self.build(self.model.observation_space, self.model.action_space, self.model.device)

    def _on_step(self) -> bool:
        self._rollout_steps += self.model.n_envs
        return True

    def _on_rollout_end(self) -> None:
        model = self.model
        rollout_steps, self._rollout_steps = self._rollout_steps, 0
        # The algorithm trains right after this. On its own, the learner does the same number of model
        # updates, so that the model follows the algorithm's schedule (learning_starts, train_freq,
        # gradient_steps); an algorithm that drives it (SRL) calls train_step() from its gradient step.
        if not self.driven_by_algorithm and model.replay_buffer is not None and model.num_timesteps > model.learning_starts:
            steps = model.gradient_steps if model.gradient_steps >= 0 else rollout_steps
            batch_size = self.batch_size or model.batch_size
            for _ in range(steps):
                self.train_step(model.replay_buffer.sample(batch_size, env=model.get_vec_normalize_env()))
        if self._losses:
            # Losses since the last rollout (SRL: of its last train() call); one device sync
            self.logger.record("train/dynamics_loss", th.stack(self._losses).mean().item())
            self._losses.clear()

    @th.no_grad()
    def predict(self, obs: np.ndarray, actions: np.ndarray, target: bool = True) -> np.ndarray:
        """
        Predict next states with the (target) model.

        :param obs: states, shape (batch, *obs_shape)
        :param actions: scaled actions in [-1, 1], shape (batch, action_dim)
        :param target: use the EMA target model (the one SRL's actor is trained through)
        :return: predicted next states
        """
        assert self.dynamics is not None, "the model is not built yet"
        net = self.dynamics_target if target else self.dynamics
        device = next(net.parameters()).device  # type: ignore[union-attr]
        out = net(th.as_tensor(obs, device=device), th.as_tensor(actions, device=device))  # type: ignore[misc]
        return out.cpu().numpy()

    def state_dict(self) -> dict[str, Any]:
        """:return: Weights of the model, its target and the optimizer, plus the settings."""
        assert self.dynamics is not None and self.dynamics_target is not None and self.optimizer is not None
        return {
            "net_arch": self.net_arch,
            "learning_rate": self.learning_rate,
            "tau": self.tau,
            "dynamics": self.dynamics.state_dict(),
            "dynamics_target": self.dynamics_target.state_dict(),
            "optimizer": self.optimizer.state_dict(),
        }

    def save(self, path: str | pathlib.Path | io.BufferedIOBase) -> None:
        """
        Save the model, its target and optimizer (used when it runs next to another algorithm; SRL's own
        learner is saved inside the SRL zip).

        :param path: File to write
        """
        th.save(self.state_dict(), path)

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
        data = th.load(path, map_location=get_device(device), weights_only=False)
        self.net_arch, self.learning_rate, self.tau = tuple(data["net_arch"]), data["learning_rate"], data["tau"]
        self.build(observation_space, action_space, device)
        self.dynamics.load_state_dict(data["dynamics"])  # type: ignore[union-attr]
        self.dynamics_target.load_state_dict(data["dynamics_target"])  # type: ignore[union-attr]
        self.optimizer.load_state_dict(data["optimizer"])  # type: ignore[union-attr]
