"""
Why SRL-J does not learn InvertedPendulum-v5 where SAC does: where the actor loss's states lie, and whether the
deployed actor reacts to its observation.

For saved SRL models, on states visited by a reference policy (a SAC model that balances, so the states are those
a good controller needs to handle) and by the SRL model itself:

- per sequence step j, the share of the target model's states s~_j past the env's termination bound
  (|pole angle| > 0.2: the real episode would have ended, and the critic never trained there), and the mean
  min-Q the actor loss reads at s~_j;
- with ``termination_model``, the weight the actor loss gives step j (the predicted probability that the
  episode still runs);
- how the deterministic first action follows the state: its correlation with the reference policy's action and
  its spread over the states, against the reference's.

    python benchmarks/diagnostics/diagnose_inverted_pendulum.py --reference sac.zip --models srl-16.zip [srl-4.zip ...]
"""

import argparse

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3 import SAC

from sb3_srl import SRL

ENV_ID = "InvertedPendulum-v5"
ANGLE_INDEX, ANGLE_BOUND = 1, 0.2  # InvertedPendulum-v5 terminates once |qpos[1]| > 0.2


def visited_states(model, n_episodes: int, max_steps: int, seed: int) -> np.ndarray:
    """:return: Observations of ``n_episodes`` deterministic closed-loop episodes of ``model`` (one action per step)"""
    env = gym.make(ENV_ID)
    states = []
    for episode in range(n_episodes):
        obs, _ = env.reset(seed=seed + episode)
        state, start = None, np.ones(1, dtype=bool)
        for _ in range(max_steps):
            states.append(obs)
            action, state = model.predict(obs, state=state, episode_start=start, deterministic=True)
            start = np.zeros(1, dtype=bool)
            obs, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                break
    return np.asarray(states, dtype=np.float32)


def rollout_statistics(model: SRL, states: np.ndarray, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    :return: Per sequence step j, the share of the target model's states past the termination bound, the mean
        min-Q of (s~_j, a_j) and the mean weight of step j in the actor loss (the predicted probability that the
        episode still runs; ones without ``termination_model``), for the actor's sampled sequences as in its loss
        (previous action: zeros)
    """
    th.manual_seed(seed)
    observations = th.as_tensor(states)
    with th.no_grad():
        actions, _ = model.actor.rollout(observations, th.zeros(len(states), model.action_space.shape[0]), model.seq_len)
        q, alive = model._sequence_min_q(observations, actions)
        predicted = [observations]
        for j in range(model.seq_len - 1):
            predicted.append(model.dynamics_trainer.dynamics_target(predicted[-1], actions[:, j]))
    outside = th.stack([(s[:, ANGLE_INDEX].abs() > ANGLE_BOUND).float().mean() for s in predicted])
    return outside.numpy(), q.mean(dim=0).numpy(), alive.mean(dim=0).numpy()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--reference", required=True, help="a SAC zip whose episodes give the states")
    parser.add_argument("--models", nargs="+", required=True, help="SRL zips")
    parser.add_argument("--episodes", type=int, default=5)
    parser.add_argument("--max-steps", type=int, default=200, help="steps per episode kept as states")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    th.set_num_threads(1)
    reference = SAC.load(args.reference, device="cpu")
    reference_states = visited_states(reference, args.episodes, args.max_steps, args.seed)
    reference_actions = reference.predict(reference_states, deterministic=True)[0][:, 0]
    print(f"{len(reference_states)} states of {args.reference}; its action std over them {reference_actions.std():.3f}")
    for path in args.models:
        model = SRL.load(path, device="cpu")
        own_states = visited_states(model, args.episodes, args.max_steps, args.seed)
        first = model.predict_sequence(reference_states, n_actions=1)[:, 0, 0]
        correlation = np.corrcoef(first, reference_actions)[0, 1]
        print(f"\n{path} (J={model.seq_len}): own episodes {len(own_states) / args.episodes:.0f} steps on average")
        print(
            f"  first action on the reference's states: std {first.std():.3f} (reference {reference_actions.std():.3f}), "
            f"correlation with the reference's action {correlation:+.2f}"
        )
        for name, states in (("reference's states", reference_states), ("own states", own_states)):
            outside, q, alive = rollout_statistics(model, states, args.seed)
            print(f"  {name}: j            " + " ".join(f"{j:5d}" for j in range(model.seq_len)))
            print("    share of s~_j past the bound " + " ".join(f"{v:5.2f}" for v in outside))
            print("    mean min Q(s~_j, a_j)        " + " ".join(f"{v:5.1f}" for v in q))
            if model.dynamics_trainer.termination is not None:
                print("    weight of step j in the loss " + " ".join(f"{v:5.2f}" for v in alive))


if __name__ == "__main__":
    main()
