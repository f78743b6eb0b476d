"""
How saved models' episodes end: length (primitive steps), return and final x position (MuJoCo locomotion envs
report ``x_position``), when the model observes every k steps and plays k actions open loop in between (SRL its
sequence, any other algorithm its action held k times, as FAS evaluates them). A return can come from a long
walk, from standing still or from one lunge and a fall; this tells them apart. ``--reward-terms`` adds where each
return comes from: the episode sums of the reward terms the env reports (a MuJoCo v5 env's ``reward_forward``,
``reward_ctrl``, ``reward_survive``, ...; they add up to the return).

    python benchmarks/diagnostics/episode_lengths.py --env Hopper-v5 --ks 1 16 \\
        --models benchmarks/results/Hopper-v5/models/srl-16-bf16-s0/final_model.zip \\
                 sac:benchmarks/results/Hopper-v5/models/sac-16-bf16-s0/final_model.zip

Models trained with ``gymnasium.make`` arguments are played on an env made with the same ones, given as the FAS CLI
takes them (``--env-kwargs include_cfrc_ext_in_observation:False`` for the paper's Ant-v5).
"""

import argparse
from pathlib import Path
from typing import Any, NamedTuple

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.vec_env import VecNormalize

from sb3_srl.cli.fas import check_spaces, load_model, parse_models
from sb3_srl.common.utils import add_env_kwargs_argument
from sb3_srl.fas.evaluation import uses_sequences


class Episode(NamedTuple):
    """One played episode: its length in primitive steps, return, final ``x_position`` (NaN where the env reports
    none) and the episode sum of each reward term the env reports in its step infos (keys ``reward_*``)."""

    length: int
    episode_return: float
    final_x: float
    reward_terms: dict[str, float]


def reward_term_keys(info: dict[str, Any]) -> list[str]:
    """
    :param info: A step's info
    :return: The keys of the reward terms in it (``reward_*``: a MuJoCo v5 env's ``reward_forward``, ``reward_ctrl``, ...)
    """
    return [key for key in info if key.startswith("reward_")]


def play(model: Any, env: gym.Env, k: int, seed: int, vec_normalize: VecNormalize | None = None) -> Episode:
    """
    :param model: A trained model: SRL plays its sequence of k actions, any other its action k times
    :param env: A single (not vectorised) env
    :param k: Primitive steps per observation (the ASL)
    :param seed: Reset seed of the episode
    :param vec_normalize: The statistics the model was trained with, which normalise what it observes (rewards stay raw)
    :return: The episode (its reward terms empty where the env reports none)
    """
    obs, info = env.reset(seed=seed)
    length, episode_return = 0, 0.0
    terms: dict[str, float] = {}
    # As FAS evaluation plays it: SRL's GRU is fed the action executed just before each decision (none at the
    # start), a recurrent policy keeps its state
    prev_action, state, episode_start = None, None, np.ones(1, dtype=bool)
    while True:
        seen = obs if vec_normalize is None else np.asarray(vec_normalize.normalize_obs(obs[None]))[0]
        if uses_sequences(model):
            prev: np.ndarray | None = None if prev_action is None else np.asarray(prev_action, dtype=np.float32)[None]
            actions = model.predict_sequence(seen[None], n_actions=k, prev_action=prev)[0]
        else:
            action, state = model.predict(seen, state=state, episode_start=episode_start, deterministic=True)
            actions, episode_start = [action] * k, np.zeros(1, dtype=bool)
        for action in actions:
            obs, reward, terminated, truncated, info = env.step(action)
            length += 1
            episode_return += float(reward)
            for key in reward_term_keys(info):
                terms[key] = terms.get(key, 0.0) + float(info[key])
            prev_action = action
            if terminated or truncated:
                return Episode(length, episode_return, float(info.get("x_position", np.nan)), terms)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="Hopper-v5")
    parser.add_argument(
        "--models", nargs="+", required=True, help="saved models as the FAS CLI takes them, [ALGO:]PATH (default ALGO: srl)"
    )
    add_env_kwargs_argument(
        parser,
        "keyword arguments for gymnasium.make, as the models trained with them (an RL Zoo run's own are read from it)",
    )
    parser.add_argument("--ks", nargs="+", type=int, default=[1, 16], help="primitive steps per observation")
    parser.add_argument("--episodes", type=int, default=5)
    parser.add_argument("--seed", type=int, default=1000, help="reset seed of the first episode (then +1 each)")
    parser.add_argument(
        "--reward-terms", action="store_true", help="also print each row's reward terms (episode sums, mean +- std)"
    )
    args = parser.parse_args()
    th.set_num_threads(1)
    print(f"{args.env}, deterministic, {args.episodes} episodes per row (reset seeds {args.seed}...)")
    print(f"{'model':<40} {'k':>3} {'length':>15} {'return':>17} {'final x':>13}")
    # The FAS CLI's parsing and loading: zips and RL Zoo folders, the baselines wrapped, VecNormalize statistics found
    cli = dict(algo="srl", labels=None, vecnormalize=None, env=args.env, env_kwargs=args.env_kwargs, which="last")
    try:
        specs = parse_models(argparse.Namespace(models=args.models, **cli))
    except (ValueError, FileNotFoundError) as error:
        raise SystemExit(str(error)) from None
    try:
        models = [load_model(spec, "cpu", args.env) for spec in specs]
        # Every model against the env before any episode: a 27-d Ant model on the 105-d default env fails here
        check_spaces(specs, models, args.env)
    except ValueError as error:
        raise SystemExit(str(error)) from None
    if args.reward_terms:
        # One step of the env, before any episode: an env without reward terms in its infos is refused here
        env = specs[0].make_env(args.env)
        env.reset(seed=args.seed)
        probed = reward_term_keys(env.step(env.action_space.sample())[4])
        env.close()
        if not probed:
            raise SystemExit(f"--reward-terms: {args.env} reports no reward terms (info keys reward_*) in its steps")
    for spec, (model, vec_normalize) in zip(specs, models):
        env = spec.make_env(args.env)  # an RL Zoo run's env as it trained on it (its env_kwargs and env_wrapper)
        name = f"{Path(spec.path).parent.name}/{Path(spec.path).stem}"
        for k in args.ks:
            episodes = [play(model, env, k, args.seed + episode, vec_normalize) for episode in range(args.episodes)]
            rows = np.array([(episode.length, episode.episode_return, episode.final_x) for episode in episodes])
            mean, std = rows.mean(axis=0), rows.std(axis=0)
            print(
                f"{name:<40} {k:>3} {mean[0]:>7.0f} +- {std[0]:<5.0f} {mean[1]:>8.0f} +- {std[1]:<5.0f} "
                f"{mean[2]:>6.2f} +- {std[2]:<4.2f}"
            )
            if args.reward_terms:
                keys = episodes[0].reward_terms
                sums = {key: np.array([episode.reward_terms.get(key, 0.0) for episode in episodes]) for key in keys}
                print(
                    "    " + ", ".join(f"{key[len('reward_') :]} {v.mean():.0f} +- {v.std():.0f}" for key, v in sums.items())
                )
        env.close()


if __name__ == "__main__":
    main()
