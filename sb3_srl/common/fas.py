"""The Frequency-Averaged Score (FAS) and the evaluation that measures it, for any SB3 model."""

import itertools
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.utils import check_for_correct_spaces
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecEnv

from sb3_srl.common.sequence_wrapper import SequenceVecWrapper, StepSampler

#: 1 and the even numbers to 30
DEFAULT_ASLS: tuple[int, ...] = (1, *range(2, 31, 2))
#: The FAS divisor uses 30 although the ASL span is 29 (so the best possible FAS is 29/30)
FAS_SPAN = 30

#: (offset, max_reward) per env, the paper's constants on current Gymnasium ids
FAS_CONSTANTS: dict[str, tuple[float, float]] = {
    "Pendulum-v1": (1550.0, 1350.0),
    "LunarLanderContinuous-v3": (0.0, 300.0),
    "Hopper-v5": (0.0, 3600.0),
    "Walker2d-v5": (0.0, 5000.0),
    "Ant-v5": (0.0, 6500.0),
    "HalfCheetah-v5": (0.0, 17000.0),
    "Humanoid-v5": (0.0, 10500.0),
    "InvertedPendulum-v5": (0.0, 1000.0),
    "InvertedDoublePendulum-v5": (0.0, 9400.0),
    "Reacher-v5": (65.0, 60.0),
    "Swimmer-v5": (0.0, 350.0),
}


def check_asls(asls: Sequence[int]) -> tuple[int, ...]:
    """
    :param asls: Action-sequence lengths
    :return: The ASLs as a tuple of ints, after checking they are non-empty, positive integers, strictly increasing
    """
    values = tuple(asls)
    if len(values) == 0:
        raise ValueError("The ASL list is empty: give at least one action-sequence length, e.g. (1, 2, 4, ..., 30).")
    for k in values:
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 1:
            raise ValueError(f"ASLs must be positive integers, got {k!r} in {list(values)}.")
    if any(b <= a for a, b in itertools.pairwise(values)):
        raise ValueError(f"ASLs must be strictly increasing (sorted, no repeats), got {list(values)}.")
    return tuple(int(k) for k in values)


def fas_constants(
    env_id: str | None = None, offset: float | None = None, max_reward: float | None = None
) -> tuple[float, float]:
    """
    The FAS constants for an env: the ones given, else the paper's for a known env id.

    :param env_id: Gymnasium env id
    :param offset: Added to every mean return (overrides the known value)
    :param max_reward: Normaliser (overrides the known value)
    :return: (offset, max_reward)
    """
    known = FAS_CONSTANTS.get(env_id) if env_id is not None else None
    if offset is None or max_reward is None:
        if known is None:
            missing = " and ".join(name for name, v in (("offset", offset), ("max_reward", max_reward)) if v is None)
            raise ValueError(
                f"No FAS constants are known for env {env_id!r} (known: {', '.join(FAS_CONSTANTS)}); "
                f"give {missing} yourself (max_reward: the best return you expect; offset: added to returns, "
                "e.g. to make them positive)."
            )
        offset = known[0] if offset is None else offset
        max_reward = known[1] if max_reward is None else max_reward
    if max_reward <= 0:
        raise ValueError(f"`max_reward` must be > 0, got {max_reward}.")
    return float(offset), float(max_reward)


def fas(
    mean_returns: Sequence[float],
    asls: Sequence[int] = DEFAULT_ASLS,
    env_id: str | None = None,
    offset: float | None = None,
    max_reward: float | None = None,
) -> float:
    """
    Frequency-Averaged Score: trapezoid(mean_return(k) + offset, x = k) / (max_reward * 30).

    :param mean_returns: Mean undiscounted return at each ASL
    :param asls: The ASLs, same length as ``mean_returns``
    :param env_id: Env id, for the paper's constants (see :data:`FAS_CONSTANTS`)
    :param offset: Offset added to the returns (overrides the env's)
    :param max_reward: Normaliser (overrides the env's)
    :return: The FAS
    """
    asls = check_asls(asls)
    returns = np.asarray(mean_returns, dtype=np.float64)
    if returns.shape != (len(asls),):
        raise ValueError(f"Got {returns.size} mean returns for {len(asls)} ASLs.")
    offset, max_reward = fas_constants(env_id, offset, max_reward)
    if len(asls) == 1:
        # No area to integrate: the normalised score at that ASL, on the same scale
        return float((returns[0] + offset) / max_reward)
    return float(np.trapezoid(returns + offset, x=np.asarray(asls, dtype=np.float64)) / (max_reward * FAS_SPAN))


@dataclass
class FASResult:
    """What :func:`evaluate_fas` measured."""

    asls: list[int]
    mean_returns: list[float]
    std_returns: list[float]
    decisions_per_episode: list[float]
    fas: float
    episode_returns: list[list[float]] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def uses_sequences(model: Any) -> bool:
    """:return: Whether ``model`` can unroll an action sequence from one observation (``predict_sequence``)."""
    return callable(getattr(model, "predict_sequence", None))


def _make_eval_env(env: VecEnv | gym.Env | str | Callable[[], gym.Env], n_envs: int, seed: int | None) -> tuple[VecEnv, bool]:
    if isinstance(env, VecEnv):
        if not isinstance(env, (DummyVecEnv, SubprocVecEnv)):
            raise TypeError(
                f"evaluate_fas needs a plain DummyVecEnv or SubprocVecEnv, got {type(env).__name__}: "
                "it executes the sequences in the sub-envs itself."
            )
        return env, False
    if isinstance(env, gym.Env):
        return DummyVecEnv([lambda: env]), True
    return make_vec_env(env, n_envs=n_envs, seed=seed), True  # type: ignore[arg-type]


def run_episodes(
    model: Any,
    env: VecEnv,
    k: int | None,
    n_eval_episodes: int,
    deterministic: bool = True,
    step_sampler: StepSampler | None = None,
    delay: int = 0,
    seed: int | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """
    Run episodes where the policy observes once every k primitive steps (or at intervals drawn by ``step_sampler``).

    A sequence model (SRL) unrolls its plan from the observation; any other model repeats its action.

    :param model: An SB3 model, or anything with ``predict`` (and optionally ``predict_sequence``)
    :param env: A DummyVecEnv or SubprocVecEnv
    :param k: Primitive steps per decision (None with a ``step_sampler``)
    :param n_eval_episodes: Number of episodes, spread over the envs as in SB3's evaluate_policy
    :param deterministic: Deterministic actions
    :param step_sampler: Draws the interval per decision (stochastic timesteps)
    :param delay: Actuation delay in primitive steps
    :param seed: Seed of the env's initial states (re-seeded here) and of the step sampler
    :return: Undiscounted return and number of decisions of each episode
    """
    sequential = uses_sequences(model)
    wrapper = SequenceVecWrapper(
        env, seq_len=k, mode="sequence" if sequential else "repeat", step_sampler=step_sampler, delay=delay, seed=seed
    )
    n_envs = env.num_envs
    # Episodes per env as in SB3's evaluate_policy, so that short episodes do not dominate
    targets = np.array([(n_eval_episodes + i) // n_envs for i in range(n_envs)], dtype=int)
    counts = np.zeros(n_envs, dtype=int)
    returns, decisions = [], []
    current_return = np.zeros(n_envs)
    current_decisions = np.zeros(n_envs, dtype=int)
    prev_action: np.ndarray | None = None
    state = None
    episode_start = np.ones(n_envs, dtype=bool)
    if seed is not None:
        # Every ASL starts from the same initial states
        env.seed(seed)
    obs = wrapper.reset()
    while (counts < targets).any():
        if sequential:
            n_actions = int(wrapper.next_steps.max()) + delay
            actions = model.predict_sequence(obs, n_actions=n_actions, deterministic=deterministic, prev_action=prev_action)
        else:
            actions, state = model.predict(obs, state=state, episode_start=episode_start, deterministic=deterministic)
        obs, rewards, dones, infos = wrapper.step(actions)
        current_return += rewards
        current_decisions += 1
        if sequential:
            # The GRU is fed the action executed just before each decision (zeros after a reset)
            prev_action = np.stack([info["primitive_actions"][-1] for info in infos]).astype(np.float32)
            # the middle of the bounds is the scaled zero action
            prev_action[dones] = (model.action_space.low + model.action_space.high) / 2
        for i in np.flatnonzero(dones):
            if counts[i] < targets[i]:
                returns.append(current_return[i])
                decisions.append(current_decisions[i])
                counts[i] += 1
            current_return[i] = 0.0
            current_decisions[i] = 0
        episode_start = dones
    return np.array(returns), np.array(decisions)


def evaluate_fas(
    model: BaseAlgorithm | Any,
    env: VecEnv | gym.Env | str | Callable[[], gym.Env],
    asls: Sequence[int] = DEFAULT_ASLS,
    n_eval_episodes: int = 10,
    deterministic: bool = True,
    env_id: str | None = None,
    offset: float | None = None,
    max_reward: float | None = None,
    n_envs: int = 1,
    seed: int | None = 0,
    delay: int = 0,
    progress: Callable[[int], None] | None = None,
) -> FASResult:
    """
    Evaluate a model at every ASL and compute its FAS.

    At ASL k the policy observes once every k primitive steps: a sequence model (SRL, anything with
    ``predict_sequence``) unrolls k actions from the observation; any other SB3 model (SAC, TD3, TQC,
    CrossQ, PPO, ...) repeats its action k times.

    :param model: The model to evaluate (Box actions)
    :param env: Env id, gymnasium Env, env factory, or a DummyVecEnv / SubprocVecEnv
    :param asls: The ASLs (default 1, 2, 4, ..., 30)
    :param n_eval_episodes: Episodes per ASL
    :param deterministic: Deterministic actions
    :param env_id: Env id for the FAS constants (default: ``env`` if it is a string, else the env's spec id)
    :param offset: FAS offset (overrides the known constant)
    :param max_reward: FAS normaliser (overrides the known constant)
    :param n_envs: Number of envs when ``env`` is an id or a factory
    :param seed: Seed of the evaluation envs (when built here)
    :param delay: Actuation delay in primitive steps (0 <= delay < min(asls))
    :param progress: Called with 1 after each ASL (e.g. a progress bar's ``update``)
    :return: Mean and std of the returns per ASL, decisions per episode, and the FAS
    """
    asls = check_asls(asls)
    if isinstance(n_eval_episodes, bool) or not isinstance(n_eval_episodes, (int, np.integer)) or n_eval_episodes < 1:
        raise ValueError(f"`n_eval_episodes` must be an integer >= 1, got {n_eval_episodes!r}.")
    if env_id is None and isinstance(env, str):
        env_id = env
    if env_id is not None:
        # Fail on missing constants before spending minutes evaluating
        fas_constants(env_id, offset, max_reward)
    vec_env, owned = _make_eval_env(env, n_envs, seed)
    try:
        if env_id is None:
            env_id = _spec_id(vec_env)
            fas_constants(env_id, offset, max_reward)
        check_for_correct_spaces(vec_env, model.observation_space, model.action_space)
        means, stds, decisions, all_returns = [], [], [], []
        for k in asls:
            returns, n_decisions = run_episodes(model, vec_env, k, n_eval_episodes, deterministic, delay=delay, seed=seed)
            means.append(float(np.mean(returns)))
            stds.append(float(np.std(returns)))
            decisions.append(float(np.mean(n_decisions)))
            all_returns.append([float(r) for r in returns])
            if progress is not None:
                progress(1)
    finally:
        if owned:
            vec_env.close()
    score = fas(means, asls, env_id=env_id, offset=offset, max_reward=max_reward)
    return FASResult(list(asls), means, stds, decisions, score, all_returns)


def _spec_id(env: Any) -> str | None:
    """:return: The Gymnasium id of ``env`` (a VecEnv or an Env), if it has one."""
    try:
        if isinstance(env, VecEnv):
            spec = env.get_attr("spec", indices=[0])[0]
        else:
            spec = env.spec
    except AttributeError:
        return None
    return spec.id if spec is not None else None
