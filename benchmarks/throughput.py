"""
Training throughput, inference latency and peak memory of SRL against SB3 SAC, measured side by side.

Each measurement runs in a fresh subprocess (so peak resident memory is its own), alternating SAC and
SRL runs, with the same torch thread setting for every run of a row. Training: ``--updates`` gradient
steps after ``learning_starts`` (one update per env step, as in the paper), env steps/s over that phase.
Inference: median latency of one ``predict_sequence`` decision at batch 1 and its cost per primitive
action, against SAC's ``predict`` per step.

    python benchmarks/throughput.py --envs Pendulum-v1 Hopper-v5 --threads 1 default
    python benchmarks/throughput.py --resident-buffer   # peak memory once the 1e6 buffer is filled
    python benchmarks/throughput.py --envs Pendulum-v1 --threads 1 --precision fp32 bf16  # SAC and SRL at both
    python benchmarks/throughput.py ... --from-json a.json b.json   # the tables of earlier runs (their --json files)
    MALLOC_MMAP_THRESHOLD_=4000000000 MALLOC_TRIM_THRESHOLD_=40000000000 python benchmarks/throughput.py ...  # tuned malloc
    python benchmarks/throughput.py --device cuda --precision fp32 bf16   # on a GPU (benchmarks/cuda_throughput.sh)

On CUDA the timed phase ends with a device synchronisation, peak GPU memory (``torch.cuda.max_memory_allocated``)
is reported beside the process's peak RSS.
"""

import argparse
import json
import resource
import subprocess
import sys
import time
from collections import Counter
from typing import Any

import numpy as np
from malloc_tuning import malloc_setting

LEARNING_STARTS = 1000


def touch_unused_buffer(buffer) -> None:
    """Make the whole replay buffer resident, as it is once a long run has filled it (the unused rows stay zeros)."""
    for value in vars(buffer).values():
        if isinstance(value, np.ndarray) and value.ndim >= 1 and len(value) == buffer.buffer_size:
            value[buffer.pos :] = 0


def make_model(
    algo: str,
    j: int,
    env_id: str,
    precision: str,
    buffer_size: int = 1_000_000,
    sac_fused_adam: bool = False,
    device: str = "cpu",
    paper_loss: bool = False,
) -> Any:
    """
    :param algo: ``"sac"`` (SB3 SAC with the precision option), ``"srl"``, ``"latent"`` (latent SRL) or ``"gpm"``
    :param j: SRL's seq_len, GPM's plan length (ignored for SAC)
    :param env_id: Gymnasium env id
    :param precision: ``"fp32"`` or ``"bf16"``
    :param buffer_size: Replay buffer size
    :param sac_fused_adam: SAC with PyTorch's fused Adam (SRL's default), not SB3's default Adam
    :param device: ``"cpu"`` or ``"cuda"``
    :param paper_loss: SRL with the paper's actor loss (``termination_model=False``), not the default's
    :return: The model, on ``device``, seed 0, ``LEARNING_STARTS`` random steps before training, one update per env step
    """
    from sb3_srl import GPM, SRL
    from sb3_srl.baselines import MixedPrecisionSAC

    common = dict(learning_starts=LEARNING_STARTS, buffer_size=buffer_size, seed=0, device=device)
    if algo == "sac":
        policy_kwargs = dict(optimizer_kwargs=dict(fused=True)) if sac_fused_adam else None
        return MixedPrecisionSAC("MlpPolicy", env_id, precision=precision, policy_kwargs=policy_kwargs, **common)
    if algo == "gpm":
        return GPM("MlpPolicy", env_id, plan_length=j, **common)
    return SRL(
        "LatentMlpSequencePolicy" if algo == "latent" else "MlpSequencePolicy",
        env_id,
        seq_len=j,
        policy_delay=4,
        precision=precision,
        **({"termination_model": False} if paper_loss else {}),
        **common,
    )


def worker(
    algo: str,
    j: int,
    env_id: str,
    threads: str,
    updates: int,
    buffer_size: int,
    resident_buffer: bool,
    precision: str,
    device: str = "cpu",
) -> dict:
    import torch as th

    if threads != "default":
        th.set_num_threads(int(threads))
    model = make_model(algo, j, env_id, precision, buffer_size, device=device)
    model.learn(LEARNING_STARTS)
    if resident_buffer:
        touch_unused_buffer(model.replay_buffer)
    cuda = model.device.type == "cuda"
    if cuda:
        th.cuda.synchronize()
        th.cuda.reset_peak_memory_stats()
    start = time.perf_counter()
    model.learn(updates, reset_num_timesteps=False)
    if cuda:
        th.cuda.synchronize()  # the timed phase ends when the GPU's queued work does
    elapsed = time.perf_counter() - start
    obs = model.get_env().reset()
    latencies: dict[str, float] = {}
    if algo == "sac":
        latencies["predict_per_step_us"] = _median_us(lambda: model.predict(obs, deterministic=True))
    else:
        for k in (16, 30):
            latencies[f"decision_{k}_us"] = _median_us(lambda k=k: model.predict_sequence(obs, n_actions=k))
            latencies[f"per_action_{k}_us"] = latencies[f"decision_{k}_us"] / k
    return {
        "algo": algo,
        "j": j,
        "precision": getattr(model, "precision", "fp32"),
        "env": env_id,
        "threads": th.get_num_threads(),
        "steps_per_s": updates / elapsed,
        "updates": updates,
        "buffer_size": buffer_size,
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "device": str(model.device),
        **({"peak_gpu_mb": th.cuda.max_memory_allocated() / 2**20, "gpu": th.cuda.get_device_name()} if cuda else {}),
        "malloc": malloc_setting(),
        **latencies,
    }


def _median_us(call, n: int = 300) -> float:
    for _ in range(20):
        call()
    times = []
    for _ in range(n):
        start = time.perf_counter()
        call()
        times.append(time.perf_counter() - start)
    return float(np.median(times) * 1e6)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", nargs="+", default=["Pendulum-v1", "Hopper-v5"])
    parser.add_argument("--js", nargs="+", type=int, default=[4, 16])
    parser.add_argument("--threads", nargs="+", default=["1", "default"], help="torch thread settings, e.g. 1 default")
    parser.add_argument("--updates", type=int, default=2000, help="timed gradient steps after learning_starts")
    parser.add_argument("--buffer-size", type=int, default=1_000_000)
    parser.add_argument("--repeats", type=int, default=1, help="alternating rounds (SAC, SRL-J..., SAC, ...)")
    parser.add_argument(
        "--resident-buffer",
        action="store_true",
        help="touch every row of every run's replay buffer first: peak memory as in a run that has filled it",
    )
    parser.add_argument(
        "--precision", nargs="+", choices=["fp32", "bf16"], default=["fp32"], help="precisions to time SAC and SRL at"
    )
    parser.add_argument("--device", choices=["cpu", "cuda"], default="cpu", help="where the models train")
    parser.add_argument("--json", default=None, help="also write the raw results here")
    parser.add_argument(
        "--from-json", nargs="+", default=None, help="print the tables of earlier --json files instead of measuring"
    )
    parser.add_argument(
        "--worker",
        nargs=9,
        metavar=("ALGO", "J", "ENV", "THREADS", "UPDATES", "BUFFER", "RESIDENT", "PRECISION", "DEVICE"),
        help=argparse.SUPPRESS,
    )
    args = parser.parse_args()
    if args.worker:
        algo, j, env_id, threads, updates, buffer_size, resident, precision, device = args.worker
        result = worker(algo, int(j), env_id, threads, int(updates), int(buffer_size), resident == "1", precision, device)
        print(json.dumps(result))
        return
    if args.device == "cuda" and not args.from_json:
        import torch as th

        if not th.cuda.is_available():
            parser.error("--device cuda, but torch sees no CUDA device (torch.cuda.is_available() is False)")

    # SAC fp32 (SB3's SAC exactly) is the reference of the ratios; SAC and SRL at each precision asked for
    configurations = [
        *[("sac", 1, precision) for precision in args.precision],
        *[("srl", j, precision) for j in args.js for precision in args.precision],
    ]
    if args.from_json:
        results = []
        for path in args.from_json:
            with open(path) as f:
                results += json.load(f)
    else:
        results = []
        for env_id in args.envs:
            for threads in args.threads:
                for _ in range(args.repeats):
                    for algo, j, precision in configurations:
                        cmd = [
                            sys.executable,
                            __file__,
                            "--worker",
                            algo,
                            str(j),
                            env_id,
                            threads,
                            str(args.updates),
                            str(args.buffer_size),
                            str(int(args.resident_buffer)),
                            precision,
                            args.device,
                        ]
                        out = subprocess.run(cmd, capture_output=True, text=True, check=True)
                        results.append(json.loads(out.stdout.strip().splitlines()[-1]))
                        print(
                            f"  measured {env_id} {algo}-{j} {precision} threads={threads}: "
                            f"{results[-1]['steps_per_s']:.1f} steps/s",
                            file=sys.stderr,
                        )
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=1)

    keys = ("env", "threads", "algo", "j", "precision")
    if args.from_json:
        # What the files hold, not what this command line would have measured
        measured = {(r["algo"], r["j"], r["precision"]) for r in results}
        configurations = sorted(measured, key=lambda c: (c[0] != "sac", c[1], c[2] != "fp32"))
        args.envs = list(dict.fromkeys(r["env"] for r in results))
        args.updates = results[0].get("updates", "?")
        args.buffer_size = results[0].get("buffer_size", "?")
    rounds = max(Counter(tuple(r[key] for key in keys) for r in results).values())
    mallocs = ", ".join(sorted({r.get("malloc", malloc_setting()) for r in results}))
    devices = ", ".join(sorted({r.get("gpu", r.get("device", "cpu")) for r in results}))
    gpu = any("peak_gpu_mb" in r for r in results)
    print(
        f"\nTraining: {args.updates} updates after {LEARNING_STARTS} random steps, buffer {args.buffer_size}"
        f"{' (made resident first)' if args.resident_buffer else ''}, mean and std over {rounds} alternating round(s); "
        f"device: {devices}; malloc: {mallocs}"
    )
    print(
        f"{'env':<14}{'threads':>8}{'algo':>22}{'steps/s':>10}{'+- std':>8}{'/SAC fp32':>10}{'/SAC same':>10}"
        f"{'peak RSS MB':>13}{'RSS/SAC':>9}" + (f"{'peak GPU MB':>13}{'GPU/SAC':>9}" if gpu else "")
    )
    for env_id in args.envs:
        for threads in {r["threads"] for r in results if r["env"] == env_id}:
            rows = [r for r in results if r["env"] == env_id and r["threads"] == threads]

            def group(algo: str, j: int, precision: str, rows: list[dict] = rows) -> list[dict]:
                return [r for r in rows if r["algo"] == algo and r["j"] == j and r["precision"] == precision]

            def speed(runs: list[dict]) -> float:
                return float(np.mean([r["steps_per_s"] for r in runs])) if runs else float("nan")

            def spread(runs: list[dict]) -> float:
                # Population std over the rounds: how much the machine's speed moved between them
                return float(np.std([r["steps_per_s"] for r in runs])) if runs else float("nan")

            # The reference is SAC fp32 when it was measured (a bf16-only run compares with SAC bf16)
            sac = group("sac", 1, "fp32") or group("sac", 1, args.precision[0])
            sac_rss = np.mean([r["peak_rss_mb"] for r in sac])
            sac_gpu = np.mean([r.get("peak_gpu_mb", np.nan) for r in sac])
            for algo, j, precision in configurations:
                runs = group(algo, j, precision)
                rss = np.mean([r["peak_rss_mb"] for r in runs])
                name = f"SAC {precision}" if algo == "sac" else f"SRL-{j} {precision}"
                same = speed(runs) / speed(group("sac", 1, precision))
                ratios = f"{speed(runs) / speed(sac):>10.2f}{same:>10.2f}{rss:>13.0f}{rss / sac_rss:>9.2f}"
                if gpu:
                    gpu_mb = np.mean([r.get("peak_gpu_mb", np.nan) for r in runs])
                    ratios += f"{gpu_mb:>13.0f}{gpu_mb / sac_gpu:>9.2f}"
                print(f"{env_id:<14}{threads:>8}{name:>22}{speed(runs):>10.1f}{spread(runs):>8.1f}{ratios}")
    print("\nInference at batch 1 (median microseconds)")
    print(
        f"{'env':<14}{'threads':>8}{'algo':>8}{'decision k=16':>15}{'per action':>12}{'decision k=30':>15}{'per action':>12}"
    )
    for r in results:
        if r["algo"] == "sac":
            print(f"{r['env']:<14}{r['threads']:>8}{'SAC':>8}{'':>15}{r['predict_per_step_us']:>12.0f}  {r['precision']}")
        else:
            print(
                f"{r['env']:<14}{r['threads']:>8}{'SRL-' + str(r['j']):>8}{r['decision_16_us']:>15.0f}"
                f"{r['per_action_16_us']:>12.0f}{r['decision_30_us']:>15.0f}{r['per_action_30_us']:>12.0f}  {r['precision']}"
            )


if __name__ == "__main__":
    main()
