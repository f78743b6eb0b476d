"""``python -m sb3_srl``: train SRL on an env (default Pendulum-v1), evaluate it and print the result."""

import argparse
import os
import sys
import time

import torch as th
from gymnasium.error import Error as GymError
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy

from sb3_srl import SRL
from sb3_srl.common.utils import (
    check_writable_folder,
    help_text,
    non_negative_int_arg,
    positive_int_arg,
    sigterm_as_interrupt,
)


def check_save_path(path: str) -> None:
    """
    :param path: The ``--save`` argument, checked before training so that no training is lost
    :raises ValueError: where the model could not be written there
    """
    for candidate in (path, path if path.endswith(".zip") else path + ".zip"):  # SB3's save adds the suffix
        if os.path.isdir(candidate):
            example = os.path.join(candidate, "srl.zip")
            raise ValueError(f"--save {candidate!r} is a folder; give the file to write, e.g. {example}.")
    check_writable_folder(os.path.dirname(os.path.abspath(path)), "--save")


def save(model: SRL, path: str) -> str:
    """:return: Where the model was saved: ``path``, or a fallback file in the working directory if that fails"""
    try:
        model.save(path)
        return path if path.endswith(".zip") else path + ".zip"  # SB3's save adds the suffix
    except OSError as error:
        fallback = os.path.abspath(f"srl_model_{time.strftime('%Y%m%d_%H%M%S')}.zip")
        model.save(fallback)
        print(f"error: could not save to {path} ({error}); saved the model to {fallback} instead.", file=sys.stderr)
        return fallback


def main(argv: list[str] | None = None) -> int:
    """:return: The exit status: 0, or 130 after an interrupt (Ctrl-C or SIGTERM), which keeps what was trained"""
    parser = argparse.ArgumentParser(prog="python -m sb3_srl", description=help_text(__doc__))
    parser.add_argument("--env", default="Pendulum-v1", help="Gymnasium env id (default: Pendulum-v1)")
    parser.add_argument("--seq-len", type=positive_int_arg, default=4, help="J, actions per decision (default: 4)")
    parser.add_argument(
        "--timesteps", type=positive_int_arg, default=10_000, help="training budget in primitive steps (default: 10000)"
    )
    parser.add_argument(
        "--learning-starts", type=non_negative_int_arg, default=1000, help="random steps before learning (default: 1000)"
    )
    parser.add_argument("--seed", type=non_negative_int_arg, default=0, help="random seed (default: 0)")
    parser.add_argument("--eval-episodes", type=positive_int_arg, default=10, help="evaluation episodes (default: 10)")
    parser.add_argument(
        "--threads", type=positive_int_arg, default=1, help="torch threads; 1 is fastest for small nets on CPU (default: 1)"
    )
    parser.add_argument("--device", default="auto", help="torch device (default: auto)")
    parser.add_argument("--save", default=None, help="where to save the trained model (.zip), optional")
    args = parser.parse_args(argv)
    if args.learning_starts >= args.timesteps:
        parser.error(
            f"--learning-starts {args.learning_starts} is not below --timesteps {args.timesteps}: SRL would only take "
            "random actions and never learn. Give a smaller --learning-starts or a larger --timesteps."
        )
    if args.save:
        try:
            check_save_path(args.save)
        except ValueError as error:
            parser.error(str(error))

    th.set_num_threads(args.threads)
    sigterm_as_interrupt()
    try:
        model = SRL(
            "MlpSequencePolicy",
            args.env,
            seq_len=args.seq_len,
            learning_starts=args.learning_starts,
            seed=args.seed,
            device=args.device,
        )
    except (ValueError, TypeError, ImportError, GymError) as error:
        parser.error(str(error))
    except RuntimeError as error:  # torch's word for a device it does not know
        parser.error(f"--device {args.device!r}: {error}")
    print(
        f"Training SRL-{args.seq_len} on {args.env} for {args.timesteps} steps (Ctrl-C stops it"
        + (f" and saves the model trained so far to {args.save})" if args.save else ")"),
        flush=True,
    )
    start = time.time()
    try:
        model.learn(args.timesteps, progress_bar=True)
    except KeyboardInterrupt:
        # As RL Zoo does: keep what was trained
        if args.save:
            saved = save(model, args.save)
            print(f"Interrupted after {model.num_timesteps} steps: the model trained so far is saved to {saved}.")
        else:
            print(f"Interrupted after {model.num_timesteps} steps (nothing saved: give --save PATH to keep the model).")
        return 130
    elapsed = time.time() - start
    if args.save:
        print(f"Saved the model to {save(model, args.save)}")
    eval_env = make_vec_env(args.env, n_envs=1, seed=args.seed + 1000)
    # SRL's predict keeps its open-loop queue in a 3-tuple state, which SB3's PolicyPredictor types as any tuple
    mean, std = evaluate_policy(model, eval_env, n_eval_episodes=args.eval_episodes, deterministic=True)  # type: ignore[arg-type]
    print(
        f"SRL-{args.seq_len} on {args.env}: {args.timesteps} steps in {elapsed:.0f}s ({args.timesteps / elapsed:.0f} steps/s)"
    )
    print(f"mean return over {args.eval_episodes} episodes, one decision every {args.seq_len} steps: {mean:.1f} +- {std:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
