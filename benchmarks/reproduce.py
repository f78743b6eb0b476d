"""
Reproduce the paper side by side: SRL-J, SAC-J, chunked SAC and online planning on one env, FAS for each.

Every run trains with the paper's settings for a budget in primitive steps, evaluates every ``--eval-freq``
primitive steps at its training J (10 deterministic episodes, EvalCallback), and the best checkpoint is
evaluated for FAS (16 ASLs x 10 episodes). One JSON per run under ``--out``; finished runs are skipped
(resumable). ``--jobs`` runs that many single-threaded runs side by side.

    python benchmarks/reproduce.py run --env Pendulum-v1 --algos srl sac --js 2 4 8 16 --seeds 0 1 2 --jobs 2
    python benchmarks/reproduce.py run --env Pendulum-v1 --algos chunked --js 16 --planning-js 16 --seeds 0 1 2
    python benchmarks/reproduce.py summary --out benchmarks/results/Pendulum-v1

Algorithms: ``srl`` (SRL-J), ``sac`` (SAC-J: SAC with its action repeated J times; J=1 is SAC), ``chunked``
(SB3 SAC whose action is the whole J-action chunk, open loop). ``--planning-js``: after an SRL-J run, also
evaluate online planning with that run's own model. In the background: ``nohup python benchmarks/reproduce.py
run ... > run.log 2>&1 &`` (progress in ``--out``/progress.log).
"""

import argparse
import json
import os
import platform
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass
from multiprocessing import get_context
from typing import Any

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from paper_numbers import PAPER_FAS

BUDGETS = {
    "Pendulum-v1": 30_000,
    "LunarLanderContinuous-v3": 500_000,
    "Reacher-v5": 500_000,
    "Hopper-v5": 1_000_000,
    "Walker2d-v5": 1_000_000,
    "InvertedPendulum-v5": 1_000_000,
    "InvertedDoublePendulum-v5": 1_000_000,
    "Swimmer-v5": 1_000_000,
    "Ant-v5": 5_000_000,
    "HalfCheetah-v5": 5_000_000,
    "Humanoid-v5": 10_000_000,
}
ALGOS = ("srl", "sac", "chunked")
LABELS = {"srl": "SRL", "sac": "SAC", "chunked": "chunked SAC", "planning": "online planning"}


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

    @property
    def name(self) -> str:
        return f"{self.algo}-{self.j}-s{self.seed}"

    def path(self, algo: str | None = None) -> str:
        return os.path.join(self.out, f"{algo or self.algo}-{self.j}-s{self.seed}.json")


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
        "sb3_srl": sb3_srl.__version__,
        "machine": f"{platform.machine()}, {os.cpu_count()} cores",
    }


def train_and_evaluate(spec: RunSpec) -> list[str]:
    """Train one run, evaluate its best checkpoint for FAS, write its JSON (and online planning's)."""
    import torch as th
    from stable_baselines3 import SAC
    from stable_baselines3.common.callbacks import EvalCallback
    from stable_baselines3.common.env_util import make_vec_env

    from sb3_srl import SRL, SequenceVecWrapper, evaluate_fas
    from sb3_srl.common.baselines import ChunkedPolicy, ChunkReplayBuffer, OnlinePlanningPolicy

    th.set_num_threads(1)
    run_dir = os.path.join(spec.out, "models", spec.name)
    os.makedirs(run_dir, exist_ok=True)

    def make_env(seed: int):
        venv = make_vec_env(spec.env_id, n_envs=1, seed=seed)
        if spec.algo == "sac" and spec.j > 1:
            return SequenceVecWrapper(venv, seq_len=spec.j, mode="repeat")
        if spec.algo == "chunked":
            return SequenceVecWrapper(venv, seq_len=spec.j, mode="sequence")
        return venv

    # SAC-J and chunked SAC take one VecEnv step per decision: their counters run in decisions
    per_decision = spec.j if spec.algo in ("sac", "chunked") else 1
    env = make_env(spec.seed)
    if spec.algo == "srl":
        model = SRL("MlpSequencePolicy", env, seq_len=spec.j, learning_starts=spec.learning_starts, seed=spec.seed)
    else:
        kwargs: dict[str, Any] = {}
        if spec.algo == "chunked":
            kwargs = dict(replay_buffer_class=ChunkReplayBuffer, replay_buffer_kwargs=dict(gamma=0.99))
        model = SAC("MlpPolicy", env, learning_starts=spec.learning_starts // per_decision, seed=spec.seed, **kwargs)
    eval_callback = EvalCallback(
        make_env(spec.seed + 10_000),
        n_eval_episodes=spec.eval_episodes,
        eval_freq=max(spec.eval_freq // per_decision, 1),
        best_model_save_path=run_dir,
        deterministic=True,
        verbose=0,
    )
    start = time.perf_counter()
    model.learn(spec.budget // per_decision, callback=eval_callback)
    train_time = time.perf_counter() - start
    model.save(os.path.join(run_dir, "final_model"))
    best = type(model).load(os.path.join(run_dir, "best_model.zip"), device="cpu")

    policies = {spec.algo: ChunkedPolicy(best, env.primitive_action_space) if spec.algo == "chunked" else best}
    if spec.planning:
        policies["planning"] = OnlinePlanningPolicy(best)
    written = []
    for algo, policy in policies.items():
        start = time.perf_counter()
        result = evaluate_fas(policy, spec.env_id, n_eval_episodes=spec.fas_episodes, seed=1000 + spec.seed)
        record = {
            **{k: v for k, v in asdict(spec).items() if k not in ("out", "planning")},
            "algo": algo,
            "label": f"{LABELS[algo]}-{spec.j}" if (algo, spec.j) != ("sac", 1) else "SAC",
            "fas": result.fas,
            "asls": result.asls,
            "mean_returns": result.mean_returns,
            "std_returns": result.std_returns,
            "decisions_per_episode": result.decisions_per_episode,
            "best_eval_return_at_j": float(eval_callback.best_mean_reward),
            "train_wall_clock_s": train_time,
            "train_primitive_steps_per_s": spec.budget / train_time,
            "fas_eval_wall_clock_s": time.perf_counter() - start,
            "torch_threads": th.get_num_threads(),
            "versions": versions(),
            "command": " ".join([sys.executable, *sys.argv]),
        }
        path = spec.path(algo)
        with open(path + ".tmp", "w") as f:
            json.dump(record, f, indent=1)
        os.replace(path + ".tmp", path)  # a run is finished only once its JSON is complete
        written.append(path)
    env.close()
    return written


def run(args: argparse.Namespace) -> None:
    from tqdm.auto import tqdm

    budget = args.budget or BUDGETS.get(args.env)
    if budget is None:
        raise SystemExit(f"No default budget for {args.env}: give --budget.")
    learning_starts = (
        args.learning_starts if args.learning_starts is not None else (1000 if args.env == "Pendulum-v1" else 10_000)
    )
    eval_freq = args.eval_freq or (2500 if args.env in ("Pendulum-v1", "LunarLanderContinuous-v3") else 5000)
    out = args.out or os.path.join("benchmarks", "results", args.env)
    os.makedirs(out, exist_ok=True)
    specs = []
    for algo in args.algos:
        for j in args.js:
            if algo in ("srl", "chunked") and j == 1:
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
                        algo == "srl" and j in args.planning_js,
                        out,
                    )
                )
    todo = [s for s in specs if not (os.path.isfile(s.path()) and (not s.planning or os.path.isfile(s.path("planning"))))]
    # Longest first (SRL with long sequences), so that parallel jobs finish together
    todo.sort(key=lambda s: (s.algo != "srl", -s.j if s.algo == "srl" else s.j))
    print(f"{len(specs)} runs, {len(specs) - len(todo)} already finished, {len(todo)} to do, {args.jobs} at a time -> {out}")
    log = open(os.path.join(out, "progress.log"), "a")
    with ProcessPoolExecutor(max_workers=args.jobs, mp_context=get_context("spawn")) as pool:
        futures = {pool.submit(train_and_evaluate, spec): spec for spec in todo}
        with tqdm(total=len(todo), desc=f"{args.env} runs", unit="run") as bar:
            for future in as_completed(futures):
                spec = futures[future]
                try:
                    written = future.result()
                    message = f"{time.strftime('%H:%M:%S')} done {spec.name}: {', '.join(map(os.path.basename, written))}"
                except Exception as error:  # one failed run must not stop the others
                    message = f"{time.strftime('%H:%M:%S')} FAILED {spec.name}: {error!r}"
                print(message, file=log, flush=True)
                bar.write(message)
                bar.update(1)
    summary(argparse.Namespace(out=out))


def summary(args: argparse.Namespace) -> None:
    """Table (mean +- population std over seeds) and FAS-vs-ASL plot of the finished runs in ``args.out``."""
    records = []
    for name in sorted(os.listdir(args.out)):
        if name.endswith(".json"):
            with open(os.path.join(args.out, name)) as f:
                records.append(json.load(f))
    if not records:
        raise SystemExit(f"No finished runs in {args.out}.")
    env_id = records[0]["env_id"]
    groups: dict[tuple[str, int], list[dict]] = {}
    for r in records:
        groups.setdefault((r["algo"], r["j"]), []).append(r)
    order = sorted(groups, key=lambda key: (["srl", "sac", "chunked", "planning"].index(key[0]), key[1]))
    paper = PAPER_FAS.get(env_id, {})
    columns = ["J", "seeds", "FAS (mean +- std)", "paper FAS", "return at ASL 1", "return at ASL 30", "train s/run", "steps/s"]
    lines = [f"| {env_id} | " + " | ".join(columns) + " |", "|" + " --- |" * (len(columns) + 1)]
    for algo, j in order:
        rs = groups[(algo, j)]
        fas_values = np.array([r["fas"] for r in rs])
        returns = np.array([r["mean_returns"] for r in rs])
        paper_value = paper.get((algo, j))
        cells = [
            rs[0]["label"],
            str(j),
            str(len(rs)),
            f"{fas_values.mean():.2f} +- {fas_values.std(ddof=0):.2f}",
            "" if paper_value is None else f"{paper_value:.2f}",
            f"{returns[:, 0].mean():.0f}",
            f"{returns[:, -1].mean():.0f}",
            f"{np.mean([r['train_wall_clock_s'] for r in rs]):.0f}",
            f"{np.mean([r['train_primitive_steps_per_s'] for r in rs]):.0f}",
        ]
        lines.append("| " + " | ".join(cells) + " |")
    table = "\n".join(lines)
    print(table)
    first = records[0]
    machine = first["versions"]
    footer = (
        f"\nBudget {first['budget']} primitive steps, learning_starts {first['learning_starts']}, evaluation every "
        f"{first['eval_freq']} steps ({first['eval_episodes']} episodes, at the training J), best checkpoint evaluated "
        f"for FAS ({first['fas_episodes']} episodes per ASL). torch threads per run: {first['torch_threads']}. "
        f"Machine: {machine['machine']}; torch {machine['torch']}, SB3 {machine['stable_baselines3']}.\n"
    )
    with open(os.path.join(args.out, "summary.md"), "w") as f:
        f.write(table + "\n" + footer)
    plot(groups, order, env_id, os.path.join(args.out, "fas_vs_asl.png"))
    print(footer)


def plot(groups: dict, order: list, env_id: str, path: str) -> None:
    from sb3_srl.common.plotting import Curve, plot_fas_curves

    curves = []
    for key in order:
        rs = groups[key]
        returns = np.array([r["mean_returns"] for r in rs])
        label = f"{rs[0]['label']} (FAS {np.mean([r['fas'] for r in rs]):.2f}, {len(rs)} seeds)"
        curves.append(Curve(label, rs[0]["asls"], returns.mean(axis=0), returns.std(axis=0)))
    plot_fas_curves(curves, f"{env_id}: return vs. decision interval (mean +- std over seeds)", path)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("run", help="train and evaluate a grid of runs (resumable)")
    p.add_argument("--env", default="Pendulum-v1")
    p.add_argument("--algos", nargs="+", choices=ALGOS, default=["srl", "sac"])
    p.add_argument("--js", nargs="+", type=int, default=[1, 2, 4, 8, 16], help="J values (SRL and chunked skip J=1)")
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    p.add_argument("--planning-js", nargs="*", type=int, default=[], help="also evaluate online planning for SRL-J runs")
    p.add_argument("--budget", type=int, default=None, help="primitive steps per run (default: the paper's for the env)")
    p.add_argument("--learning-starts", type=int, default=None, help="default: 1000 for Pendulum, else 10000")
    p.add_argument("--eval-freq", type=int, default=None, help="primitive steps between evaluations at J")
    p.add_argument("--eval-episodes", type=int, default=10)
    p.add_argument("--fas-episodes", type=int, default=10)
    p.add_argument("--jobs", type=int, default=2, help="runs side by side, one torch thread each")
    p.add_argument("--out", default=None, help="results folder (default: benchmarks/results/ENV)")
    s = sub.add_parser("summary", help="table and plot of the finished runs")
    s.add_argument("--out", required=True)
    args = parser.parse_args()
    if args.command == "run":
        run(args)
    else:
        summary(args)


if __name__ == "__main__":
    main()
