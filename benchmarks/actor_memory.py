"""
What SRL's actor update adds to peak memory, configuration by configuration, each in a fresh process.

Each run: 600 env steps on Pendulum-v1 (300 random, 300 with one update per step), a 10,000-row buffer,
1 torch thread unless told; it prints the run's peak RSS and the actor update's time (best of 4 rounds of 10).

    python benchmarks/actor_memory.py
    python benchmarks/actor_memory.py --threads 2
    python benchmarks/actor_memory.py --malloc-diagnostic   # glibc returns every block >= 64 KiB when freed
"""

import argparse
import json
import os
import resource
import subprocess
import sys
import time

CONFIGS = {
    "SAC": "the baseline",
    "SRL-16, actor never updated": "everything of SRL but its actor update",
    "SRL-16": "the defaults (actor update in 128-row passes on CPU)",
    "SRL-16, one-pass actor update": "actor_micro_batch_size=256: the whole batch in one pass",
    "SRL-16, 1,024-row critic chunks": "ChunkedMinQ with 1,024 rows per call instead of 256",
    "SRL-16, recompute_rollout": "policy_kwargs=dict(recompute_rollout=True)",
}


def worker(config: str, threads: int) -> dict:
    import torch as th

    th.set_num_threads(threads)
    from stable_baselines3 import SAC

    from sb3_srl import SRL
    from sb3_srl.common import min_q

    common = dict(learning_starts=300, buffer_size=10_000, seed=0, device="cpu")
    if config == "SAC":
        SAC("MlpPolicy", "Pendulum-v1", **common).learn(600)
        return {"config": config, "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}
    kwargs: dict = dict(seq_len=16, **common)
    if config.endswith("one-pass actor update"):
        kwargs["actor_micro_batch_size"] = 256
    if config.endswith("recompute_rollout"):
        kwargs["policy_kwargs"] = dict(recompute_rollout=True)
    if config.endswith("never updated"):
        kwargs["policy_delay"] = 10**9
    if "1,024-row" in config:
        min_q.CHUNK_ROWS = 1024
    model = SRL("MlpSequencePolicy", "Pendulum-v1", **kwargs)
    if config.endswith("never updated"):
        model._n_updates = 1  # the actor updates when the global update counter is a multiple of policy_delay
    model.learn(600)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    data = model.replay_buffer.sample(256)
    ent_coef = model._current_ent_coef()
    best = float("inf")
    for _ in range(4):
        start = time.perf_counter()
        for _ in range(10):
            model._actor_step(data, ent_coef)
        best = min(best, (time.perf_counter() - start) / 10 * 1000)
    return {"config": config, "peak_rss_mb": peak, "actor_update_ms": best}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--malloc-diagnostic", action="store_true", help="MALLOC_MMAP_THRESHOLD_=65536 in every run")
    parser.add_argument("--threads", type=int, default=1, help="torch threads in every run")
    parser.add_argument("--worker", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        print(json.dumps(worker(args.worker, args.threads)))
        return
    env = dict(os.environ)
    if args.malloc_diagnostic:
        env["MALLOC_MMAP_THRESHOLD_"] = "65536"
    diagnostic = ", MALLOC_MMAP_THRESHOLD_=65536" if args.malloc_diagnostic else ""
    threads = "1 torch thread" if args.threads == 1 else f"{args.threads} torch threads"
    print(f"Pendulum-v1, 600 steps, buffer 10,000, {threads}{diagnostic}")
    print(f"{'configuration':<34}{'peak RSS MB':>12}{'actor update ms':>17}  what")
    for config, what in CONFIGS.items():
        out = subprocess.run(
            [sys.executable, __file__, "--worker", config, "--threads", str(args.threads)],
            capture_output=True,
            text=True,
            check=True,
            env=env,
        )
        result = json.loads(out.stdout.strip().splitlines()[-1])
        actor = f"{result['actor_update_ms']:.1f}" if "actor_update_ms" in result else ""
        print(f"{config:<34}{result['peak_rss_mb']:>12.0f}{actor:>17}  {what}")


if __name__ == "__main__":
    main()
