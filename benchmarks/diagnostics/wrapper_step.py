"""
Why SequenceVecWrapper steps SubprocVecEnv's workers through their pipes: primitive steps per second of the
wrapper's parallel send-then-receive against the public API's one ``env_method("step", ...)`` call per env
(which waits for each worker in turn), same envs, same actions.

    python benchmarks/diagnostics/wrapper_step.py --env Hopper-v5 --n-envs 4 --decisions 200
"""

import argparse
import time

import numpy as np
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import SubprocVecEnv

from sb3_srl import SequenceVecWrapper


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="Hopper-v5")
    parser.add_argument("--n-envs", type=int, default=4)
    parser.add_argument("--k", type=int, default=16, help="primitive steps per decision")
    parser.add_argument("--decisions", type=int, default=200)
    args = parser.parse_args()
    venv = make_vec_env(args.env, n_envs=args.n_envs, seed=0, vec_env_cls=SubprocVecEnv)
    wrapper = SequenceVecWrapper(venv, steps_per_decision=args.k)
    rng = np.random.default_rng(0)
    low, high = venv.action_space.low, venv.action_space.high
    plans = rng.uniform(low, high, size=(args.decisions, args.n_envs, args.k, *venv.action_space.shape))

    def through_pipes() -> None:
        wrapper.reset()
        for plan in plans:
            wrapper.step(plan)

    def through_env_method() -> None:
        # The same primitive loop with the public API: one blocking env_method call per env and step
        original = wrapper._step_envs
        wrapper._step_envs = lambda indices, actions: [  # type: ignore[method-assign]
            venv.env_method("step", action, indices=[i])[0] for i, action in zip(indices, actions)
        ]
        try:
            through_pipes()
        finally:
            wrapper._step_envs = original  # type: ignore[method-assign]

    steps = args.decisions * args.n_envs * args.k
    for name, run in [("pipes (parallel)", through_pipes), ("env_method per env", through_env_method)]:
        start = time.perf_counter()
        run()
        rate = steps / (time.perf_counter() - start)
        print(f"{args.env} x {args.n_envs} SubprocVecEnv, k={args.k}: {name:<20} {rate:8.0f} steps/s")
    wrapper.close()


if __name__ == "__main__":
    main()
