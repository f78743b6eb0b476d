"""
Reproduce the paper side by side: SRL-J, SAC-J, chunked SAC and online planning on one env, FAS for each.

Every run trains with the paper's settings for a budget in primitive steps, evaluates every ``--eval-freq``
primitive steps at its training J and at ASL 1 (10 deterministic episodes: the learning curve), and both the
final model (the one ``learn()`` returns) and the checkpoint with the best return at J are evaluated for FAS
(16 ASLs x 10 episodes). One JSON per run under ``--out``; finished runs are skipped. Every
``--checkpoint-every`` primitive steps a run saves a checkpoint (model, replay buffer, learning curve, best
checkpoint; benchmarks/checkpoints.py) under ``--checkpoint-dir``; the same command started again resumes each
unfinished run from its last checkpoint, and its JSON says where (``resumed_at``). A run is trained by one process at
a time: two invocations of one grid (two terminals, two machines sharing ``--out`` and ``--checkpoint-dir``) divide its
runs between them, each skipping those the other holds. ``--jobs`` runs that many runs side by side, each with
``--threads`` torch threads (default one), with glibc told to keep freed memory (``MALLOC_TUNING``, docs/performance.md).
Each JSON records the resolved configuration of the model (``config``: every constructor argument with its value),
the package version, the git commit and the CPU of each sitting. ``--env-kwargs KEY:VALUE`` makes every env of the runs
(training, evaluations, FAS) with those ``gymnasium.make`` arguments, recorded in each JSON. A run trained in full is
checkpointed before its FAS evaluations, so that a stop during them leaves only the evaluations to do. SIGTERM is
treated as Ctrl-C: the runs stop (to resume from their checkpoints) and the command exits with status 130.

    python benchmarks/reproduce.py run --env Pendulum-v1 --algos srl sac --js 2 4 8 16 --seeds 0 1 2 --jobs 2
    python benchmarks/reproduce.py run --env Pendulum-v1 --algos chunked --js 16 --planning-js 16 --seeds 0 1 2
    python benchmarks/reproduce.py summary --out benchmarks/results/Pendulum-v1

Algorithms: ``srl`` (SRL-J), ``latent`` (latent SRL-J, the policy ``"LatentMlpSequencePolicy"``), ``sac`` (SAC-J:
SAC with its action repeated J times; J=1 is SAC), ``sacr`` (SAC-R-J: SAC trained with each action held for a number
of steps drawn uniformly from 1..J per decision, evaluated like SAC-J), ``chunked`` (SB3 SAC whose action is the
whole J-action chunk, open loop).
``--planning-js``: after an SRL-J run, also evaluate online planning with that run's own model. In the
background: ``nohup python benchmarks/reproduce.py run ... > run.log 2>&1 &`` (progress in ``--out``/progress.log).
"""

import argparse
import enum
import importlib.util
import inspect
import json
import os
import platform
import signal
import subprocess
import sys
import time
import warnings
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env

from sb3_srl.common.registry import BY_NAME
from sb3_srl.common.utils import (
    add_env_kwargs_argument,
    check_env_id,
    check_writable_folder,
    make_env_with_kwargs,
    non_negative_int_arg,
    positive_int_arg,
)

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from checkpoints import delete_checkpoints, latest_checkpoint, run_lock, save_checkpoint
from grid import GridProgress, import_ray, progress_message, run_local, run_ray
from malloc_tuning import MALLOC_TUNING, malloc_setting
from paper_numbers import PAPER_BUDGETS, PAPER_FAS

#: The package's algorithms (its registry), latent SRL (SRL's latent policy) and the SAC-based rows
ALGOS = (*BY_NAME, "latent", "sac", "sacr", "chunked")
#: The algorithms that are SRL, by their policy
SRL_POLICIES = {"srl": "MlpSequencePolicy", "latent": "LatentMlpSequencePolicy"}
#: Primitive steps between the checkpoints of runs of 100k steps and more (``--checkpoint-every``)
DEFAULT_CHECKPOINT_EVERY = 20_000
#: Primitive steps between two progress reports of a run to the grid's bar (evaluations report too)
REPORT_EVERY = 1_000
LABELS = {
    "srl": "SRL",
    "latent": "latent SRL",
    "sac": "SAC",
    "sacr": "SAC-R",
    "chunked": "chunked SAC",
    "planning": "online planning",
    "latent-planning": "online planning, latent SRL",
    "temporl": "TempoRL",
    "gpm": "GPM",
}
ORDER = [
    "srl-trained",
    "srl",
    "latent",
    "sac",
    "sacr",
    "chunked",
    "temporl",
    "gpm",
    "planning-trained",
    "planning",
    "latent-planning",
]


@dataclass(frozen=True)
class RunSpec:
    """One training run."""

    env_id: str
    algo: str
    j: int
    seed: int
    budget: int
    learning_starts: int
    eval_freq: int
    eval_episodes: int
    fas_episodes: int
    planning: bool
    out: str
    srl_kwargs: dict = field(default_factory=dict)
    precision: str = "fp32"
    checkpoint_every: int = 0
    checkpoint_dir: str | None = None
    torch_threads: int = 1
    #: Keyword arguments for ``gymnasium.make`` of every env of the run: training, each evaluation, the FAS
    env_kwargs: dict = field(default_factory=dict)

    def make_env(self, seed: int) -> Any:
        """:return: One env of the run (a VecEnv of one, as SB3 makes it), made with the run's ``env_kwargs``"""
        return make_vec_env(self.env_id, n_envs=1, seed=seed, env_kwargs=self.env_kwargs)

    @property
    def planning_algo(self) -> str:
        """The name of the online-planning rows of an SRL run."""
        return "planning" if self.algo == "srl" else f"{self.algo}-planning"

    @property
    def checkpoints(self) -> str:
        """The run's checkpoint folder."""
        return os.path.join(self.checkpoint_dir or os.path.join(self.out, "models"), self.name, "checkpoints")

    @property
    def name(self) -> str:
        return f"{self.algo}-{self.j}{run_tag(asdict(self))}-s{self.seed}"

    def path(self, algo: str | None = None) -> str:
        return os.path.join(self.out, f"{algo or self.algo}-{self.j}{run_tag(asdict(self))}-s{self.seed}.json")

    def finished(self) -> list[str] | None:
        """:return: The run's JSONs if all are written (the online-planning rows' too, if it has them), else None"""
        paths = [self.path()] + ([self.path(self.planning_algo)] if self.planning else [])
        return paths if all(os.path.isfile(path) for path in paths) else None


def run_tag(record: dict) -> str:
    """
    :param record: A run's spec or JSON record
    :return: What sets its files and table row apart from the paper's settings: ``-h32`` for ``train_seq_len=32``,
        ``-bptm`` for ``backprop_through_model=True``, ``-term`` for ``termination_model=True``, ``-bf16`` for
        ``precision="bf16"``
    """
    precision = record.get("precision", "fp32")
    return method_tag(record) + ("" if precision == "fp32" else f"-{precision}")


def settings(record: dict) -> dict:
    """
    :param record: A run's spec or JSON record
    :return: Its model's settings: the resolved configuration (``config``) where the record has one, over the
        arguments given on the command line (``srl_kwargs``, all that records before ``config`` have)
    """
    return {**(record.get("srl_kwargs") or {}), **(record.get("config") or {})}


def method_tag(record: dict) -> str:
    """
    :param record: A run's spec or JSON record
    :return: The part of :func:`run_tag` that changes the method (not the precision): such rows get no paper FAS
    """
    srl_kwargs = settings(record)
    horizon = srl_kwargs.get("train_seq_len")
    # Records of the actor-loss candidates screened before 0.3 name theirs
    candidate = record.get("candidate")
    return (
        ("" if candidate is None else f"-{candidate}")
        + ("" if horizon is None else f"-h{horizon}")
        + ("-bptm" if srl_kwargs.get("backprop_through_model") else "")
        + ("-term" if srl_kwargs.get("termination_model") else "")
    )


def jsonable(value: Any) -> Any:
    """:return: ``value`` as JSON can hold it: classes by their import path, enums by value, devices as text"""
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, enum.Enum):
        return value.value
    if isinstance(value, (list, tuple)):
        return [jsonable(item) for item in value]
    if isinstance(value, dict):
        return {str(key): jsonable(item) for key, item in value.items()}
    if isinstance(value, type):
        return f"{value.__module__}.{value.__qualname__}"
    return str(value)


def resolved_config(model: Any) -> dict[str, Any]:
    """
    :param model: An SB3 model, as constructed
    :return: Every argument of its constructor (and of its bases' where it passes ``**kwargs`` on) with the value
        the model holds: defaults and resolutions included (``target_entropy``, a bf16 that fell back to fp32, ...)
    """
    names: list[str] = []
    for cls in type(model).__mro__:
        if "__init__" not in vars(cls):
            continue
        parameters = inspect.signature(vars(cls)["__init__"]).parameters
        names += [n for n, p in parameters.items() if p.kind not in (p.VAR_KEYWORD, p.VAR_POSITIONAL) and n not in names]
        if not any(p.kind == p.VAR_KEYWORD for p in parameters.values()):
            break
    # SB3 keeps these under other names
    attributes = {"stats_window_size": "_stats_window_size", "policy": "policy_class"}
    skipped = ("self", "env", "_init_setup_model")
    return {name: jsonable(getattr(model, attributes.get(name, name))) for name in names if name not in skipped}


def git_commit() -> str | None:
    """:return: The commit of the checkout this script runs from (``-dirty`` with uncommitted changes), or None"""
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    try:
        head = subprocess.run(["git", "-C", root, "rev-parse", "HEAD"], capture_output=True, text=True, timeout=30)
        if head.returncode != 0:
            return None
        status = subprocess.run(
            ["git", "-C", root, "status", "--porcelain", "--untracked-files=no"], capture_output=True, text=True, timeout=30
        )
    except (OSError, subprocess.TimeoutExpired):
        return None
    return head.stdout.strip() + ("-dirty" if status.stdout.strip() else "")


def versions() -> dict[str, str]:
    import gymnasium
    import stable_baselines3
    import torch

    import sb3_srl

    return {
        "python": platform.python_version(),
        "torch": torch.__version__,
        "stable_baselines3": stable_baselines3.__version__,
        "gymnasium": gymnasium.__version__,
        "numpy": np.__version__,
        "malloc": malloc_setting(),
        "sb3_srl": sb3_srl.__version__,
        "machine": machine(),
    }


def machine() -> str:
    """
    :return: The CPU as a run's speed and precision depend on it: ``AMD EPYC, x86_64, 2 cores, bf16 native
        (avx512_bf16)``; where bf16 is not native, ``bf16 emulated`` (a run asking bf16 trained in fp32)
    """
    model, flags = None, ""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                key, _, value = line.partition(":")
                if key.strip() == "model name" and model is None:
                    model = value.strip()
                elif key.strip() == "flags" and not flags:
                    flags = value
    except OSError:  # not Linux: the name Python knows
        pass
    native = [flag for flag in ("amx_bf16", "avx512_bf16") if flag in flags.split()]
    bf16 = f"bf16 native ({', '.join(native)})" if native else "bf16 emulated"
    return f"{model or platform.processor() or 'CPU'}, {platform.machine()}, {os.cpu_count()} cores, {bf16}"


class CurveCallback(BaseCallback):
    """
    Every ``eval_freq`` primitive steps, the mean return at the training J and at ASL 1 (the learning curve), and
    the checkpoint with the best return at J (the paper's selection).

    :param env_id: Gymnasium id of the evaluation env
    :param spec: The run
    :param per_decision: Primitive steps per model timestep (J for SAC-J and chunked SAC, else 1); None for SAC-R,
        whose decisions span a random number of them: it counts them from the wrapper's infos and stops the run
        at the budget
    :param as_policy: Turns the model into what FAS evaluates (chunked SAC: a ChunkedPolicy)
    :param run_dir: Folder of the best checkpoint (``best_model.zip``)
    :param state: The run's state from a checkpoint to resume from (None: a fresh run)
    :param report: Where the run puts its progress for the grid's bar and log (a queue), or None
    """

    def __init__(
        self,
        spec: "RunSpec",
        per_decision: int | None,
        as_policy: Callable[[Any], Any],
        run_dir: str,
        state: dict[str, Any] | None = None,
        report: Any = None,
    ):
        super().__init__()
        self.report = report
        self.spec = spec
        self.per_decision = per_decision
        self.as_policy = as_policy
        self.run_dir = run_dir
        state = state or {}
        self.curve: list[dict[str, float]] = state.get("curve", [])
        best = state.get("best")
        self.best: tuple[float, int] | None = None if best is None else (best[0], best[1])
        self.primitive_steps: int = state.get("primitive_steps", 0)
        self.train_time_before: float = state.get("train_wall_clock_s", 0.0)
        self.sittings: list[dict[str, Any]] = state.get("sittings", [])
        # The CPU of each sitting: a run resumed on another machine can have trained parts at another precision
        self.sittings.append({"from_step": self.primitive_steps, "commit": git_commit(), "machine": machine()})
        self.checkpoints_done = self.primitive_steps // spec.checkpoint_every if spec.checkpoint_every else 0
        self.reported = self.primitive_steps
        self.eval_env: Any = None
        self.start = time.perf_counter()

    def _on_training_start(self) -> None:
        self.eval_env = self.spec.make_env(self.spec.seed + 10_000)
        self.start = time.perf_counter()
        self._report(self.primitive_steps, resumed=self.primitive_steps > 0)

    def _report(self, step: int, resumed: bool = False, evaluation: dict[str, float] | None = None) -> None:
        if self.report is None:
            return
        try:
            self.report.put(progress_message(self.spec.name, step, resumed, evaluation))
        except Exception as error:  # the bar is not worth a run: one that lost its driver's queue trains on
            warnings.warn(f"{self.spec.name}: its progress no longer reaches the grid's bar ({error!r}); it trains on")
            self.report = None
        self.reported = step

    @property
    def train_time(self) -> float:
        """Seconds of training over every sitting of the run (evaluations of the learning curve included)."""
        return self.train_time_before + time.perf_counter() - self.start

    def _on_step(self) -> bool:
        if self.per_decision is None:
            self.primitive_steps += sum(int(info["n_primitive_steps"]) for info in self.locals["infos"])
        else:
            self.primitive_steps = self.num_timesteps * self.per_decision
        step = self.primitive_steps
        # Once per eval_freq primitive steps, also when a decision spans several of them
        if step // self.spec.eval_freq > len(self.curve):
            self.evaluate(step)
        elif step - self.reported >= REPORT_EVERY:
            self._report(step)
        every = self.spec.checkpoint_every
        if every and step < self.spec.budget and step // every > self.checkpoints_done:
            self.checkpoints_done = step // every
            save_checkpoint(self.spec.checkpoints, self.model, self.state(), os.path.join(self.run_dir, "best_model.zip"))
        return step < self.spec.budget

    def state(self, train_time: float | None = None) -> dict[str, Any]:
        """
        :param train_time: The training time to record (default: up to now)
        :return: The run's state for a checkpoint: steps, learning curve, best return, training time, sittings
        """
        return {
            "primitive_steps": self.primitive_steps,
            "curve": self.curve,
            "best": self.best,
            "train_wall_clock_s": self.train_time if train_time is None else train_time,
            "sittings": self.sittings,
        }

    def evaluate(self, step: int) -> None:
        from sb3_srl.fas import run_episodes

        policy = self.as_policy(self.model)
        returns = {
            k: float(np.mean(run_episodes(policy, self.eval_env, k, self.spec.eval_episodes, seed=self.spec.seed + 10_000)[0]))
            for k in sorted({self.spec.j, 1})
        }
        self.curve.append({"step": step, "return_at_j": returns[self.spec.j], "return_at_asl1": returns[1]})
        if self.best is None or returns[self.spec.j] > self.best[0]:
            self.best = (returns[self.spec.j], step)
            self.model.save(os.path.join(self.run_dir, "best_model"))
        j = self.spec.j
        evaluation = {f"return at J={j}": returns[j], "at ASL 1": returns[1]} if j > 1 else {"return": returns[1]}
        self._report(step, evaluation=evaluation)

    def _on_training_end(self) -> None:
        self.eval_env.close()


def make_model(spec: RunSpec) -> tuple[Any, Any, Any, int | None]:
    """
    The model a run trains, as constructed (before any checkpoint is loaded).

    :param spec: The run
    :return: The model, the env it trains on (wrapped for SAC-J, SAC-R and chunked SAC), the plain env of primitive
        steps, and the primitive steps per model timestep (J for SAC-J and chunked SAC, 1 for the others; None for
        SAC-R, whose decisions span 1..J steps)
    """
    from sb3_srl import GPM, SRL, SequenceVecWrapper, TempoRL
    from sb3_srl.baselines import ChunkReplayBuffer, MixedPrecisionSAC, RandomFrameSkip

    venv = spec.make_env(spec.seed)
    if spec.algo == "sac" and spec.j > 1:
        env = SequenceVecWrapper(venv, steps_per_decision=spec.j, mode="repeat")
    elif spec.algo == "sacr":
        env = RandomFrameSkip(venv, max_steps=spec.j, seed=spec.seed)
    elif spec.algo == "chunked":
        env = SequenceVecWrapper(venv, steps_per_decision=spec.j, mode="sequence")
    else:
        env = venv
    # SAC-J and chunked SAC take one VecEnv step per decision: their counters run in decisions; SAC-R's decisions
    # span 1..J steps, so its callback counts them (and stops the run at the budget)
    per_decision: int | None = {"sac": spec.j, "chunked": spec.j, "sacr": None}.get(spec.algo, 1)
    if spec.algo in SRL_POLICIES:
        model = SRL(
            SRL_POLICIES[spec.algo],
            env,
            seq_len=spec.j,
            learning_starts=spec.learning_starts,
            seed=spec.seed,
            precision=spec.precision,
            **spec.srl_kwargs,
        )
    elif spec.algo == "temporl":
        # J is TempoRL's longest repeat; it acts on every primitive step (fp32: it has no precision option)
        model = TempoRL("MlpPolicy", env, max_skip=spec.j, learning_starts=spec.learning_starts, seed=spec.seed)
    elif spec.algo == "gpm":
        # J is GPM's plan length; its defaults are the authors' Pendulum configuration (fp32: no precision option)
        model = GPM("MlpPolicy", env, plan_length=spec.j, learning_starts=spec.learning_starts, seed=spec.seed)
    else:
        kwargs: dict[str, Any] = {}
        if spec.algo == "chunked":
            kwargs = dict(replay_buffer_class=ChunkReplayBuffer, replay_buffer_kwargs=dict(gamma=0.99))
        # SAC-R's decisions average (J + 1) / 2 primitive steps
        steps_per_decision = (spec.j + 1) / 2 if per_decision is None else per_decision
        # SB3 SAC itself at fp32 (tests/test_precision.py), with the same precision option as SRL
        model = MixedPrecisionSAC(
            "MlpPolicy",
            env,
            learning_starts=round(spec.learning_starts / steps_per_decision),
            seed=spec.seed,
            precision=spec.precision,
            **kwargs,
        )

    return model, env, venv, per_decision


def train_and_evaluate(spec: RunSpec, command: str | None = None, report: Any = None) -> list[str]:
    """
    Train one run (from its last checkpoint, if it has one); evaluate FAS of the model ``learn()`` returned and of
    the best checkpoint; write its JSONs; delete its checkpoints. The run is held for this process meanwhile
    (:func:`checkpoints.run_lock`), and one that another process finished while this one waited is not trained again.

    :param spec: The run
    :param command: The command line to record (default: this process's)
    :param report: Where the run puts its progress (the grid's queue: :func:`grid.progress_message`), or None
    :return: The JSONs written (or found written)
    :raises checkpoints.RunInProgress: Another process is training the run
    """
    with run_lock(os.path.dirname(spec.checkpoints)):
        return spec.finished() or _train_and_evaluate(spec, command, report)


def _train_and_evaluate(spec: RunSpec, command: str | None, report: Any) -> list[str]:
    """:func:`train_and_evaluate`'s work, with the run held."""
    import shutil

    import torch as th

    from sb3_srl import evaluate_fas
    from sb3_srl.baselines import ChunkedPolicy, OnlinePlanningPolicy
    from sb3_srl.gpm import evaluate_own_replanning
    from sb3_srl.temporl import evaluate_own_repeats

    th.set_num_threads(spec.torch_threads)
    run_dir = os.path.join(spec.out, "models", spec.name)
    os.makedirs(run_dir, exist_ok=True)
    model, env, venv, per_decision = make_model(spec)

    def as_policy(m: Any) -> Any:
        return ChunkedPolicy(m, venv.action_space) if spec.algo == "chunked" else m

    config = resolved_config(model)
    checkpoint = latest_checkpoint(spec.checkpoints)
    state = None
    if checkpoint is not None:
        folder, state = checkpoint
        model = type(model).load(os.path.join(folder, "model.zip"), env=env, device=model.device)
        model.load_replay_buffer(os.path.join(folder, "replay_buffer.pkl"))
        if os.path.isfile(os.path.join(folder, "best_model.zip")):
            shutil.copy2(os.path.join(folder, "best_model.zip"), os.path.join(run_dir, "best_model.zip"))
    curve = CurveCallback(spec, per_decision, as_policy, run_dir, state, report)
    if state is not None and state["primitive_steps"] >= spec.budget:
        # Trained in full in an earlier sitting, stopped during its evaluations: only those are left to do
        train_time = curve.train_time_before
    else:
        # SAC-R: an upper bound (every decision is at least one step); its callback stops the run at the budget
        model.learn(
            spec.budget // (per_decision or 1) - model.num_timesteps, callback=curve, reset_num_timesteps=state is None
        )
        train_time = curve.train_time
        if spec.checkpoint_every:
            # The trained model kept before the FAS evaluations, so that a stop during them does not lose it
            save_checkpoint(spec.checkpoints, model, curve.state(train_time), os.path.join(run_dir, "best_model.zip"))
    model.save(os.path.join(run_dir, "final_model"))

    def fas_of(m: Any, planning: bool) -> dict[str, Any]:
        eval_env = spec.make_env(1000 + spec.seed)
        result = evaluate_fas(
            OnlinePlanningPolicy(m) if planning else as_policy(m),
            eval_env,
            n_eval_episodes=spec.fas_episodes,
            env_id=spec.env_id,
            seed=1000 + spec.seed,
        )
        eval_env.close()
        return {"fas": result.fas, "mean_returns": result.mean_returns, "std_returns": result.std_returns, "asls": result.asls}

    assert curve.best is not None
    best = type(model).load(os.path.join(run_dir, "best_model.zip"), device="cpu")

    def acting_alone(final: Any, best: Any) -> dict[str, Any]:
        """
        TempoRL with its own repeat lengths (the paper's table A.13), GPM with its own replanning; final model and
        best checkpoint (nothing for the other algorithms, which FAS evaluates as they act).
        """
        if spec.algo not in ("temporl", "gpm"):
            return {}
        key, evaluate = (
            ("own_repeats", evaluate_own_repeats) if spec.algo == "temporl" else ("own_replanning", evaluate_own_replanning)
        )
        results = {}
        for name, m in (("final", final), ("best", best)):
            eval_env = spec.make_env(1000 + spec.seed)
            results[f"{key}_{name}"] = evaluate(m, eval_env, spec.fas_episodes)
            eval_env.close()
        return results

    written = []
    for algo, planning in [(spec.algo, False)] + ([(spec.planning_algo, True)] if spec.planning else []):
        start = time.perf_counter()
        final, best_result = fas_of(model, planning), fas_of(best, planning)
        record = {
            **{k: v for k, v in asdict(spec).items() if k not in ("out", "planning", "checkpoint_dir")},
            "algo": algo,
            "config": config,
            # What trained: "bf16" asked for falls back to fp32 where the CPU has no native bf16
            "trained_precision": getattr(model, "precision", "fp32"),
            "fas_final": final["fas"],
            "fas_best": best_result["fas"],
            "asls": final["asls"],
            "mean_returns_final": final["mean_returns"],
            "std_returns_final": final["std_returns"],
            "mean_returns_best": best_result["mean_returns"],
            "std_returns_best": best_result["std_returns"],
            "best_step": curve.best[1],
            "best_eval_return_at_j": curve.best[0],
            "curve": curve.curve,
            "train_wall_clock_s": train_time,
            "train_primitive_steps_per_s": spec.budget / train_time,
            "fas_eval_wall_clock_s": time.perf_counter() - start,
            **acting_alone(model, best),
            "torch_threads": th.get_num_threads(),
            "resumed_at": [sitting["from_step"] for sitting in curve.sittings[1:]],
            "sittings": curve.sittings,
            "versions": versions(),
            "command": command or " ".join([sys.executable, *sys.argv]),
        }
        path = spec.path(algo)
        with open(path + ".tmp", "w") as f:
            json.dump(record, f, indent=1)
        os.replace(path + ".tmp", path)  # a run is finished only once its JSON is complete
        written.append(path)
    env.close()
    delete_checkpoints(spec.checkpoints)
    return written


def seeds(n: int) -> str:
    """:return: ``1 seed``, ``3 seeds``: a legend's count of the runs behind a row"""
    return f"{n} seed" if n == 1 else f"{n} seeds"


def label(record: dict) -> str:
    """
    :param record: A run's JSON record
    :return: The table's name for it: ``SRL-16`` for the trained actor (the paper's policy), ``SRL-16, actor
        average`` for the same run acting with its average (``actor_ema_tau``), ``SAC`` for SAC-1
    """
    algo, j = record["algo"], record["j"]
    srl_kwargs = settings(record)
    averaged = algo in ("srl", "planning") and srl_kwargs.get("actor_ema_tau") is not None
    horizon = srl_kwargs.get("train_seq_len")
    precision = record.get("precision", "fp32")
    name = "SAC" if (algo, j) == ("sac", 1) else f"{LABELS[algo.removesuffix('-trained')]}-{j}"
    if algo == "temporl":
        name = f"TempoRL (repeats up to {j}), forced ASL"
    return (
        name
        + ("" if record.get("candidate") is None else f", candidate {record['candidate']}")
        + ("" if horizon is None else f", trained on {horizon}")
        + (", through the model" if srl_kwargs.get("backprop_through_model") else "")
        + (", termination model" if srl_kwargs.get("termination_model") else "")
        + (", actor average" if averaged else "")
        + ("" if precision == "fp32" else f", {precision}")
    )


def run(args: argparse.Namespace) -> None:

    budget = args.budget or PAPER_BUDGETS.get(args.env)
    if budget is None:
        raise SystemExit(f"No default budget for {args.env}: give --budget.")
    learning_starts = (
        args.learning_starts if args.learning_starts is not None else (1000 if args.env == "Pendulum-v1" else 10_000)
    )
    eval_freq = args.eval_freq or (2500 if args.env in ("Pendulum-v1", "LunarLanderContinuous-v3") else 5000)
    if eval_freq > budget:
        # The best checkpoint and the learning curve need one evaluation at least
        raise SystemExit(
            f"--eval-freq {eval_freq} is more than the budget of {budget} steps: no evaluation would run. "
            "Give a smaller --eval-freq or a larger --budget."
        )
    out = args.out or os.path.join("benchmarks", "results", args.env)
    os.makedirs(out, exist_ok=True)
    checkpoint_every = args.checkpoint_every
    if checkpoint_every is None:
        # Long runs checkpoint by default, often enough that a killed run loses minutes, not hours
        checkpoint_every = DEFAULT_CHECKPOINT_EVERY if budget >= 100_000 else 0
    env_kwargs = dict(args.env_kwargs or [])
    specs = []
    # The default written out, so that a record says which loss it ran whatever the default was when it ran
    # (records without the key ran the paper's loss, the default until then)
    from sb3_srl import SRL

    default_termination = inspect.signature(SRL).parameters["termination_model"].default
    srl_kwargs = {"termination_model": default_termination, **args.srl_kwargs}
    for algo in args.algos:
        for j in args.js:
            if algo in ("srl", "latent", "sacr", "chunked") and j == 1:
                continue  # as in the paper: SRL-J and chunks for J >= 2
            for seed in args.seeds:
                specs.append(
                    RunSpec(
                        args.env,
                        algo,
                        j,
                        seed,
                        budget,
                        learning_starts,
                        eval_freq,
                        args.eval_episodes,
                        args.fas_episodes,
                        algo in SRL_POLICIES and j in args.planning_js,
                        out,
                        srl_kwargs if algo in SRL_POLICIES else {},
                        args.precision,
                        checkpoint_every,
                        args.checkpoint_dir,
                        args.threads,
                        env_kwargs,
                    )
                )
    for spec in specs:
        for path in spec.finished() or []:
            with open(path) as f:
                recorded = json.load(f).get("env_kwargs") or {}
            if recorded != spec.env_kwargs:
                raise SystemExit(
                    f"{path} was trained with env keyword arguments {recorded}, not {spec.env_kwargs}: give this grid "
                    "another --out, so that its runs are not taken for that one's."
                )
    todo = [spec for spec in specs if spec.finished() is None]
    # Longest first (SRL with long sequences), so that parallel jobs finish together
    todo.sort(key=lambda s: (s.algo not in SRL_POLICIES, -s.j if s.algo in SRL_POLICIES else s.j))
    where = f"{args.jobs} at a time" if args.ray is None else f"as Ray tasks ({args.ray})"
    print(f"{len(specs)} runs, {len(specs) - len(todo)} already finished, {len(todo)} to do, {where} -> {out}")
    for spec in todo:
        checkpoint = latest_checkpoint(spec.checkpoints)
        if checkpoint is not None:
            steps = checkpoint[1]["primitive_steps"]
            if steps >= spec.budget:
                print(f"  {spec.name} was trained in full ({steps:,} steps): its FAS evaluations are left to do")
            else:
                print(f"  {spec.name} resumes from its checkpoint at {steps:,} of {spec.budget:,} steps")
    for key, value in MALLOC_TUNING.items():
        # Unless the caller's environment sets them; the spawned workers are fresh interpreters that read it at start
        os.environ.setdefault(key, value)

    def progress(slots: int) -> GridProgress:
        budgets = {spec.name: spec.budget for spec in todo}
        desc = f"{args.env}, {len(todo)} run{'s' * (len(todo) != 1)}"
        return GridProgress(budgets, slots, os.path.join(out, "progress.log"), desc)

    if args.ray is None:
        failed = run_local(train_and_evaluate, todo, args.jobs, progress(args.jobs))
    else:
        failed = run_ray(train_and_evaluate, todo, None if args.ray == "local" else args.ray, progress)
    if any(name.endswith(".json") for name in os.listdir(out)):
        summary(argparse.Namespace(out=out))
    if failed:
        print(f"{failed} of {len(todo)} runs failed (progress.log says which and why).", file=sys.stderr)
        raise SystemExit(min(failed, 100))


#: What every run's JSON holds, for the summary and the table
RECORD_KEYS = ("env_id", "algo", "j", "seed", "budget", "fas_final", "fas_best", "asls", "mean_returns_final", "curve")


def read_records(folder: str) -> tuple[list[str], list[dict[str, Any]]]:
    """
    :param folder: A results folder
    :return: The names of its runs' JSON files and their records, sorted by name; a file that is not JSON or not a
        run's record (another tool's, a hand edit) is skipped with a warning naming it
    """
    names, records = [], []
    for name in sorted(os.listdir(folder)):
        if not name.endswith(".json"):
            continue
        path = os.path.join(folder, name)
        try:
            with open(path) as f:
                record = json.load(f)
        except (OSError, ValueError) as error:
            warnings.warn(f"Skipping {path}: not a readable JSON file ({error}).", stacklevel=2)
            continue
        missing = [key for key in RECORD_KEYS if key not in record] if isinstance(record, dict) else list(RECORD_KEYS)
        if missing:
            warnings.warn(f"Skipping {path}: not a run's record of reproduce.py (no {', '.join(missing)}).", stacklevel=2)
            continue
        names.append(name)
        records.append(record)
    return names, records


def summary(args: argparse.Namespace) -> None:
    """Table (mean +- population std over seeds), FAS-vs-ASL plot and learning curves of the finished runs in ``args.out``."""
    if not os.path.isdir(args.out):
        raise SystemExit(f"--out {args.out}: no such folder (the --out of a reproduce.py run).")
    names, records = read_records(args.out)
    if not records:
        raise SystemExit(f"No finished runs in {args.out}.")
    env_id = records[0]["env_id"]
    groups: dict[tuple[str, int, str], list[dict]] = {}
    for r in records:
        groups.setdefault((r["algo"], r["j"], run_tag(r)), []).append(r)
    order = sorted(groups, key=lambda key: (ORDER.index(key[0]), key[1], key[2]))
    paper = PAPER_FAS.get(env_id, {})
    columns = [
        "J",
        "seeds",
        "FAS, final model",
        "FAS, best checkpoint",
        "paper FAS",
        "final: return at ASL 1",
        "final: return at ASL 30",
        "return at J from budget/3 on",
        "train s/run",
    ]
    lines = [f"| {env_id} | " + " | ".join(columns) + " |", "|" + " --- |" * (len(columns) + 1)]
    for algo, j, tag in order:
        rs = groups[(algo, j, tag)]
        final, best = np.array([r["fas_final"] for r in rs]), np.array([r["fas_best"] for r in rs])
        returns = np.array([r["mean_returns_final"] for r in rs])
        # The learning curve's level and swing, every seed's evaluations pooled: it separates training effects
        # from the draw of where the last evaluation lands
        late = np.array([c["return_at_j"] for r in rs for c in r["curve"] if c["step"] >= r["budget"] / 3])
        # bf16 is the paper's method at another precision (docs/results.md), so it keeps the paper's column
        paper_value = None if method_tag(rs[0]) else paper.get((algo.removesuffix("-trained"), j))
        cells = [
            label(rs[0]),
            str(j),
            str(len(rs)),
            f"{final.mean():.2f} +- {final.std(ddof=0):.2f}",
            f"{best.mean():.2f} +- {best.std(ddof=0):.2f}",
            "" if paper_value is None else f"{paper_value:.2f}",
            f"{returns[:, 0].mean():.0f}",
            f"{returns[:, -1].mean():.0f}",
            f"{late.mean():.0f} +- {late.std(ddof=0):.0f}",
            f"{np.mean([r['train_wall_clock_s'] for r in rs]):.0f}",
        ]
        lines.append("| " + " | ".join(cells) + " |")
    table = "\n".join(lines)
    print(table)
    runs = [name.removesuffix(".json") for name in names]

    def setting(get: Callable[[dict], Any]) -> str:
        # One value for the folder, or each value with its runs where they differ (runs of several invocations)
        by_value: dict[str, list[str]] = {}
        for run, record in zip(runs, records):
            by_value.setdefault(str(get(record)), []).append(run)
        if len(by_value) == 1:
            return next(iter(by_value))
        return "; ".join(f"{value} ({', '.join(value_runs)})" for value, value_runs in by_value.items())

    footer = (
        f"\nBudget {setting(lambda r: r['budget'])} primitive steps, learning_starts "
        f"{setting(lambda r: r['learning_starts'])}, evaluation every {setting(lambda r: r['eval_freq'])} steps "
        f"({setting(lambda r: r['eval_episodes'])} episodes, at the training J and at ASL 1); FAS of the model learn() "
        "returned and of the checkpoint with the best evaluation return at J "
        f"({setting(lambda r: r['fas_episodes'])} episodes per ASL); mean +- population std over seeds; the return at J "
        "of every evaluation from a third of the budget, all seeds pooled, mean +- std. torch threads per run: "
        f"{setting(lambda r: r['torch_threads'])}. Env keyword arguments: {setting(lambda r: r.get('env_kwargs') or 'none')}. "
        f"Machine: {setting(lambda r: r['versions']['machine'])}; torch "
        f"{setting(lambda r: r['versions']['torch'])}, SB3 {setting(lambda r: r['versions']['stable_baselines3'])}.\n"
    )
    with open(os.path.join(args.out, "summary.md"), "w") as f:
        f.write(table + "\n" + footer)
    plot(groups, order, env_id, os.path.join(args.out, "fas_vs_asl.png"))
    plot_curves(groups, order, env_id, os.path.join(args.out, "learning_curves.png"))
    print(footer)


def plot(groups: dict, order: list, env_id: str, path: str) -> None:
    from sb3_srl.fas.plotting import Curve, plot_fas_curves

    curves = []
    for key in order:
        rs = groups[key]
        returns = np.array([r["mean_returns_final"] for r in rs])
        name = f"{label(rs[0])} (final FAS {np.mean([r['fas_final'] for r in rs]):.2f}, {seeds(len(rs))})"
        curves.append(Curve(name, rs[0]["asls"], returns.mean(axis=0), returns.std(axis=0)))
    plot_fas_curves(curves, f"{env_id}: final models, return vs. decision interval (mean +- std over seeds)", path)


def plot_curves(groups: dict, order: list, env_id: str, path: str) -> None:
    """Learning curves: return at the training J (and at ASL 1) vs primitive steps, mean +- std over seeds."""
    from sb3_srl.fas.plotting import LearningCurve, plot_learning_curves

    curves = []
    for key in order:
        if "planning" in key[0]:
            continue  # online planning is evaluated only at the end
        rs = groups[key]
        n = min(len(r["curve"]) for r in rs)
        steps = [p["step"] for p in rs[0]["curve"][:n]]
        at_j = np.array([[p["return_at_j"] for p in r["curve"][:n]] for r in rs])
        at_1 = np.array([[p["return_at_asl1"] for p in r["curve"][:n]] for r in rs])
        curves.append(
            LearningCurve(
                f"{label(rs[0])} ({seeds(len(rs))})",
                steps,
                at_j.mean(axis=0),
                at_j.std(axis=0),
                at_1.mean(axis=0),
                at_1.std(axis=0),
            )
        )
    # Rows may have different numbers of seeds: each legend entry says its own
    plot_learning_curves(curves, f"{env_id}: learning curves (mean +- std over seeds)", path)


def default_config(record: dict[str, Any], cache: dict[str, Any] = {}) -> dict[str, Any]:  # noqa: B006 (a cache)
    """
    :param record: A run's JSON record
    :return: The resolved configuration the harness builds today for a run of its env (and env arguments), algorithm,
        J and learning_starts with nothing else asked for: the default a cell of the paper's table admits
    """
    from sb3_srl import SRL

    key = json.dumps(
        [record["env_id"], record.get("env_kwargs") or {}, record["algo"], record["j"], record["learning_starts"]]
    )
    if key not in cache:
        termination = {"termination_model": inspect.signature(SRL).parameters["termination_model"].default}
        spec = RunSpec(
            env_id=record["env_id"],
            algo=record["algo"],
            j=record["j"],
            seed=0,
            budget=record["budget"],
            learning_starts=record["learning_starts"],
            eval_freq=record["budget"],
            eval_episodes=1,
            fas_episodes=1,
            planning=False,
            out="",
            srl_kwargs=termination if record["algo"] in SRL_POLICIES else {},
            env_kwargs=record.get("env_kwargs") or {},
        )
        model, env, _, _ = make_model(spec)
        cache[key] = resolved_config(model)
        env.close()
    return cache[key]


def table(args: argparse.Namespace) -> None:
    """The paper's table from every run under ``args.results`` (paper_table.py): printed; ``--write``: into the docs."""
    import paper_table

    rows = paper_table.collect(paper_table.results_records(args.results, read_records), default_config)
    text, line = paper_table.markdown(rows), paper_table.summary_line(rows)
    print(text + "\n\n" + line)
    if args.plot is not None:
        paper_table.plot(rows, args.plot)
        print(f"Wrote {args.plot}")
    if args.write:
        root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
        for name, what in DOCUMENTS:
            path = os.path.join(root, name)
            with open(path) as f:
                document = f.read()
            markers, content = (paper_table.TABLE_MARKERS, text) if what == "table" else (paper_table.LINE_MARKERS, line)
            with open(path, "w") as f:
                f.write(paper_table.replace_between(document, markers, content))
            print(f"Wrote the {what} into {name}")


#: Where ``table --write`` puts the table, and the README its summary line
DOCUMENTS = (("docs/results.md", "table"), ("docs/srl.md", "table"), ("README.md", "line"))


def check_srl_kwargs(parser: argparse.ArgumentParser, srl_kwargs: Any) -> None:
    """
    ``--srl-kwargs`` before any run starts: a JSON object of arguments SRL takes, rather than the same TypeError from
    every run of the grid.

    :param parser: The ``run`` parser, for the usage error
    :param srl_kwargs: The parsed JSON
    """
    from sb3_srl import SRL

    if not isinstance(srl_kwargs, dict):
        parser.error(f"--srl-kwargs takes a JSON object of SRL arguments, e.g. '{{\"policy_delay\": 2}}'; got {srl_kwargs!r}")
    # What the harness sets for each run, and the option that sets it
    own = {"policy": "--algos", "env": "--env", "seq_len": "--js", "seed": "--seeds"}
    own.update(learning_starts="--learning-starts", precision="--precision")
    clashes = sorted(set(srl_kwargs) & set(own))
    if clashes:
        parser.error(f"--srl-kwargs: {', '.join(f'{name} is set by {own[name]}' for name in clashes)}, not in --srl-kwargs")
    known = set(inspect.signature(SRL).parameters) - set(own) - {"args", "kwargs", "_init_setup_model"}
    unknown = sorted(set(srl_kwargs) - known)
    if unknown:
        parser.error(
            f"--srl-kwargs: {', '.join(unknown)} {'is not an argument' if len(unknown) == 1 else 'are not arguments'} of "
            f"SRL; those it takes: {', '.join(sorted(known))}"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("run", help="train and evaluate a grid of runs (resumable)")
    p.add_argument("--env", default="Pendulum-v1", help="Gymnasium env id (default: Pendulum-v1)")
    p.add_argument("--algos", nargs="+", choices=ALGOS, default=["srl", "sac"], help="(default: srl sac)")
    p.add_argument(
        "--js",
        nargs="+",
        type=positive_int_arg,
        default=[1, 2, 4, 8, 16],
        help="J values; SRL and chunked skip J=1 (default: 1 2 4 8 16)",
    )
    p.add_argument("--seeds", nargs="+", type=non_negative_int_arg, default=[0, 1, 2], help="(default: 0 1 2)")
    p.add_argument(
        "--planning-js", nargs="*", type=positive_int_arg, default=[], help="also evaluate online planning for SRL-J runs"
    )
    p.add_argument(
        "--budget", type=positive_int_arg, default=None, help="primitive steps per run (default: the paper's for the env)"
    )
    p.add_argument("--learning-starts", type=non_negative_int_arg, default=None, help="default: 1000 for Pendulum, else 10000")
    p.add_argument(
        "--eval-freq",
        type=positive_int_arg,
        default=None,
        help="primitive steps between learning-curve evaluations (default: 2500 for Pendulum and LunarLander, else 5000)",
    )
    p.add_argument(
        "--eval-episodes", type=positive_int_arg, default=10, help="episodes per learning-curve evaluation (default: 10)"
    )
    p.add_argument(
        "--fas-episodes", type=positive_int_arg, default=10, help="episodes per ASL in the FAS evaluations (default: 10)"
    )
    p.add_argument(
        "--precision", choices=["fp32", "bf16"], default="fp32", help="SRL's and SAC's matrix products (docs/performance.md)"
    )
    add_env_kwargs_argument(
        p,
        "keyword arguments for gymnasium.make of every env of the runs (training, evaluations, FAS), e.g. "
        "include_cfrc_ext_in_observation:False; recorded in each JSON",
    )
    p.add_argument("--jobs", type=positive_int_arg, default=2, help="runs side by side (default: 2)")
    p.add_argument(
        "--threads",
        type=positive_int_arg,
        default=1,
        help="torch threads per run (default: 1); --jobs x --threads at most the cores (a lone run: one per core, "
        "docs/performance.md)",
    )
    p.add_argument(
        "--srl-kwargs", type=json.loads, default={}, help="extra SRL arguments as JSON, e.g. '{\"policy_delay\": 2}'"
    )
    p.add_argument(
        "--checkpoint-every",
        type=non_negative_int_arg,
        default=None,
        help=f"primitive steps between checkpoints, 0: none (default {DEFAULT_CHECKPOINT_EVERY} for budgets of 100k and more)",
    )
    p.add_argument(
        "--checkpoint-dir", default=None, help="where runs keep their checkpoints (default: the results folder's models/)"
    )
    p.add_argument(
        "--ray",
        nargs="?",
        const="local",
        default=None,
        metavar="ADDRESS",
        help="every run a Ray task: alone, a local Ray instance on this machine's cores; 'auto' or an address, a cluster",
    )
    p.add_argument("--out", default=None, help="results folder (default: benchmarks/results/ENV)")
    s = sub.add_parser("summary", help="table and plot of the finished runs")
    s.add_argument("--out", required=True)
    t = sub.add_parser("table", help="the paper's table from every run's JSON under --results")
    t.add_argument("--results", default=os.path.join("benchmarks", "results"), help="(default: benchmarks/results)")
    t.add_argument(
        "--plot",
        nargs="?",
        const=os.path.join("benchmarks", "results", "paper_table.png"),
        default=None,
        help="also draw our FAS against the paper's (default path: benchmarks/results/paper_table.png)",
    )
    t.add_argument(
        "--write", action="store_true", help="put the table into docs/results.md and docs/srl.md, its line into the README"
    )
    args = parser.parse_args()
    if importlib.util.find_spec("matplotlib") is None:
        # The summary's plots come last, after hours of training: said now
        parser.error("the summary's plots need matplotlib: pip install 'sb3-srl[plots]'.")
    if args.command == "run":
        try:
            check_env_id(args.env)
            make_env_with_kwargs(args.env, dict(args.env_kwargs or [])).close()
        except ValueError as error:
            p.error(str(error))
        check_srl_kwargs(p, args.srl_kwargs)
        try:
            check_writable_folder(args.out or os.path.join("benchmarks", "results", args.env), "--out")
            if args.checkpoint_dir is not None:
                check_writable_folder(args.checkpoint_dir, "--checkpoint-dir")
        except ValueError as error:
            p.error(str(error))
        # Schedulers and `timeout` stop a job with SIGTERM: the same as Ctrl-C
        signal.signal(signal.SIGTERM, signal.default_int_handler)
        if args.ray is not None:
            import_ray()  # before anything else: without the extra, the install command at once
        run(args)
    elif args.command == "table":
        if not os.path.isdir(args.results):
            parser.error(f"--results {args.results}: no such folder")
        table(args)
    else:
        summary(args)


if __name__ == "__main__":
    # Through the module by name, so that what is sent to other processes refers to `reproduce`, not to `__main__`
    import reproduce

    reproduce.main()
