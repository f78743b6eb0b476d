"""FASEvalCallback: periodic FAS evaluation during training."""

import os
import warnings
from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.callbacks import BaseCallback, EventCallback
from stable_baselines3.common.vec_env import VecEnv, VecNormalize

from sb3_srl.common.chunks import ChunkedPolicy, chunk_length
from sb3_srl.common.utils import check_positive_int, check_writable_folder
from sb3_srl.fas.evaluation import _spec, _spec_id, check_box_actions, check_env_spaces, evaluate_fas, make_eval_env
from sb3_srl.fas.score import DEFAULT_ASLS, NOT_THE_PAPERS_FAS, check_asls, fas_constants, warn_if_not_the_papers_span

#: The VecNormalize statistics saved beside ``best_fas_model.zip``, where training normalised observations
BEST_FAS_VEC_NORMALIZE = "best_fas_vecnormalize.pkl"


class FASEvalCallback(EventCallback):
    """
    Evaluates the Frequency-Averaged Score every ``eval_freq`` timesteps, logs it, keeps an npz history and
    saves the model with the best FAS.

    It needs no env: without ``eval_env`` it builds one from ``env_id`` or, failing that, from the training
    env's Gymnasium id and the keyword arguments it was made with, so an RL Zoo YAML can attach it with kwargs
    only. Where the training env is a VecNormalize (the zoo's ``normalize: true``), the model is evaluated with its
    current observation statistics, as SB3's EvalCallback does after syncing them, and the env's own rewards; they
    are saved with the best model. A chunked-SAC model (SAC trained through SequenceVecWrapper in sequence mode,
    each action a chunk of J) is evaluated as :class:`~sb3_srl.baselines.ChunkedPolicy` plays its chunks.

    Logged: ``eval/fas`` and ``eval_fas/return_asl_{k}`` for every ASL k (zero-padded: ``return_asl_02``).
    Written to ``save_path``: ``fas_evaluations.npz`` (timesteps, asls, fas, mean_returns, std_returns) and
    ``best_fas_model.zip`` (with ``best_fas_vecnormalize.pkl``, the statistics it was evaluated with, if any).

    :param eval_env: Env to evaluate on: id, gymnasium Env, factory, or DummyVecEnv/SubprocVecEnv, or a VecNormalize
        around one (default: built)
    :param env_id: Gymnasium id to build the eval env from, and for the FAS constants
    :param eval_freq: Period in the algorithm's timesteps (primitive steps for SRL and SAC)
    :param asls: Action-sequence lengths to evaluate (default 1, 2, 4, ..., 30)
    :param n_eval_episodes: Episodes per ASL
    :param deterministic: Deterministic actions
    :param offset: FAS offset (default: the env's known constant)
    :param max_reward: FAS normaliser (default: the env's known constant)
    :param save_path: Folder for the npz history and the best model (default: the logger's folder, if any;
        RL Zoo runs: the experiment's folder)
    :param n_envs: Number of eval envs when built here
    :param env_kwargs: Keyword arguments for ``gymnasium.make`` when the eval env is built here (default: those the
        training env was made with, where it is built from the training env's id)
    :param seed: Seed of the eval envs
    :param callback_on_new_best: Callback to trigger when there is a new best FAS (e.g. SB3's
        ``StopTrainingOnRewardThreshold``, whose threshold is then a FAS)
    :param callback_after_eval: Callback to trigger after every evaluation (e.g. SB3's
        ``StopTrainingOnNoModelImprovement``, on the best FAS)
    :param verbose: Verbosity level: 0 no output, 1 one line per evaluation
    """

    def __init__(
        self,
        eval_env: VecEnv | gym.Env | str | Callable[[], gym.Env] | None = None,
        env_id: str | None = None,
        eval_freq: int = 10_000,
        asls: Sequence[int] = DEFAULT_ASLS,
        n_eval_episodes: int = 10,
        deterministic: bool = True,
        offset: float | None = None,
        max_reward: float | None = None,
        save_path: str | None = None,
        n_envs: int = 1,
        env_kwargs: dict | None = None,
        seed: int = 0,
        callback_on_new_best: BaseCallback | None = None,
        callback_after_eval: BaseCallback | None = None,
        verbose: int = 1,
    ):
        # As SB3's EvalCallback: the event callback runs after every evaluation, the other on a new best
        super().__init__(callback_after_eval, verbose=verbose)
        self.callback_on_new_best = callback_on_new_best
        if callback_on_new_best is not None:
            callback_on_new_best.parent = self
        check_positive_int("eval_freq", eval_freq, "timesteps between evaluations")
        check_positive_int("n_eval_episodes", n_eval_episodes)
        check_positive_int("n_envs", n_envs, "evaluation envs built from an id or a factory")
        self.asls = check_asls(asls)
        # Said once, naming the line that made the callback, not at every evaluation
        warn_if_not_the_papers_span(self.asls, stacklevel=2)
        if env_id is None and isinstance(eval_env, str):
            env_id = eval_env
        if env_id is not None:
            fas_constants(env_id, offset, max_reward)
        self.eval_env = eval_env
        self.env_id = env_id
        self.eval_freq = int(eval_freq)
        self.n_eval_episodes = int(n_eval_episodes)
        self.deterministic = deterministic
        self.offset = offset
        self.max_reward = max_reward
        self.save_path = save_path
        self.n_envs = int(n_envs)
        self.env_kwargs = env_kwargs
        self.seed = seed
        self.best_fas = -np.inf
        self.last_fas: float | None = None
        self._last_eval_timesteps = 0
        self.evaluations_timesteps: list[int] = []
        self.evaluations_fas: list[float] = []
        self.evaluations_means: list[list[float]] = []
        self.evaluations_stds: list[list[float]] = []
        self._eval_vec_normalize: VecNormalize | None = None
        # What is evaluated: the model, or a chunked-SAC model's ChunkedPolicy
        self._policy: Any = None

    @property
    def best_mean_reward(self) -> float:
        """The best FAS so far, under the name SB3's stop-training callbacks read from their parent."""
        return self.best_fas

    @property
    def last_mean_reward(self) -> float:
        """The last FAS (-inf before the first evaluation), under the name SB3's EvalCallback gives it."""
        return -np.inf if self.last_fas is None else self.last_fas

    def _init_callback(self) -> None:
        check_box_actions(self.model, "FASEvalCallback")
        if self.callback_on_new_best is not None:
            self.callback_on_new_best.init_callback(self.model)
        training_spec = _spec(self.training_env)
        if self.env_id is None:
            self.env_id = _spec_id(self.eval_env) if isinstance(self.eval_env, (VecEnv, gym.Env)) else None
        if self.env_id is None and training_spec is not None:
            self.env_id = training_spec.id
        if self.eval_env is None and self.env_id is None:
            raise ValueError("FASEvalCallback could not tell the training env's id: give `env_id` or `eval_env`.")
        source = self.env_id if self.eval_env is None else self.eval_env
        assert source is not None
        built_from_training_env = self.eval_env is None and training_spec is not None and self.env_id == training_spec.id
        if isinstance(source, VecNormalize):
            # Its statistics are the fallback where the training env has none; the plain envs under it are stepped
            self._eval_vec_normalize = source
            source = source.venv
        if built_from_training_env and self.env_kwargs is None:
            # The training env's own make() arguments (a zoo run's --env-kwargs, say), so that it is the same env
            self.env_kwargs = dict(training_spec.kwargs)
        self.eval_env, _ = make_eval_env(source, self.n_envs, self.seed, self.env_kwargs)
        # Missing constants, an env of other spaces and an unwritable save_path are errors now, not after the first evaluation
        fas_constants(self.env_id, self.offset, self.max_reward)
        self._policy = self.model
        chunk = chunk_length(self.model.action_space, self.eval_env.action_space)
        if chunk is not None:
            # SAC trained through SequenceVecWrapper in sequence mode: each of its actions is a chunk, played open loop
            self._policy = ChunkedPolicy(self.model, self.eval_env.action_space)  # type: ignore[arg-type]
        try:
            check_env_spaces(self.eval_env, self._policy)
        except ValueError as error:
            if built_from_training_env:
                # Same id, other spaces: the training env was wrapped (an RL Zoo env_wrapper, say)
                raise ValueError(
                    f"FASEvalCallback made {self.env_id}, the training env's id, but the model trains on other spaces: "
                    f"{error}. The training env is wrapped: give eval_env, an env (or a factory of one) wrapped the same way."
                ) from None
            raise ValueError(
                f"FASEvalCallback evaluates on {self.env_id}, which is not the env the model trains on: {error}. "
                "Give the training env's id as env_id (or its eval_env)."
            ) from None
        if self.save_path is None:
            self.save_path = self.logger.get_dir()
        if self.save_path is not None:
            check_writable_folder(self.save_path, "FASEvalCallback's save_path")
        self._last_eval_timesteps = self.num_timesteps

    def _on_step(self) -> bool:
        if self.num_timesteps - self._last_eval_timesteps < self.eval_freq:
            return True
        self._last_eval_timesteps = self.num_timesteps
        return self.evaluate()

    def evaluate(self) -> bool:
        """
        Run one FAS evaluation now: log it, save the history and the best model.

        :return: Whether training should continue (from ``callback_on_new_best``)
        """
        vec_normalize = self.model.get_vec_normalize_env() or self._eval_vec_normalize
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=NOT_THE_PAPERS_FAS)
            result = evaluate_fas(
                self._policy,
                self.eval_env,  # type: ignore[arg-type]
                asls=self.asls,
                n_eval_episodes=self.n_eval_episodes,
                deterministic=self.deterministic,
                env_id=self.env_id,
                offset=self.offset,
                max_reward=self.max_reward,
                seed=self.seed,
                vec_normalize=vec_normalize,
            )
        self.last_fas = result.fas
        self.logger.record("eval/fas", result.fas)
        # Zero-padded, so that the logger's alphabetical order is the numerical one (asl_02 before asl_10)
        width = len(str(max(result.asls)))
        for k, mean in zip(result.asls, result.mean_returns):
            self.logger.record(f"eval_fas/return_asl_{k:0{width}d}", mean)
        self.evaluations_timesteps.append(self.num_timesteps)
        self.evaluations_fas.append(result.fas)
        self.evaluations_means.append(result.mean_returns)
        self.evaluations_stds.append(result.std_returns)
        if self.save_path is not None:
            np.savez(
                os.path.join(self.save_path, "fas_evaluations.npz"),
                timesteps=np.array(self.evaluations_timesteps),
                asls=np.array(self.asls),
                fas=np.array(self.evaluations_fas),
                mean_returns=np.array(self.evaluations_means),
                std_returns=np.array(self.evaluations_stds),
            )
        if self.verbose >= 1:
            best = max(self.best_fas, result.fas)
            print(f"FAS evaluation at {self.num_timesteps} timesteps: FAS={result.fas:.3f} (best {best:.3f})")
        continue_training = True
        if result.fas > self.best_fas:
            self.best_fas = result.fas
            if self.save_path is not None:
                self.model.save(os.path.join(self.save_path, "best_fas_model"))
                if vec_normalize is not None:
                    vec_normalize.save(os.path.join(self.save_path, BEST_FAS_VEC_NORMALIZE))
            if self.callback_on_new_best is not None:
                continue_training = self.callback_on_new_best.on_step()
        if self.callback is not None:
            continue_training = continue_training and self._on_event()
        self.logger.dump(self.num_timesteps)
        return continue_training

    def _on_training_end(self) -> None:
        if not self.evaluations_fas:
            warnings.warn(
                f"FASEvalCallback never evaluated: training ended after {self.num_timesteps - self._last_eval_timesteps} "
                f"steps, fewer than eval_freq={self.eval_freq}, so no FAS was measured and no best_fas_model.zip was "
                "written. Give a smaller eval_freq or a larger budget.",
                stacklevel=2,
            )
