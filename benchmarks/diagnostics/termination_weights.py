"""
How fast the termination model's weights reach 1 on a task that never terminates.

With ``termination_model=True`` step j of the actor loss is weighted by the predicted probability that the episode
still runs at the model's state s~_j. On a task without terminations the classifier is fitted to labels that are
all zero, and the loss becomes the paper's once the weights are 1. This fills an SRL model's replay buffer with
random actions, then runs its dynamics trainer's updates (the model's MSE step and the classifier's step, as in
training) and prints, after given numbers of updates, the weights along J-step sequences rolled out through the
target model from buffer states with random actions.

    python benchmarks/diagnostics/termination_weights.py --env Pendulum-v1 --seq-len 16
"""

import argparse

import numpy as np
import torch as th

from sb3_srl import SRL


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="Pendulum-v1")
    p.add_argument("--seq-len", type=int, default=16)
    p.add_argument("--random-steps", type=int, default=5000, help="transitions in the buffer (random actions)")
    p.add_argument("--updates", type=int, nargs="+", default=[0, 10, 50, 100, 200, 500, 1000])
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()
    th.set_num_threads(1)
    model = SRL("MlpSequencePolicy", args.env, seq_len=args.seq_len, learning_starts=10**9, seed=args.seed, device="cpu")
    model.learn(args.random_steps)  # random actions only: learning never starts
    trainer = model.dynamics_trainer
    generator = th.Generator().manual_seed(args.seed)
    print(f"{args.env}, J = {args.seq_len}, {model.replay_buffer.size()} random transitions, batch {model.batch_size}")
    print("| updates | mean weight at j = 1 | at j = J/2 | at j = J-1 | min at j = J-1 |")
    print("| --- | --- | --- | --- | --- |")
    done = 0
    for target in sorted(args.updates):
        for _ in range(target - done):
            trainer.train_step(model.replay_buffer.sample(model.batch_size))
        done = target
        data = model.replay_buffer.sample(1024)
        actions = th.rand(1024, args.seq_len - 1, *model.action_space.shape, generator=generator) * 2 - 1
        with th.no_grad():
            states = th.stack([data.observations, *trainer.dynamics_target.rollout(data.observations, actions)], dim=1)
        weights = trainer.survival(states).numpy()
        half, last = args.seq_len // 2, args.seq_len - 1
        print(
            f"| {target} | {weights[:, 1].mean():.4f} | {weights[:, half].mean():.4f} | {weights[:, last].mean():.4f} | "
            f"{np.min(weights[:, last]):.4f} |"
        )


if __name__ == "__main__":
    main()
