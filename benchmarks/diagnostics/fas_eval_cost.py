"""
Cost of a FAS evaluation against the cost of training, to size FASEvalCallback's period per task.

Prints, per env: seconds per SRL training step (after learning_starts) and seconds per evaluated
episode-ASL of a 16-ASL FAS evaluation, with the torch thread count.

    python benchmarks/diagnostics/fas_eval_cost.py --envs Pendulum-v1 Hopper-v5 --threads 1
"""

import argparse
import time

import torch as th

from sb3_srl import SRL, evaluate_fas


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", nargs="+", default=["Pendulum-v1", "Hopper-v5"])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--train-steps", type=int, default=1000, help="timed training steps after learning_starts")
    parser.add_argument("--episodes", type=int, default=2, help="episodes per ASL in the timed FAS evaluation")
    parser.add_argument("--seq-len", type=int, default=16)
    args = parser.parse_args()
    th.set_num_threads(args.threads)
    print(f"torch threads: {th.get_num_threads()}")
    print(f"{'env':<28}{'s/train step':>14}{'s/episode-ASL':>16}{'mean ep len':>14}")
    for env_id in args.envs:
        model = SRL("MlpSequencePolicy", env_id, seq_len=args.seq_len, learning_starts=300, seed=0)
        model.learn(301)  # fill the buffer past learning_starts (one gradient step, so learn() does not warn)
        start = time.perf_counter()
        model.learn(args.train_steps, reset_num_timesteps=False)
        per_step = (time.perf_counter() - start) / args.train_steps
        start = time.perf_counter()
        result = evaluate_fas(model, env_id, n_eval_episodes=args.episodes, offset=0.0, max_reward=1.0)
        per_episode_asl = (time.perf_counter() - start) / (args.episodes * len(result.asls))
        # At ASL 1 there is one decision per primitive step: decisions per episode = episode length
        mean_len = result.decisions_per_episode[0]
        print(f"{env_id:<28}{per_step:>14.4f}{per_episode_asl:>16.3f}{mean_len:>14.0f}")


if __name__ == "__main__":
    main()
