"""
Why does a trained SRL policy's low-frequency return swing between checkpoints? One training run, measured.

Trains SRL with the paper's settings and, every ``--eval-freq`` primitive steps, measures without touching
the training's random streams (their states are saved and restored around every measurement):

- FAS (16 ASLs x ``--fas-episodes`` episodes) of the trained actor and of exponential moving averages (EMA)
  of its weights, one per ``--ema-taus`` (updated every gradient step, like the target critics);
- the training losses of the interval (actor, critic, dynamics) and the entropy coefficient;
- the dynamics model's open-loop error along the actor's own deterministic sequences in the real env,
  per step j of the sequence (RMSE over the state, target model, from real decision states);
- min-Q of each step's (model state, action) pair for the deterministic and the sampled rollout from
  replay states, and the gap between the two rollouts' actions per step;
- the actor-loss gradient norm on a replay minibatch.

    python benchmarks/diagnostics/diagnose_swing.py --seq-len 16 --seed 100 --out benchmarks/results/diagnosis/srl-16-s100.json
    python benchmarks/diagnostics/diagnose_swing.py --plot benchmarks/results/diagnosis/*.json --out diagnosis.png
"""

import argparse
import copy
import json
import os
import time

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.utils import polyak_update

from sb3_srl import SRL, evaluate_fas


class SwingDiagnostics(BaseCallback):
    """
    Measures, every ``eval_freq`` steps, what the module docstring lists.

    :param env_id: Gymnasium id of the evaluation env
    :param eval_freq: Primitive steps between measurements
    :param ema_taus: Soft-update coefficients of the tracked actor EMAs
    :param fas_episodes: Episodes per ASL of each FAS evaluation
    :param out: JSON file, rewritten after every measurement
    :param seed: Seed of the evaluation envs
    """

    def __init__(self, env_id: str, eval_freq: int, ema_taus: list[float], fas_episodes: int, out: str, seed: int):
        super().__init__()
        self.env_id = env_id
        self.eval_freq = eval_freq
        self.ema_taus = ema_taus
        self.fas_episodes = fas_episodes
        self.out = out
        self.seed = seed
        self.records: list[dict] = []
        self.losses: dict[str, list[float]] = {}
        self.emas: list[th.nn.Module] = []
        self.start = time.perf_counter()

    def _on_training_start(self) -> None:
        self.emas = [copy.deepcopy(self.model.actor).requires_grad_(False) for _ in self.ema_taus]

    def _on_step(self) -> bool:
        model: SRL = self.model  # type: ignore[assignment]
        if model.num_timesteps > model.learning_starts:
            for tau, ema in zip(self.ema_taus, self.emas):
                polyak_update(model.actor.parameters(), ema.parameters(), tau)
        for key in ("train/actor_loss", "train/critic_loss", "train/dynamics_loss", "train/ent_coef"):
            value = model.logger.name_to_value.get(key)
            if value is not None:
                self.losses.setdefault(key, []).append(float(value))
        if self.n_calls % self.eval_freq == 0:
            torch_state, np_state = th.get_rng_state(), np.random.get_state()
            try:
                self._measure()
            finally:
                th.set_rng_state(torch_state)
                np.random.set_state(np_state)
        return True

    def _fas(self) -> dict:
        result = evaluate_fas(self.model, self.env_id, n_eval_episodes=self.fas_episodes, seed=self.seed)
        return {"fas": result.fas, "mean_returns": result.mean_returns}

    @th.no_grad()
    def _model_error(self, n_episodes: int = 3) -> list[float]:
        """RMSE of the target model's open-loop prediction vs the real env, per step of deterministic sequences."""
        import gymnasium as gym

        model: SRL = self.model  # type: ignore[assignment]
        env = gym.make(self.env_id)
        j_len = model.seq_len
        errors = [[] for _ in range(j_len)]
        target = model.dynamics_trainer.dynamics_target
        for episode in range(n_episodes):
            obs, _ = env.reset(seed=self.seed + episode)
            prev, done = None, False
            while not done:
                actions = model.predict_sequence(obs[None], j_len, deterministic=True, prev_action=prev)[0]
                scaled = th.as_tensor(model.policy.scale_action(actions), dtype=th.float32)
                state = th.as_tensor(obs, dtype=th.float32)[None]
                for j in range(j_len):
                    obs, _, terminated, truncated, _ = env.step(actions[j])
                    state = target(state, scaled[j : j + 1])
                    errors[j].append(float(th.sqrt(((state[0] - th.as_tensor(obs)) ** 2).mean())))
                    done = terminated or truncated
                    if done:
                        break
                prev = actions[j]
        env.close()
        return [float(np.mean(e)) if e else float("nan") for e in errors]

    def _rollout_stats(self) -> dict:
        model: SRL = self.model  # type: ignore[assignment]
        data = model.replay_buffer.sample(256)
        target = model.dynamics_trainer.dynamics_target
        stats = {}
        with th.no_grad():
            for name, deterministic in (("det", True), ("sampled", False)):
                actions, _ = model.actor.rollout(data.observations, data.prev_actions, model.seq_len, deterministic)
                states = [data.observations.float()]
                for j in range(model.seq_len - 1):
                    states.append(target(states[-1], actions[:, j]))
                q = [
                    th.min(th.cat(model.critic(states[j], actions[:, j]), dim=1), dim=1).values.mean()
                    for j in range(model.seq_len)
                ]
                stats[f"min_q_{name}"] = [float(v) for v in q]
                stats[f"actions_{name}"] = actions
            gap = (stats.pop("actions_det") - stats.pop("actions_sampled")).abs().mean(dim=(0, 2))
            stats["action_gap_det_vs_sampled"] = [float(v) for v in gap]
        model.actor.optimizer.zero_grad()
        loss, _ = model.actor_loss(data, th.exp(model.log_ent_coef.detach()))
        loss.backward()
        stats["actor_grad_norm"] = float(
            th.sqrt(sum((p.grad**2).sum() for p in model.actor.parameters() if p.grad is not None))
        )
        model.actor.optimizer.zero_grad()
        return stats

    def _measure(self) -> None:
        model: SRL = self.model  # type: ignore[assignment]
        record: dict = {"step": int(model.num_timesteps), "wall_s": time.perf_counter() - self.start}
        record["losses"] = {k: float(np.mean(v)) for k, v in self.losses.items()}
        self.losses = {}
        record["actor"] = self._fas()
        record["model_error_per_j"] = self._model_error()
        record.update(self._rollout_stats())
        weights = copy.deepcopy(model.actor.state_dict())
        for tau, ema in zip(self.ema_taus, self.emas):
            model.actor.load_state_dict(ema.state_dict())
            record[f"ema_{tau:g}"] = self._fas()
        model.actor.load_state_dict(weights)
        if ARGS.checkpoints:
            model.save(os.path.join(ARGS.checkpoints, f"step_{record['step']}"))
        self.records.append(record)
        print(
            f"step {record['step']}: FAS {record['actor']['fas']:.3f} "
            + " ".join(f"ema{tau:g} {record[f'ema_{tau:g}']['fas']:.3f}" for tau in self.ema_taus)
            + f" | model err j=1,{model.seq_len // 2},{model.seq_len}: "
            + ", ".join(f"{record['model_error_per_j'][j]:.3f}" for j in (0, model.seq_len // 2 - 1, model.seq_len - 1))
            + f" | grad {record['actor_grad_norm']:.1f} | ent {record['losses'].get('train/ent_coef', float('nan')):.3f}",
            flush=True,
        )
        os.makedirs(os.path.dirname(os.path.abspath(self.out)), exist_ok=True)
        with open(self.out + ".tmp", "w") as f:
            json.dump({"config": vars(ARGS), "records": self.records}, f, indent=1)
        os.replace(self.out + ".tmp", self.out)


def plot(paths: list[str], out: str) -> None:
    """FAS per measurement (trained actor and each EMA) and the return at ASL 16 of the trained actor, one panel per run."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, len(paths), figsize=(5 * len(paths), 7), squeeze=False, sharey="row")
    for column, path in enumerate(paths):
        with open(path) as f:
            data = json.load(f)
        records, config = data["records"], data["config"]
        steps = [r["step"] for r in records]
        axes[0, column].plot(steps, [r["actor"]["fas"] for r in records], "k-o", ms=3, label="trained actor")
        for tau in config["ema_taus"]:
            axes[0, column].plot(steps, [r[f"ema_{tau:g}"]["fas"] for r in records], "--", label=f"EMA, tau {tau:g}")
        asls = [1, *range(2, 31, 2)]
        for k in (1, 8, 16, 24):
            i = asls.index(k)
            axes[1, column].plot(steps, [r["actor"]["mean_returns"][i] for r in records], label=f"ASL {k}")
        kwargs = {k: v for k, v in config["srl_kwargs"].items() if k != "actor_ema_tau"}
        axes[0, column].set_title(
            f"SRL-{config['seq_len']}, seed {config['seed']}" + (f", {kwargs}" if kwargs else ""), fontsize=9
        )
        axes[0, column].set_ylim(0.0, 1.0)
        axes[1, column].set_xlabel("primitive env steps")
        for ax in axes[:, column]:
            ax.grid(alpha=0.3)
    axes[0, 0].set_ylabel("FAS")
    axes[1, 0].set_ylabel("trained actor: mean return")
    axes[0, -1].legend(fontsize=7)
    axes[1, -1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


def main() -> None:
    global ARGS
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="Pendulum-v1")
    parser.add_argument("--seq-len", type=int, default=16)
    parser.add_argument("--seed", type=int, default=100)
    parser.add_argument("--budget", type=int, default=30_000)
    parser.add_argument("--learning-starts", type=int, default=1000)
    parser.add_argument("--eval-freq", type=int, default=2500)
    parser.add_argument("--fas-episodes", type=int, default=10)
    parser.add_argument("--ema-taus", type=float, nargs="*", default=[0.005, 0.001, 0.0002])
    parser.add_argument("--srl-kwargs", type=json.loads, default={}, help="extra SRL arguments as JSON")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--checkpoints", default=None, help="folder to save the model at every measurement")
    parser.add_argument(
        "--plot", nargs="+", default=None, help="plot these result JSONs into --out (a PNG) instead of training"
    )
    parser.add_argument("--out", required=True)
    ARGS = parser.parse_args()
    if ARGS.plot:
        plot(ARGS.plot, ARGS.out)
        return
    th.set_num_threads(ARGS.threads)
    model = SRL(
        "MlpSequencePolicy",
        ARGS.env,
        seq_len=ARGS.seq_len,
        learning_starts=ARGS.learning_starts,
        seed=ARGS.seed,
        **ARGS.srl_kwargs,
    )
    callback = SwingDiagnostics(ARGS.env, ARGS.eval_freq, ARGS.ema_taus, ARGS.fas_episodes, ARGS.out, seed=1000 + ARGS.seed)
    model.learn(ARGS.budget, callback=callback)


ARGS = argparse.Namespace()

if __name__ == "__main__":
    main()
