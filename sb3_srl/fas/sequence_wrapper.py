"""Low-frequency execution: a VecEnv wrapper that executes k primitive actions per decision."""

from collections.abc import Callable
from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecEnv, VecEnvWrapper
from stable_baselines3.common.vec_env.base_vec_env import VecEnvObs, VecEnvStepReturn

from sb3_srl.common.action_queue import ActionQueue
from sb3_srl.common.utils import check_positive_int

MODES = ("sequence", "repeat")

StepSampler = Callable[[np.random.Generator, int], np.ndarray]


def uniform_steps(low: int = 1, high: int = 16) -> StepSampler:
    """
    Decision intervals drawn uniformly from the integers ``low..high`` (the paper's stochastic-timestep test: 1..16).

    :param low: Smallest interval
    :param high: Largest interval (inclusive)
    :return: A sampler ``(rng, n_envs) -> intervals``
    """
    if not (isinstance(low, (int, np.integer)) and isinstance(high, (int, np.integer)) and 1 <= low <= high):
        raise ValueError(f"uniform_steps needs integers 1 <= low <= high, got low={low!r}, high={high!r}.")

    def sample(rng: np.random.Generator, n_envs: int) -> np.ndarray:
        return rng.integers(low, high + 1, size=n_envs)

    sample.max_steps = int(high)  # type: ignore[attr-defined]
    sample.min_steps = int(low)  # type: ignore[attr-defined]
    return sample


def stack_observations(observations: list[Any], observation_space: spaces.Space) -> VecEnvObs:
    """
    Stack single-env observations along a new first axis, per key of a Dict space and per entry of a Tuple space,
    as SB3's VecEnvs return them (SB3's own helper for this is private to its SubprocVecEnv).

    :param observations: One observation per env (or per primitive step)
    :param observation_space: The space of one observation
    :return: The stacked observations
    """
    if isinstance(observation_space, spaces.Dict):
        return {key: np.stack([obs[key] for obs in observations]) for key in observation_space.spaces}
    if isinstance(observation_space, spaces.Tuple):
        return tuple(np.stack([obs[i] for obs in observations]) for i in range(len(observation_space.spaces)))
    return np.stack(observations)


class SequenceVecWrapper(VecEnvWrapper):
    """
    Executes ``k`` primitive actions per decision, per env, and returns the observation after them.

    - ``mode="sequence"``: ``step`` takes a sequence per env, shape (n_envs, L, *action_shape) with
      L >= k + delay (a sequence policy's open-loop plan; the wrapper's action space has L = ``steps_per_decision + delay``).
    - ``mode="repeat"``: ``step`` takes one action per env, held for k steps (SAC-J, i.e. frame-skip);
      the action space is the env's own, so an SB3 algorithm can train on it directly.

    The returned reward is the sum of the primitive rewards; ``infos[i]`` holds the last primitive step's
    info plus ``primitive_rewards``, ``primitive_observations`` (observation after each executed action),
    ``primitive_actions`` and ``n_primitive_steps`` (k, or fewer when the episode ended); Dict and Tuple
    observations are stacked per key, as SB3's VecEnvs stack them. An episode that ends
    mid-sequence drops the rest of that sequence: the env is reset and its next episode starts with the next
    decision, like SB3's auto-reset (``terminal_observation`` in the info). Each env runs its own primitive
    loop, so the other envs' sequences are unaffected. Monitor statistics (inside the sub-envs) stay in
    primitive steps.

    ``step_sampler`` draws k per env and decision (stochastic timesteps, e.g. :func:`uniform_steps`);
    the k of the next decision is in :attr:`next_steps` before each ``step``. ``delay=n`` models actuation
    latency: a new plan arrives n steps late, so its first n actions are skipped and the previous plan covers
    those steps (at an episode start there is no previous plan and the first one is used from its start).

    The wrapped VecEnv must be a plain ``DummyVecEnv`` or ``SubprocVecEnv``: the primitive steps go to the
    sub-envs directly, past any VecEnv wrapper (put VecNormalize and the like outside this wrapper).

    :param venv: The vectorized environment (DummyVecEnv or SubprocVecEnv)
    :param steps_per_decision: k, the primitive steps per decision (with ``step_sampler``: the largest k it may draw)
    :param mode: ``"sequence"`` or ``"repeat"``
    :param step_sampler: Optional ``(rng, n_envs) -> k per env`` for stochastic decision intervals
    :param delay: Actuation delay n in primitive steps (0 <= n < the smallest k)
    :param seed: Seed of the step sampler
    """

    def __init__(
        self,
        venv: VecEnv,
        steps_per_decision: int | None = None,
        mode: str = "sequence",
        step_sampler: StepSampler | None = None,
        delay: int = 0,
        seed: int | None = None,
    ):
        if not isinstance(venv, (DummyVecEnv, SubprocVecEnv)):
            # Named as the user knows it (RandomFrameSkip is one), and with the fix for a gymnasium Env
            fix = (
                "make one with stable_baselines3.common.env_util.make_vec_env(env_id) or DummyVecEnv([lambda: env])"
                if not isinstance(venv, VecEnv)
                else "it steps the sub-envs itself. Put VecEnv wrappers such as VecNormalize outside it"
            )
            raise TypeError(
                f"{type(self).__name__} must wrap a DummyVecEnv or SubprocVecEnv directly, got {type(venv).__name__}: {fix}."
            )
        if mode not in MODES:
            raise ValueError(f"Unknown mode {mode!r}: use one of {MODES}.")
        if not isinstance(venv.action_space, spaces.Box):
            raise TypeError(f"{type(self).__name__} needs a Box action space, got {venv.action_space}.")
        if steps_per_decision is None:
            steps_per_decision = getattr(step_sampler, "max_steps", None)
            if steps_per_decision is None:
                raise ValueError(
                    "Give `steps_per_decision` (k), or a `step_sampler` with a `max_steps` attribute (see uniform_steps)."
                )
        check_positive_int("steps_per_decision", steps_per_decision)
        min_steps = getattr(step_sampler, "min_steps", 1) if step_sampler is not None else int(steps_per_decision)
        if isinstance(delay, bool) or not isinstance(delay, (int, np.integer)) or not 0 <= delay < min_steps:
            raise ValueError(
                f"`delay` must be an integer with 0 <= delay < k (smallest k here: {min_steps}), got {delay!r}: "
                "a plan that arrives after its whole interval never acts."
            )
        self.steps_per_decision = int(steps_per_decision)
        self.mode = mode
        self.delay = int(delay)
        self.step_sampler = step_sampler
        self.rng = np.random.default_rng(seed)
        action_space = venv.action_space
        self.primitive_action_space = action_space
        if mode == "sequence":
            length = self.steps_per_decision + self.delay
            action_space = spaces.Box(
                low=np.broadcast_to(action_space.low, (length, *action_space.shape)).copy(),
                high=np.broadcast_to(action_space.high, (length, *action_space.shape)).copy(),
                dtype=action_space.dtype,  # type: ignore[arg-type]
            )
        super().__init__(venv, action_space=action_space)
        self.next_steps = self._draw_steps()
        # Per env, the actions the previous plan still owes (the delay); none at an episode start
        self._owed = ActionQueue.empty(self.num_envs, self.delay, self.primitive_action_space.shape, action_space.dtype)
        self._actions: np.ndarray | None = None

    def _draw_steps(self, n: int | None = None) -> np.ndarray:
        n = self.num_envs if n is None else n
        if self.step_sampler is None:
            return np.full(n, self.steps_per_decision, dtype=np.int64)
        steps = np.asarray(self.step_sampler(self.rng, n), dtype=np.int64).reshape(n)
        if steps.min() < 1 or steps.max() > self.steps_per_decision:
            raise ValueError(
                f"The step sampler drew {steps.tolist()}, outside 1..{self.steps_per_decision} (`steps_per_decision`)."
            )
        return steps

    def reset(self) -> VecEnvObs:
        self._owed.restart(slice(None))
        self.next_steps = self._draw_steps()
        return self.venv.reset()

    def step_async(self, actions: np.ndarray) -> None:
        actions = np.asarray(actions)
        shape = self.primitive_action_space.shape
        if self.mode == "repeat":
            expected: tuple[int, ...] = (self.num_envs, *shape)  # type: ignore[misc]
            if actions.shape != expected:
                raise ValueError(f"repeat mode takes one action per env, shape {expected}; got {actions.shape}.")
        else:
            needed = int(self.next_steps.max()) + self.delay
            if actions.ndim != 2 + len(shape) or actions.shape[0] != self.num_envs or actions.shape[2:] != shape:  # type: ignore[misc]
                raise ValueError(
                    f"sequence mode takes sequences of shape (n_envs, length, *action_shape) = "
                    f"({self.num_envs}, >= {needed}, {', '.join(map(str, shape))}); got {actions.shape}."  # type: ignore[arg-type]
                )
            if actions.shape[1] < needed:
                raise ValueError(f"The sequences hold {actions.shape[1]} actions, this decision needs {needed} (k + delay).")
        self._actions = actions

    def _plan(self, env_idx: int, k: int) -> np.ndarray:
        """The k primitive actions env ``env_idx`` executes this decision, and what they owe the next one."""
        assert self._actions is not None
        if self.mode == "repeat":
            new = np.repeat(self._actions[env_idx][None], k + self.delay, axis=0)
        else:
            new = self._actions[env_idx]
        n = self.delay
        if n == 0:
            return new[:k]
        # The first n actions of the new plan are late: the previous plan's next n actions cover those steps
        owed = self._owed
        executed = new[:k] if owed.remaining[env_idx] == 0 else np.concatenate([owed.take(env_idx, n), new[n:k]])
        owed.push([env_idx], new[None, k : k + n])
        return executed

    def _step_envs(self, indices: list[int], actions: list[np.ndarray]) -> list[tuple]:
        """One primitive step in each of the given sub-envs (in parallel for SubprocVecEnv)."""
        if isinstance(self.venv, SubprocVecEnv):
            # SB3's public API steps all workers with auto-reset (step_async) or one at a time with the same
            # arguments (env_method); sending to every worker first, then receiving, steps a subset in parallel
            # (faster, see benchmarks/diagnostics/wrapper_step.py and docs/performance.md)
            for i, action in zip(indices, actions):
                self.venv.remotes[i].send(("env_method", ("step", (action,), {})))
            return [self.venv.remotes[i].recv() for i in indices]
        return [self.venv.envs[i].step(action) for i, action in zip(indices, actions)]  # type: ignore[attr-defined]

    def step_wait(self) -> VecEnvStepReturn:
        steps = self.next_steps
        plans = [self._plan(i, int(steps[i])) for i in range(self.num_envs)]
        obs_list: list[list[np.ndarray]] = [[] for _ in range(self.num_envs)]
        rew_list: list[list[float]] = [[] for _ in range(self.num_envs)]
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        dones = np.zeros(self.num_envs, dtype=bool)
        active = list(range(self.num_envs))
        j = 0
        while active:
            results = self._step_envs(active, [plans[i][j] for i in active])
            still_active = []
            for i, (obs, reward, terminated, truncated, info) in zip(active, results):
                obs_list[i].append(obs)
                rew_list[i].append(float(reward))
                infos[i] = info
                if terminated or truncated:
                    dones[i] = True
                    info["TimeLimit.truncated"] = bool(truncated and not terminated)
                    info["terminal_observation"] = obs
                elif j + 1 < steps[i]:
                    still_active.append(i)
            active = still_active
            j += 1
        new_obs = []
        for i in range(self.num_envs):
            infos[i]["primitive_rewards"] = np.array(rew_list[i], dtype=np.float32)
            infos[i]["primitive_observations"] = stack_observations(obs_list[i], self.observation_space)
            infos[i]["primitive_actions"] = plans[i][: len(rew_list[i])]
            infos[i]["n_primitive_steps"] = len(rew_list[i])
            infos[i].setdefault("TimeLimit.truncated", False)
            obs = obs_list[i][-1]
            if dones[i]:
                # The rest of the sequence is dropped; the next episode starts with the next decision
                obs, _ = self._reset_env(i)
                self._owed.restart([i])
            new_obs.append(obs)
        rewards = np.array([sum(r) for r in rew_list], dtype=np.float32)
        self.next_steps = self._draw_steps()
        return stack_observations(new_obs, self.observation_space), rewards, dones, infos

    def _reset_env(self, env_idx: int) -> tuple[np.ndarray, dict]:
        return self.venv.env_method("reset", indices=[env_idx])[0]

    def close(self) -> None:
        self.venv.close()
