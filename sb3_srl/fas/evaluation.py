"""Evaluation at low decision frequencies: episodes at an ASL, and the FAS of any SB3 model."""

import os
import warnings
from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.preprocessing import is_image_space, is_image_space_channels_first
from stable_baselines3.common.utils import check_for_correct_spaces
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecEnv, VecNormalize, VecTransposeImage

from sb3_srl.common.type_aliases import SequencePredictor
from sb3_srl.common.utils import check_not_gymnasium_vector_env, check_positive_int, check_single_vec_env, load_vec_normalize
from sb3_srl.fas.score import (
    DEFAULT_ASLS,
    NOT_THE_PAPERS_FAS,
    FASResult,
    check_asls,
    fas,
    fas_constants,
    warn_if_not_the_papers_span,
)
from sb3_srl.fas.sequence_wrapper import SequenceVecWrapper, StepSampler


def uses_sequences(model: Any) -> bool:
    """:return: Whether ``model`` unrolls an action sequence from one observation (a :class:`SequencePredictor`)."""
    return isinstance(model, SequencePredictor)


def check_box_actions(model: Any, what: str = "FAS evaluation") -> None:
    """
    :param model: The model to evaluate
    :param what: Who asks, for the message
    :raises TypeError: where the model's actions are not a Box: FAS repeats or unrolls continuous actions; where it
        is a path, or anything else without an action space, not a model
    """
    if isinstance(model, (str, os.PathLike)):
        raise TypeError(
            f"{what} takes a model, got the path {str(model)!r}: load it first (SRL.load(path), SAC.load(path), ...), "
            "or score the file with python -m sb3_srl.fas PATH --env ENV_ID."
        )
    action_space = getattr(model, "action_space", None)
    if action_space is None:
        raise TypeError(f"{what} takes an SB3 model (or one with action_space and predict), got a {type(model).__name__}.")
    if not isinstance(action_space, gym.spaces.Box):
        raise TypeError(
            f"{what} needs a model with continuous (Box) actions, which it repeats or unrolls k at a time; "
            f"this {type(model).__name__} has {action_space}. FAS is defined for continuous control only."
        )


def trained_observation_space(observation_space: spaces.Space) -> spaces.Space:
    """
    :param observation_space: An env's observation space
    :return: The space SB3 trains a model on for that env: channel-last images become channel first (SB3 wraps
        such an env in VecTransposeImage, and the model's ``predict`` transposes channel-last images back)
    """

    def channel_last(space: spaces.Space) -> bool:
        return is_image_space(space) and not is_image_space_channels_first(space)  # type: ignore[arg-type]

    def transposed(space: Any, key: str = "") -> spaces.Space:
        return VecTransposeImage.transpose_space(space, key) if is_image_space(space) else space

    if isinstance(observation_space, spaces.Dict):
        subspaces = observation_space.spaces
        if not any(channel_last(space) for space in subspaces.values()):
            return observation_space
        # As VecTransposeImage does: every image key is transposed
        return spaces.Dict({key: transposed(space, key) for key, space in subspaces.items()})
    return transposed(observation_space) if channel_last(observation_space) else observation_space


def check_env_spaces(env: Any, model: Any) -> None:
    """
    SB3's ``check_for_correct_spaces`` for an env of raw observations, as FAS evaluation steps it: an image model's
    channel-first observation space matches the env's channel-last images (see :func:`trained_observation_space`).

    :param env: An Env or VecEnv of the model's task
    :param model: The model
    :raises ValueError: SB3's, where the spaces differ
    """
    observation_space = model.observation_space
    if observation_space != env.observation_space and observation_space == trained_observation_space(env.observation_space):
        observation_space = env.observation_space
    check_for_correct_spaces(env, observation_space, model.action_space)


def make_eval_env(
    env: VecEnv | gym.Env | str | Callable[[], gym.Env], n_envs: int = 1, seed: int | None = 0, env_kwargs: dict | None = None
) -> tuple[VecEnv, bool]:
    """
    The evaluation env, as FAS evaluation steps it: a plain DummyVecEnv or SubprocVecEnv.

    :param env: A DummyVecEnv or SubprocVecEnv (used as it is), a gymnasium Env, an env id or an env factory
    :param n_envs: Number of envs when built here from an id or a factory
    :param seed: Seed of the envs built here
    :param env_kwargs: Keyword arguments for ``gymnasium.make`` when built here from an id
    :return: The VecEnv, and whether it was built here (so the caller closes it)
    """
    if isinstance(env, VecEnv):
        if not isinstance(env, (DummyVecEnv, SubprocVecEnv)):
            raise TypeError(
                f"FAS evaluation needs a plain DummyVecEnv or SubprocVecEnv, got {type(env).__name__}: "
                "it executes the sequences in the sub-envs itself. Wrap each env instead (a gymnasium wrapper, e.g. "
                "make_vec_env(env_id, wrapper_class=gymnasium.wrappers.FrameStackObservation, wrapper_kwargs=...)); "
                "a VecNormalize is taken as it is (its statistics, frozen)."
            )
        return env, False
    if isinstance(env, gym.Env):
        return DummyVecEnv([lambda: env]), True
    check_not_gymnasium_vector_env(env, "FAS evaluation")
    if not (isinstance(env, str) or callable(env)):
        raise TypeError(
            "FAS evaluation takes an env id, a gymnasium Env, an env factory or a DummyVecEnv / SubprocVecEnv, "
            f"got {type(env).__name__}."
        )
    return make_vec_env(env, n_envs=n_envs, seed=seed, env_kwargs=env_kwargs), True  # type: ignore[arg-type]


def observation_normalizer(model: Any, env: Any, vec_normalize: VecNormalize | str | None = None) -> VecNormalize | None:
    """
    The VecNormalize whose observation statistics a model was trained with, for FAS evaluation: the evaluation steps
    plain envs (a VecNormalize cannot sit under :class:`SequenceVecWrapper`), so observations are normalised here,
    at each decision, with these statistics as they are (never updated); returns stay the env's own rewards.

    :param model: The model (its env's VecNormalize, if it has one, is the last default)
    :param env: The evaluation env (if it is a VecNormalize, its statistics are the first default)
    :param vec_normalize: A VecNormalize or the path of its pickle, which overrides both
    :return: The VecNormalize, or None where there is none
    :raises ValueError: where its statistics do not have the model's observation shape
    """
    normalizer: Any
    if vec_normalize is not None:
        normalizer = vec_normalize
    elif isinstance(env, VecNormalize):
        normalizer = env
    else:
        get_vec_normalize_env = getattr(model, "get_vec_normalize_env", None)
        normalizer = get_vec_normalize_env() if get_vec_normalize_env is not None else None
    if normalizer is None:
        return None
    normalizer = load_vec_normalize(normalizer, model.observation_space)
    return normalizer if normalizer.norm_obs else None


def own_rate_evaluation(
    model: Any, algorithm: type, user: str, env: Any, n_eval_episodes: int, vec_normalize: VecNormalize | str | None
) -> tuple[VecNormalize | None, VecEnv]:
    """
    What an evaluation of a model acting at its own rate (TempoRL's repeats, GPM's replanning) checks first, as
    :func:`evaluate_fas` checks its arguments.

    :param model: The model
    :param algorithm: The class it must be
    :param user: The evaluation's name, for the messages
    :param env: A VecEnv of one env, or a VecNormalize around one
    :param n_eval_episodes: Episodes
    :param vec_normalize: The VecNormalize (or its pickle's path) the model was trained with
    :return: The normalizer of the observations (see :func:`observation_normalizer`) and the env to step
    """
    if not isinstance(model, algorithm):
        raise TypeError(f"{user} takes a {algorithm.__name__} model, got {type(model).__name__}.")
    check_single_vec_env(env, user)
    check_env_spaces(env, model)
    check_positive_int("n_eval_episodes", n_eval_episodes)
    normalizer = observation_normalizer(model, env, vec_normalize)
    return normalizer, env.venv if isinstance(env, VecNormalize) else env


def run_episodes(
    model: Any,
    env: VecEnv,
    k: int | None,
    n_eval_episodes: int,
    deterministic: bool = True,
    step_sampler: StepSampler | None = None,
    delay: int = 0,
    seed: int | None = None,
    vec_normalize: VecNormalize | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """
    Run episodes where the policy observes once every k primitive steps (or at intervals drawn by ``step_sampler``).

    A sequence model (SRL) unrolls its plan from the observation; any other model repeats its action.

    :param model: An SB3 model, or anything with ``predict``; a
        :class:`~sb3_srl.common.type_aliases.SequencePredictor` acts open loop
    :param env: A DummyVecEnv or SubprocVecEnv
    :param k: Primitive steps per decision (None with a ``step_sampler``)
    :param n_eval_episodes: Number of episodes, spread over the envs as in SB3's evaluate_policy
    :param deterministic: Deterministic actions
    :param step_sampler: Draws the interval per decision (stochastic timesteps)
    :param delay: Actuation delay in primitive steps
    :param seed: Seed of the env's initial states (re-seeded here) and of the step sampler
    :param vec_normalize: The VecNormalize the model was trained with: its statistics normalise each decision's
        observation (see :func:`observation_normalizer`)
    :return: Undiscounted return and number of decisions of each episode
    """
    sequential = uses_sequences(model)
    wrapper = SequenceVecWrapper(
        env,
        steps_per_decision=k,
        mode="sequence" if sequential else "repeat",
        step_sampler=step_sampler,
        delay=delay,
        seed=seed,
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
        # VecEnvObs allows tuples too, of which VecNormalize refuses the space
        policy_obs = obs if vec_normalize is None else vec_normalize.normalize_obs(obs)  # type: ignore[arg-type]
        if sequential:
            n_actions = int(wrapper.next_steps.max()) + delay
            actions = model.predict_sequence(
                policy_obs, n_actions=n_actions, deterministic=deterministic, prev_action=prev_action
            )
        else:
            actions, state = model.predict(policy_obs, state=state, episode_start=episode_start, deterministic=deterministic)
        obs, rewards, dones, infos = wrapper.step(actions)  # type: ignore[assignment]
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
    on_asl: Callable[[dict[str, Any]], None] | None = None,
    vec_normalize: VecNormalize | str | None = None,
) -> FASResult:
    """
    Evaluate a model at every ASL and compute its FAS.

    At ASL k the policy observes once every k primitive steps: a sequence model (SRL, anything with
    ``predict_sequence``) unrolls k actions from the observation; any other SB3 model (SAC, TD3, TQC,
    CrossQ, PPO, ...) repeats its action k times.

    A model trained on a VecNormalize is evaluated with its observation statistics (frozen) and the env's own
    rewards: those of ``vec_normalize`` if given, else of ``env`` if it is a VecNormalize, else of the model's
    env (``model.get_vec_normalize_env()``, as during training). A model loaded from a zip has no env: give the
    ``vecnormalize.pkl`` saved with it.

    :param model: The model to evaluate (Box actions)
    :param env: Env id, gymnasium Env, env factory, or a DummyVecEnv / SubprocVecEnv, or a VecNormalize around one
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
    :param on_asl: Called after each ASL with its results (``asl``, ``mean_return``, ``std_return``,
        ``decisions_per_episode``, ``returns``), e.g. to keep them should the evaluation be interrupted
    :param vec_normalize: The VecNormalize (or the path of its pickle) the model was trained with (default above)
    :return: Mean and std of the returns per ASL, decisions per episode, and the FAS
    """
    check_box_actions(model)
    asls = check_asls(asls)
    # Said once, here, naming the caller's line rather than this module's
    warn_if_not_the_papers_span(asls, stacklevel=2)
    check_positive_int("n_eval_episodes", n_eval_episodes)
    check_positive_int("n_envs", n_envs)
    if env_id is None and isinstance(env, str):
        env_id = env
    if env_id is not None:
        # Fail on missing constants before spending minutes evaluating
        fas_constants(env_id, offset, max_reward)
    normalizer = observation_normalizer(model, env, vec_normalize)
    vec_env, owned = make_eval_env(env.venv if isinstance(env, VecNormalize) else env, n_envs, seed)
    try:
        if env_id is None:
            env_id = _spec_id(vec_env)
            fas_constants(env_id, offset, max_reward)
        check_env_spaces(vec_env, model)
        means, stds, decisions, all_returns = [], [], [], []
        for k in asls:
            returns, n_decisions = run_episodes(
                model, vec_env, k, n_eval_episodes, deterministic, delay=delay, seed=seed, vec_normalize=normalizer
            )
            means.append(float(np.mean(returns)))
            stds.append(float(np.std(returns)))
            decisions.append(float(np.mean(n_decisions)))
            all_returns.append([float(r) for r in returns])
            if on_asl is not None:
                on_asl(
                    dict(
                        asl=k,
                        mean_return=means[-1],
                        std_return=stds[-1],
                        decisions_per_episode=decisions[-1],
                        returns=all_returns[-1],
                    )
                )
            if progress is not None:
                progress(1)
    finally:
        if owned:
            vec_env.close()
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=NOT_THE_PAPERS_FAS)
        score = fas(means, asls, env_id=env_id, offset=offset, max_reward=max_reward)
    return FASResult(list(asls), means, stds, decisions, score, all_returns)


def _spec(env: Any) -> Any:
    """:return: The Gymnasium spec of ``env`` (a VecEnv's first env, or an Env), if it has one, else None."""
    try:
        if isinstance(env, VecEnv):
            return env.get_attr("spec", indices=[0])[0]
        return env.spec
    except AttributeError:
        return None


def _spec_id(env: Any) -> str | None:
    """:return: The Gymnasium id of ``env`` (a VecEnv or an Env), if it has one."""
    spec = _spec(env)
    return spec.id if spec is not None else None
