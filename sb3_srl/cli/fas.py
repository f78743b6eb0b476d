"""
``python -m sb3_srl.fas``: evaluate saved models side by side at every action-sequence length (ASL), print
a table, write JSON and CSV, and plot performance against ASL with the Frequency-Averaged Score (FAS).

Examples::

    python -m sb3_srl --save srl.zip && python -m sb3_srl.fas srl.zip --env Pendulum-v1
    python -m sb3_srl.fas srl.zip sac:sac.zip --env Pendulum-v1 --labels SRL-4 SAC
    python -m sb3_srl.fas logs/ --algo srl --env Pendulum-v1 --stochastic
"""

import argparse
import csv
import glob
import importlib.util
import json
import os
import sys
import warnings
import zipfile
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.vec_env import VecNormalize

from sb3_srl.common.chunks import chunk_length
from sb3_srl.common.registry import ALGORITHMS
from sb3_srl.common.registry import algorithm_classes as registered_classes
from sb3_srl.common.save_util import (
    check_saved_model,
    saved_baseline,
    saved_data,
    saved_policy_name,
)
from sb3_srl.common.utils import (
    add_env_kwargs_argument,
    check_env_id,
    check_writable_folder,
    help_text,
    make_env_with_kwargs,
    non_negative_int_arg,
    positive_int_arg,
    sigterm_as_interrupt,
)
from sb3_srl.fas.callbacks import BEST_FAS_VEC_NORMALIZE
from sb3_srl.fas.evaluation import (
    check_box_actions,
    check_env_spaces,
    evaluate_fas,
    make_eval_env,
    observation_normalizer,
    run_episodes,
)
from sb3_srl.fas.plotting import Curve, plot_fas_curves
from sb3_srl.fas.score import (
    DEFAULT_ASLS,
    FAS_CONSTANTS,
    NOT_THE_PAPERS_FAS,
    check_asls,
    fas_constants,
    warn_if_not_the_papers_span,
)
from sb3_srl.fas.sequence_wrapper import uniform_steps


def algorithm_classes() -> dict[str, type[BaseAlgorithm]]:
    """:return: The algorithms the CLI can load, by RL Zoo name: the package's (its registry), then SB3's and sb3-contrib's."""
    from sb3_contrib import ARS, TQC, TRPO, CrossQ, RecurrentPPO
    from stable_baselines3 import A2C, DDPG, PPO, SAC, TD3

    return {
        **registered_classes(),
        "sac": SAC,
        "td3": TD3,
        "ddpg": DDPG,
        "ppo": PPO,
        "a2c": A2C,
        "tqc": TQC,
        "crossq": CrossQ,
        "trpo": TRPO,
        "ars": ARS,
        "ppo_lstm": RecurrentPPO,
    }


@dataclass
class ModelSpec:
    """A model to evaluate: its label, algorithm name, zip file and the VecNormalize it was trained with (if any)."""

    label: str
    algo: str
    path: str
    vec_normalize: str | None = None
    #: Keyword arguments for ``gymnasium.make`` (an RL Zoo run's, updated by ``--env-kwargs``) and an RL Zoo run's
    #: ``env_wrapper``: the env the model was trained on (see :func:`zoo_run_env`)
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    env_wrapper: Callable[[gym.Env], gym.Env] | None = None

    def env(self, env_id: str) -> str | Callable[[], gym.Env]:
        """:return: What to evaluate the model on: ``env_id``, or a factory of the env made as it was for training"""
        if not self.env_kwargs and self.env_wrapper is None:
            return env_id

        def make() -> gym.Env:
            env = gym.make(env_id, **self.env_kwargs)
            return env if self.env_wrapper is None else self.env_wrapper(env)

        return make

    def make_env(self, env_id: str) -> gym.Env:
        """
        :return: One env as :meth:`env` makes it, to check the model against
        :raises ValueError: where the env does not take the keyword arguments
        """
        try:
            return make_env_with_kwargs(env_id, self.env_kwargs, self.env_wrapper)
        except ValueError as error:
            raise ValueError(f"{self.path}: {error}") from None


def latest_zoo_model(folder: str, algo: str, env_id: str, which: str = "last") -> tuple[str, str | None]:
    """
    The model of the latest RL Zoo experiment in ``folder`` (``folder/algo/env_id_N/``), and its VecNormalize.

    :param folder: RL Zoo log folder (``-f``)
    :param algo: Algorithm name
    :param env_id: Env id
    :param which: ``last`` (the final model), ``best`` (EvalCallback's) or ``best-fas`` (FASEvalCallback's)
    :return: Path of the zip file, and of the VecNormalize statistics to evaluate it with (None without):
        FASEvalCallback's beside its best model, else the run's ``vecnormalize.pkl`` (the zoo's own choice for
        ``rl_zoo3.enjoy``, which for ``best`` holds the statistics at the end of training, not at the best model)
    """
    runs = []
    for path in glob.glob(os.path.join(folder, algo, f"{env_id}_*")):
        suffix = path.rsplit("_", 1)[-1]
        if suffix.isdigit() and os.path.isdir(path):
            runs.append((int(suffix), path))
    if not runs:
        raise FileNotFoundError(f"No RL Zoo experiment {os.path.join(folder, algo, env_id)}_N found (check -f/--algo/--env).")
    run = max(runs)[1]
    name = {"last": f"{env_id}.zip", "best": "best_model.zip", "best-fas": "best_fas_model.zip"}[which]
    path = os.path.join(run, name)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{path} does not exist (the run may not have finished, or saved no '{which}' model).")
    for stats in ([os.path.join(run, BEST_FAS_VEC_NORMALIZE)] if which == "best-fas" else []) + [
        os.path.join(run, env_id, "vecnormalize.pkl")
    ]:
        if os.path.isfile(stats):
            return path, stats
    return path, None


def zoo_run_env(run: str, env_id: str) -> tuple[dict[str, Any], Callable[[gym.Env], gym.Env] | None]:
    """
    The env an RL Zoo run trained on, as ``rl_zoo3.enjoy`` makes it again: the run's ``env_kwargs`` (its
    ``args.yml``, else its ``config.yml``) and ``env_wrapper`` (``config.yml``). Without rl-zoo3 they are not read
    (said in a note).

    :param run: The run's folder (``folder/algo/env_id_N``)
    :param env_id: Env id
    :return: The keyword arguments of ``gymnasium.make``, and the wrapper (None without)
    :raises ValueError: where the run stacked frames (``frame_stack``): FAS evaluation feeds one observation per decision
    """
    saved = os.path.join(run, env_id)
    if not os.path.isfile(os.path.join(saved, "config.yml")):
        return {}, None
    if importlib.util.find_spec("rl_zoo3") is None:
        print(
            f"note: {saved}/config.yml is not read without rl-zoo3 (pip install 'sb3-srl[zoo]'): the run's env_kwargs "
            f"and env_wrapper, if any, are not applied to {env_id}.",
            file=sys.stderr,
        )
        return {}, None
    import yaml
    from rl_zoo3.utils import get_saved_hyperparams, get_wrapper_class

    hyperparams, _ = get_saved_hyperparams(saved, test_mode=True)
    if hyperparams.get("frame_stack"):
        raise ValueError(
            f"{run} was trained on stacked frames (frame_stack: {hyperparams['frame_stack']}, VecFrameStack): FAS "
            "evaluation feeds the model one observation per decision, so it cannot evaluate this model."
        )
    env_kwargs = dict(hyperparams.get("env_kwargs") or {})
    args_file = os.path.join(saved, "args.yml")
    if os.path.isfile(args_file):
        with open(args_file) as f:
            run_args = yaml.load(f, Loader=yaml.UnsafeLoader)  # the zoo writes Python objects (an OrderedDict)
        if run_args.get("env_kwargs") is not None:
            env_kwargs = dict(run_args["env_kwargs"])
    return env_kwargs, get_wrapper_class(hyperparams)


def parse_models(args: argparse.Namespace) -> list[ModelSpec]:
    """Turn the positional ``[ALGO:]PATH`` arguments into model specs."""
    known = set(algorithm_classes()) | set(WRAPPED)
    if args.labels and len(args.labels) != len(args.models):
        raise ValueError(f"Got {len(args.labels)} labels for {len(args.models)} models: give one label per model.")
    if args.vecnormalize and len(args.vecnormalize) != len(args.models):
        raise ValueError(
            f"Got {len(args.vecnormalize)} --vecnormalize files for {len(args.models)} models: give one per model "
            "('-' for a model trained without VecNormalize, or for an RL Zoo folder's own)."
        )
    specs = []
    for i, item in enumerate(args.models):
        algo, path = args.algo, item
        head, sep, tail = item.partition(":")
        if sep and head.lower() in known:
            algo, path = head.lower(), tail
        if algo not in known:
            raise ValueError(f"Unknown algorithm {algo!r}: use one of {', '.join(sorted(known))}.")
        vec_normalize, env_wrapper = None, None
        env_kwargs: dict[str, Any] = {}
        if not os.path.exists(path) and os.path.isfile(f"{path}.zip"):
            path = f"{path}.zip"  # as SB3's load reads it
        if os.path.isdir(path):
            path, vec_normalize = latest_zoo_model(path, WRAPPED.get(algo, algo), args.env, args.which)
            env_kwargs, env_wrapper = zoo_run_env(os.path.dirname(path), args.env)
        elif not os.path.isfile(path):
            # A one-letter head is a Windows drive, not a mistyped algorithm
            mistyped = sep and head.lower() not in known and len(head) > 1
            not_an_algo = f" ({head!r} is not an algorithm either: use one of {', '.join(sorted(known))})" if mistyped else ""
            raise FileNotFoundError(f"Model file {path!r} does not exist{not_an_algo}.")
        # As rl_zoo3.enjoy: the command's keyword arguments update the run's
        env_kwargs = {**env_kwargs, **dict(args.env_kwargs or [])}
        if args.vecnormalize and args.vecnormalize[i] != "-":
            vec_normalize = args.vecnormalize[i]
        label = args.labels[i] if args.labels else f"{algo}:{os.path.splitext(os.path.basename(path))[0]}"
        specs.append(ModelSpec(label, algo, path, vec_normalize, env_kwargs, env_wrapper))
    if not args.labels:
        unique_labels(specs)
    return specs


def unique_labels(specs: list[ModelSpec]) -> None:
    """
    Default labels that several models share (e.g. the final models of two RL Zoo runs of one algorithm, both
    ``srl:Pendulum-v1``) get the folders that tell them apart, nearest first: ``srl:Pendulum-v1_1/Pendulum-v1``.

    :param specs: The models, relabelled in place
    """
    for label in {spec.label for spec in specs}:
        same = [spec for spec in specs if spec.label == label]
        if len(same) < 2:
            continue
        folders = [os.path.abspath(os.path.dirname(spec.path)).split(os.sep) for spec in same]
        for depth in range(1, max(map(len, folders)) + 1):
            suffixes = ["/".join(parts[-depth:]) for parts in folders]
            if len(set(suffixes)) == len(same):
                break
        else:  # the same file more than once
            suffixes = [f"#{n}" for n in range(1, len(same) + 1)]
        for spec, suffix in zip(same, suffixes):
            stem = os.path.splitext(os.path.basename(spec.path))[0]
            spec.label = f"{spec.algo}:{suffix}/{stem}" if not suffix.startswith("#") else f"{spec.label} {suffix}"


#: Baselines evaluated through a wrapper: name -> the algorithm the zip was trained with
WRAPPED = {"planning": "srl", "chunked": "sac"}


def load_model(spec: ModelSpec, device: str, env_id: str) -> tuple[Any, VecNormalize | None]:
    """
    Load a model (wrapped for the baselines), with a clear error for a missing or corrupt file.

    :return: The model, and the VecNormalize to evaluate it with (checked against its observations) or None
    """
    from sb3_srl.baselines import ChunkedPolicy, OnlinePlanningPolicy

    classes = algorithm_classes()
    cls = classes[WRAPPED.get(spec.algo, spec.algo)]
    if not zipfile.is_zipfile(spec.path):
        raise ValueError(f"{spec.path} is not a saved SB3 model (not a zip file, or corrupt).")
    check_saved_model(spec.path)
    data = saved_data(spec.path)
    saved_policy, baseline = saved_policy_name(data), saved_baseline(data)
    if baseline is not None and classes[baseline[1]] is not cls:
        raise ValueError(f"{spec.path} is a {baseline[0]} model: use {baseline[1]}:{spec.path}.")
    if cls.__name__ != "SRL" and saved_policy is not None and saved_policy.endswith("SequencePolicy"):
        raise ValueError(f"{spec.path} is an SRL model (its policy is SequencePolicy): use srl:{spec.path}.")
    try:
        model = cls.load(spec.path, device=device)
    except Exception as error:
        # A file that is none of the package's baselines is not theirs, whatever its policy
        baselines = {algorithm.name for algorithm in ALGORITHMS if algorithm.saved_attribute is not None}
        others = sorted(
            name
            for name, other in classes.items()
            if other is not cls and saved_policy in policy_names(other) and name not in baselines
        )
        tries = " or ".join(f"{other}:{spec.path}" for other in others)
        hint = f" {' and '.join(others)} models have {saved_policy}: try {tries}." if others else ""
        raise ValueError(
            f"Could not load {spec.path} as a {spec.algo} model (its policy is {saved_policy or 'unknown'}): "
            f"{str(error).rstrip('.')}.{hint}"
        ) from error
    vec_normalize = None if spec.vec_normalize is None else observation_normalizer(model, None, spec.vec_normalize)
    if spec.algo == "planning":
        return OnlinePlanningPolicy(model), vec_normalize
    if spec.algo == "chunked":
        env = spec.make_env(env_id)
        action_space = env.action_space
        env.close()
        assert isinstance(action_space, gym.spaces.Box), "chunked SAC acts in a Box action space"
        if model.action_space.shape == action_space.shape:
            raise ValueError(
                f"chunked:{spec.path} takes a chunked-SAC model, whose action is a chunk of several of {env_id}'s actions; "
                f"this model's action space is {env_id}'s own, so it is a plain SAC model: evaluate it as sac:{spec.path}."
            )
        return ChunkedPolicy(model, action_space), vec_normalize
    return model, vec_normalize


def policy_names(cls: type[BaseAlgorithm]) -> set[str]:
    """:return: The class names of the policies an algorithm names in its ``policy_aliases``"""
    return {policy.__name__ for policy in cls.policy_aliases.values()}


def plot(results: list[dict[str, Any]], env_id: str, path: str) -> None:
    """Performance against ASL, one curve per model with error bars, FAS in the legend."""
    curves = [Curve(f"{r['label']} (FAS {r['fas']:.2f})", r["asls"], r["mean_returns"], r["std_returns"]) for r in results]
    plot_fas_curves(curves, f"{env_id}: performance vs. decision interval", path)


def print_table(results: list[dict[str, Any]], stochastic: bool) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title="Frequency-Averaged Score")
    table.add_column("model")
    table.add_column("FAS", justify="right")
    asls = sorted({k for res in results for k in res["asls"]})
    shown = sorted({1, 2, 4, 8, 16, 30} & set(asls)) or asls[:6]
    for k in shown:
        table.add_column(f"ASL {k}", justify="right")
    if stochastic:
        table.add_column("stochastic 1..16", justify="right")
    for res in results:
        row = [res["label"], "partial" if res.get("partial") else f"{res['fas']:.3f}"]
        row += [f"{res['mean_returns'][res['asls'].index(k)]:.1f}" if k in res["asls"] else "-" for k in shown]
        if stochastic:
            row.append(f"{res['stochastic']['mean']:.1f} +- {res['stochastic']['std']:.1f}")
        table.add_row(*row)
    Console(width=max(100, 12 * (len(shown) + 3))).print(table)


def check_spaces(specs: list[ModelSpec], models: list[tuple[Any, VecNormalize | None]], env_id: str) -> None:
    """
    Every model's observation and action spaces against the env's, before any evaluation, so that a model trained
    on another env does not fail after the models before it were evaluated, taking their results with it.

    :param specs: The models as given
    :param models: The loaded models (with their VecNormalize), as :func:`load_model` returns them
    :param env_id: The ``--env`` argument
    :raises ValueError: naming the first model whose spaces differ from the env's
    """
    for spec, (model, _) in zip(specs, models):
        env = spec.make_env(env_id)
        try:
            try:
                check_box_actions(model)
            except TypeError as error:
                raise ValueError(f"{spec.path}: {error}") from None
            try:
                check_env_spaces(env, model)
            except ValueError as error:
                chunk = chunk_length(model.action_space, env.action_space)
                if spec.algo == "sac" and chunk is not None:
                    raise ValueError(
                        f"{spec.path} acts in chunks of {chunk} actions (SAC trained through SequenceVecWrapper, "
                        f"action space {model.action_space}): evaluate it as chunked:{spec.path}."
                    ) from None
                raise ValueError(
                    f"{spec.path}: {error}. The model was trained on another env: give that env as --env, "
                    "or evaluate the models of each env in a separate command."
                ) from None
        finally:
            env.close()


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m sb3_srl.fas", description=help_text(__doc__), formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "models",
        nargs="+",
        help="saved models: [ALGO:]PATH, PATH a .zip file or an RL Zoo log folder; ALGO one of srl, temporl (each action "
        "held k steps at ASL k), gpm, sac, td3, tqc, crossq, ppo, ... or planning (online planning with an SRL model's "
        "dynamics model) or chunked (a chunked-SAC zip)",
    )
    parser.add_argument("--env", required=True, help="Gymnasium env id to evaluate on (also selects the FAS constants)")
    add_env_kwargs_argument(
        parser,
        "keyword arguments for gymnasium.make, e.g. g:5.0 (an RL Zoo run's own are read from it; these update them)",
    )
    parser.add_argument("--algo", default="srl", help="algorithm of the models given without ALGO (default: srl)")
    parser.add_argument("--labels", nargs="+", default=None, help="one label per model for the table and plot")
    parser.add_argument(
        "--vecnormalize",
        nargs="+",
        default=None,
        metavar="PKL",
        help="one per model: the VecNormalize statistics it was trained with (VecNormalize.save's file), or '-': none for a "
        "zip, its own for an RL Zoo folder (the run's vecnormalize.pkl; FASEvalCallback's best_fas_vecnormalize.pkl with "
        "--which best-fas), as folders get without this option",
    )
    parser.add_argument(
        "--which",
        choices=["last", "best", "best-fas"],
        default="last",
        help="for RL Zoo folders: the final model, EvalCallback's best or FASEvalCallback's best (default: last)",
    )
    parser.add_argument(
        "--asls",
        type=int,
        nargs="+",
        default=list(DEFAULT_ASLS),
        help="action-sequence lengths, increasing, at most 30 (default: 1 2 4 6 ... 30)",
    )
    parser.add_argument("--n-eval-episodes", type=positive_int_arg, default=10, help="episodes per ASL (default: 10)")
    parser.add_argument("--n-envs", type=positive_int_arg, default=1, help="parallel eval envs (default: 1)")
    parser.add_argument("--seed", type=non_negative_int_arg, default=0, help="seed of the eval envs (default: 0)")
    parser.add_argument(
        "--stochastic",
        action="store_true",
        help="also run the stochastic-timestep test: decision intervals drawn uniformly from 1..16",
    )
    parser.add_argument("--offset", type=float, default=None, help="FAS offset (default: the env's known constant)")
    parser.add_argument("--max-reward", type=float, default=None, help="FAS normaliser (default: the env's known constant)")
    parser.add_argument(
        "--out", default="fas_results", help="output folder for results.json, results.csv, fas.png (default: fas_results)"
    )
    parser.add_argument("--device", default="cpu", help="torch device for the models (default: cpu)")
    parser.add_argument("--no-plot", action="store_true", help="skip the PNG plot")
    parser.epilog = "Known FAS constants (offset, max_reward): " + ", ".join(f"{k} {v}" for k, v in FAS_CONSTANTS.items())
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from tqdm.auto import tqdm

    sigterm_as_interrupt()
    try:
        check_env_id(args.env)
        asls = check_asls(args.asls)
        fas_constants(args.env, args.offset, args.max_reward)
        check_writable_folder(args.out, "--out")
        if not args.no_plot and importlib.util.find_spec("matplotlib") is None:
            # Said now, not after the evaluation
            raise ValueError("The plot needs matplotlib: pip install 'sb3-srl[plots]', or pass --no-plot.")
        specs = parse_models(args)
        models = [load_model(spec, args.device, args.env) for spec in specs]
        check_spaces(specs, models, args.env)
    except (ValueError, FileNotFoundError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2

    # Said once, before the progress bar, instead of as a warning from inside the evaluation
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        warn_if_not_the_papers_span(asls)
    for warning in caught:
        print(f"note: {warning.message}", file=sys.stderr)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=NOT_THE_PAPERS_FAS)
        results: list[dict[str, Any]] = []
        total = len(specs) * (len(asls) + int(args.stochastic))
        try:
            with tqdm(total=total, desc="FAS evaluation", unit="ASL") as bar:
                for spec, (model, vec_normalize) in zip(specs, models):
                    bar.set_postfix_str(spec.label)
                    done: list[dict[str, Any]] = []
                    try:
                        res = evaluate_fas(
                            model,
                            spec.env(args.env),
                            asls,
                            args.n_eval_episodes,
                            env_id=args.env,
                            offset=args.offset,
                            max_reward=args.max_reward,
                            n_envs=args.n_envs,
                            seed=args.seed,
                            progress=bar.update,
                            on_asl=done.append,
                            vec_normalize=vec_normalize,
                        )
                    except ValueError as error:
                        print(f"error: {spec.path}: {error}", file=sys.stderr)
                        return 2
                    except KeyboardInterrupt:
                        if done:
                            results.append(partial_entry(spec, args.env, done))
                        raise
                    entry = {"label": spec.label, "algo": spec.algo, "path": spec.path, "env": args.env}
                    entry.update(env_kwargs=spec.env_kwargs, vecnormalize=spec.vec_normalize, **res.to_dict())
                    if args.stochastic:
                        entry["stochastic"] = stochastic_test(model, args, spec.env(args.env), vec_normalize)
                        bar.update(1)
                    results.append(entry)
        except KeyboardInterrupt:
            print("\nInterrupted: the ASLs evaluated so far are kept, marked as partial.", file=sys.stderr)
            if results:
                write_outputs(results, args, asls, partial=True)
            return 130
        write_outputs(results, args, asls, partial=False)
        return 0


def stochastic_test(
    model: Any, args: argparse.Namespace, env_source: str | Callable[[], gym.Env], vec_normalize: VecNormalize | None = None
) -> dict[str, Any]:
    """
    The stochastic-timestep test: decision intervals drawn uniformly from 1..16, its returns' statistics.

    :param model: The model
    :param args: The CLI's arguments
    :param env_source: The env id, or a factory of the env (an RL Zoo run's, see :meth:`ModelSpec.env`)
    :param vec_normalize: The VecNormalize to evaluate it with, or None
    """
    env, _ = make_eval_env(env_source, args.n_envs, args.seed)
    returns, decisions = run_episodes(
        model,
        env,
        None,
        args.n_eval_episodes,
        step_sampler=uniform_steps(1, 16),
        seed=args.seed,
        vec_normalize=vec_normalize,
    )
    env.close()
    return {
        "mean": float(np.mean(returns)),
        "std": float(np.std(returns)),
        "decisions_per_episode": float(np.mean(decisions)),
        "returns": returns.tolist(),
    }


def partial_entry(spec: ModelSpec, env_id: str, done: list[dict[str, Any]]) -> dict[str, Any]:
    """A model's row from the ASLs it finished before an interruption: no FAS (it needs every ASL)."""
    return {
        "label": f"{spec.label} (partial)",
        "algo": spec.algo,
        "path": spec.path,
        "env": env_id,
        "partial": True,
        "fas": None,  # JSON's null: NaN is not JSON (JSON.parse and jq refuse it)
        "asls": [d["asl"] for d in done],
        "mean_returns": [d["mean_return"] for d in done],
        "std_returns": [d["std_return"] for d in done],
        "decisions_per_episode": [d["decisions_per_episode"] for d in done],
    }


def fas_cell(value: float | None) -> str:
    """:return: A model's FAS for results.csv: empty for a partial row, which has none"""
    return "" if value is None else f"{value:.6f}"


def write_outputs(results: list[dict[str, Any]], args: argparse.Namespace, asls: tuple[int, ...], partial: bool) -> None:
    """The table first (always shown), then results.json, results.csv and the plot; a failed write is said, not raised."""
    print_table(results, args.stochastic and not partial)
    summary: dict[str, Any] = {
        "env": args.env,
        "asls": list(asls),
        "n_eval_episodes": args.n_eval_episodes,
        "partial": partial,
        "models": results,
    }
    if args.stochastic and not partial and len(results) >= 3:
        fas_values = [r["fas"] for r in results]
        stochastic_means = [r["stochastic"]["mean"] for r in results]
        summary["pearson_fas_stochastic"] = float(np.corrcoef(fas_values, stochastic_means)[0, 1])
        print(f"Pearson correlation of FAS with the stochastic-timestep return: {summary['pearson_fas_stochastic']:.2f}")
    try:
        with open(os.path.join(args.out, "results.json"), "w") as f:
            json.dump(summary, f, indent=2)
        with open(os.path.join(args.out, "results.csv"), "w", newline="") as f:
            writer = csv.writer(f)  # quotes labels and paths that hold commas
            writer.writerow(["label", "algo", "path", "asl", "mean_return", "std_return", "decisions_per_episode", "fas"])
            for r in results:
                rows = zip(r["asls"], r["mean_returns"], r["std_returns"], r["decisions_per_episode"])
                for k, m, s, d in rows:
                    writer.writerow(
                        [r["label"], r["algo"], r["path"], k, f"{m:.4f}", f"{s:.4f}", f"{d:.2f}", fas_cell(r["fas"])]
                    )
        if not args.no_plot and not partial:
            plot(results, args.env, os.path.join(args.out, "fas.png"))
    except OSError as error:
        print(f"error: could not write the results to {args.out!r} ({error}); the table above has them.", file=sys.stderr)
        return
    written = "results.json, results.csv" + ("" if args.no_plot or partial else " and fas.png")
    print(f"Wrote {written} to {args.out}" + (" (partial: interrupted)" if partial else ""))


if __name__ == "__main__":
    sys.exit(main())
