"""
Where SRL's training time goes: milliseconds per critic, model and actor update, against one SAC update.

    python benchmarks/profile_step.py --threads 1 --seq-len 16
"""

import argparse
import os
import sys
import time

import torch as th

# The plain, unoptimised actor loss of the equivalence test, as the "before" of the optimised one
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from tests.test_equivalence import plain_actor_loss


def timeit(call, n: int = 30) -> float:
    call()
    start = time.perf_counter()
    for _ in range(n):
        call()
    return (time.perf_counter() - start) / n * 1000


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--seq-len", type=int, default=16)
    parser.add_argument("--env", default="Pendulum-v1")
    args = parser.parse_args()
    th.set_num_threads(args.threads)
    from stable_baselines3 import SAC

    from sb3_srl import SRL

    model = SRL("MlpSequencePolicy", args.env, seq_len=args.seq_len, learning_starts=300, seed=0)
    model.learn(300)
    data = model.replay_buffer.sample(256)
    ent_coef = model._current_ent_coef()

    def rollout_forward_backward() -> None:
        actions, log_prob = model.actor.rollout(data.observations, data.prev_actions, args.seq_len, with_log_prob=True)
        (actions.sum() + log_prob.sum()).backward()

    def plain_actor_step() -> None:
        loss, _ = plain_actor_loss(model, data, ent_coef)
        model.actor.optimizer.zero_grad()
        loss.backward()
        model.actor.optimizer.step()

    sac = SAC("MlpPolicy", args.env, learning_starts=300, seed=0)
    sac.learn(300)
    print(f"torch threads {th.get_num_threads()}, {args.env}, batch 256, J={args.seq_len}")
    print(f"SRL critic update      {timeit(lambda: model._critic_step(data, ent_coef)):8.2f} ms")
    print(f"SRL model update       {timeit(lambda: model.dynamics_learner.train_step(data)):8.2f} ms")
    print(f"SRL actor update       {timeit(lambda: model._actor_step(data, ent_coef)):8.2f} ms (every policy_delay steps)")
    print(f"  plain version        {timeit(plain_actor_step):8.2f} ms (per-step critic calls, critic weights not frozen)")
    print(f"  GRU rollout fwd+bwd  {timeit(rollout_forward_backward):8.2f} ms")
    print(f"SRL gradient step      {timeit(lambda: model.train(4, 256)) / 4:8.2f} ms (mean over policy_delay=4 steps)")
    print(f"SAC gradient step      {timeit(lambda: sac.train(1, 256)):8.2f} ms")


if __name__ == "__main__":
    main()
