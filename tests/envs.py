"""Small deterministic environments for the tests."""

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces


class CadenceEnv(gym.Env):
    """
    Episodes of varying length (not multiples of the sequence lengths used in the tests), an observation
    that says who and when it is ([env_id, t, episode]), and a log of every action received.

    :param env_id: Identity written into the observation
    :param action_dim: Action dimension
    :param low: Lower action bound
    :param high: Upper action bound
    :param action_shape: Shape of the action space (default ``(action_dim,)``), e.g. (2, 2)
    """

    def __init__(
        self, env_id: int = 0, action_dim: int = 2, low: float = -2.0, high: float = 3.0, action_shape: tuple | None = None
    ):
        super().__init__()
        self.env_id = env_id
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(3,), dtype=np.float32)
        self.action_space = spaces.Box(low, high, shape=action_shape or (action_dim,), dtype=np.float32)
        self.episode = -1
        self.t = 0
        # (episode, t, action) of every executed primitive action
        self.log: list[tuple[int, int, np.ndarray]] = []

    def episode_length(self, episode: int) -> int:
        return 3 + (self.env_id * 2 + episode) % 6

    def _obs(self) -> np.ndarray:
        return np.array([self.env_id, self.t, self.episode], dtype=np.float32)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self.episode += 1
        self.t = 0
        return self._obs(), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        assert np.shape(action) == self.action_space.shape, f"action of shape {np.shape(action)} for {self.action_space}"
        self.log.append((self.episode, self.t, np.array(action, dtype=np.float32)))
        self.t += 1
        done = self.t >= self.episode_length(self.episode)
        reward = float(-np.sum(np.square(action)))
        # Alternate terminations and truncations, to exercise SB3's timeout handling
        terminated = done and self.episode % 2 == 0
        truncated = done and not terminated
        return self._obs(), reward, terminated, truncated, {}


class NanEnv(gym.Env):
    """Returns a NaN observation (or reward) at step ``bad_step``.

    :param bad_step: Step (1-based) at which the NaN appears
    :param where: "obs" or "reward"
    """

    def __init__(self, bad_step: int = 7, where: str = "obs"):
        super().__init__()
        self.observation_space = spaces.Box(-10, 10, shape=(2,), dtype=np.float32)
        self.action_space = spaces.Box(-1, 1, shape=(1,), dtype=np.float32)
        self.bad_step = bad_step
        self.where = where
        self.steps = 0

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        return np.zeros(2, dtype=np.float32), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        self.steps += 1
        obs = np.ones(2, dtype=np.float32)
        reward = 0.0
        if self.steps == self.bad_step:
            if self.where == "obs":
                obs[1] = np.nan
            else:
                reward = np.inf
        return obs, reward, False, False, {}


class PointMassEnv(gym.Env):
    """
    Bring a point mass to rest at the origin: the action accelerates it, so a good open-loop sequence pushes toward
    the origin and then brakes. Reward -(x^2 + 0.1 v^2) per step, 40-step episodes (truncated, never terminated),
    starting at rest from x ~ U(-1.5, 1.5). Doing nothing scores about -30, a uniform random policy about -150; a
    policy that learned scores above -5. A learning test on it costs a small fraction of one on Pendulum-v1.
    """

    def __init__(self):
        super().__init__()
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(2,), dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self.x, self.v, self.t = 0.0, 0.0, 0

    def _obs(self) -> np.ndarray:
        return np.array([self.x, self.v], dtype=np.float32)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self.x, self.v, self.t = float(self.np_random.uniform(-1.5, 1.5)), 0.0, 0
        return self._obs(), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        self.v = float(np.clip(self.v + 0.3 * float(np.asarray(action).reshape(-1)[0]), -2.0, 2.0))
        self.x = float(np.clip(self.x + 0.3 * self.v, -3.0, 3.0))
        self.t += 1
        return self._obs(), -(self.x**2) - 0.1 * self.v**2, False, self.t >= 40, {}


class SpacesEnv(gym.Env):
    """An env of the given spaces that samples its observations: for the checks of unsupported spaces."""

    def __init__(self, observation_space: gym.Space, action_space: gym.Space):
        self.observation_space, self.action_space = observation_space, action_space

    def reset(self, *, seed=None, options=None):
        return self.observation_space.sample(), {}

    def step(self, action):
        return self.observation_space.sample(), 0.0, False, False, {}


class SplitObservation(gym.ObservationWrapper):
    """
    A flat Box observation split into a Dict ``{"head": obs[:n], "tail": obs[n:]}`` or a Tuple of the same two parts:
    the same env for models and wrappers that take Dict or Tuple observations.

    :param env: An env with a flat Box observation
    :param kind: ``"dict"`` or ``"tuple"``
    :param n: Size of the first part
    """

    def __init__(self, env: gym.Env, kind: str = "dict", n: int = 2):
        super().__init__(env)
        box = env.observation_space
        parts = [spaces.Box(box.low[part], box.high[part], dtype=box.dtype) for part in (slice(None, n), slice(n, None))]
        self.kind, self.n = kind, n
        self.observation_space = spaces.Dict(head=parts[0], tail=parts[1]) if kind == "dict" else spaces.Tuple(parts)

    def observation(self, observation: np.ndarray) -> Any:
        head, tail = observation[: self.n], observation[self.n :]
        return {"head": head, "tail": tail} if self.kind == "dict" else (head, tail)


class ImageObservation(gym.ObservationWrapper):
    """
    A flat Box observation drawn as a channel-last 36 x 36 RGB image (channel c filled with a level set by
    observation c), the smallest SB3's NatureCNN takes: the same env for image models.

    :param env: An env with a flat Box observation of at most 3 bounded entries
    """

    def __init__(self, env: gym.Env):
        super().__init__(env)
        box = env.observation_space
        self.low, self.high = box.low.astype(np.float32), box.high.astype(np.float32)
        self.observation_space = spaces.Box(0, 255, (36, 36, 3), np.uint8)

    def observation(self, observation: np.ndarray) -> np.ndarray:
        image = np.zeros((36, 36, 3), np.uint8)
        levels = 255 * (observation - self.low) / (self.high - self.low)
        image[..., : len(levels)] = np.clip(levels, 0, 255).astype(np.uint8)
        return image


def image_pendulum() -> gym.Env:
    """Pendulum-v1 seen as images."""
    return ImageObservation(gym.make("Pendulum-v1"))


# For the CLIs, as "tests.envs:ImagePendulum-v0"
gym.register("ImagePendulum-v0", entry_point=image_pendulum)
