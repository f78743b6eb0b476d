"""
Training throughput of SRL against SB3 SAC with the models interleaved in one process, for a machine whose
speed drifts between runs: every model trains ``--chunk`` env steps in turn, for ``--rounds`` rounds (the order
rotated each round), so that each round's ratio to SAC fp32 compares runs a few seconds apart. Per configuration:
the mean ratio, the std of the rounds' ratios (the drift), the standard error of the mean ratio and the median.
``throughput.py`` runs each configuration in its own process instead (with its peak memory, not measured here).

    python benchmarks/throughput_interleaved.py --envs Pendulum-v1 Hopper-v5 --threads 1
    python benchmarks/throughput_interleaved.py --configs sac:fp32 srl16:fp32 srl16:bf16
    python benchmarks/throughput_interleaved.py --configs sac:fp32 sac:fp32:fusedadam srl16:bf16
    python benchmarks/throughput_interleaved.py --configs sac:fp32 srl16:fp32 srl16:fp32:paper
    python benchmarks/throughput_interleaved.py --envs Hopper-v5 --threads 1 --configs sac:fp32 srl16:fp32 latent16:fp32
    python benchmarks/throughput_interleaved.py --envs Pendulum-v1 --threads 1 --configs sac:fp32 srl16:fp32 gpm3:fp32
"""

import argparse
import subprocess
import sys
import time

import numpy as np
from malloc_tuning import malloc_setting
from throughput import LEARNING_STARTS, make_model

DEFAULT_CONFIGS = ["sac:fp32", "sac:fp32:fusedadam", "sac:bf16", "srl16:bf16", "srl16:fp32"]


def parse_config(config: str) -> tuple[str, int, str, str]:
    """
    :param config: ``sac:PRECISION``, ``sac:PRECISION:fusedadam`` (SAC with SRL's fused Adam), ``srlJ:PRECISION``
        (e.g. ``srl16:bf16``, with ``:paper`` for the paper's actor loss, ``termination_model=False``, instead of
        the default's), ``latentJ:PRECISION`` (latent SRL) or ``gpmL:fp32`` (GPM with plans of L, its defaults)
    :return: algo, J, precision, and the variant: ``"fusedadam"``, ``"paper"`` or ``""``
    """
    parts = config.split(":")
    if parts[0] == "sac" and (len(parts) == 2 or (len(parts) == 3 and parts[2] == "fusedadam")):
        return "sac", 1, parts[1], parts[2] if len(parts) == 3 else ""
    for algo in ("srl", "latent"):
        if (
            parts[0].startswith(algo)
            and parts[0][len(algo) :].isdigit()
            and (len(parts) == 2 or (len(parts) == 3 and parts[2] == "paper"))
        ):
            return algo, int(parts[0][len(algo) :]), parts[1], parts[2] if len(parts) == 3 else ""
    if parts[0].startswith("gpm") and parts[0][3:].isdigit() and parts[1:] == ["fp32"]:
        return "gpm", int(parts[0][3:]), "fp32", ""
    raise ValueError(
        f"bad configuration {config!r}: use sac:PRECISION[:fusedadam], srlJ:PRECISION[:paper], latentJ:PRECISION[:paper] "
        "or gpmL:fp32 (e.g. srl16:bf16)"
    )


def worker(env_id: str, threads: str, configs: list[str], chunk: int, rounds: int) -> None:
    import torch as th

    if threads != "default":
        th.set_num_threads(int(threads))
    models = []
    for config in configs:
        algo, j, precision, variant = parse_config(config)
        model = make_model(algo, j, env_id, precision, sac_fused_adam=variant == "fusedadam", paper_loss=variant == "paper")
        model.learn(LEARNING_STARTS + chunk)  # random steps, then a first chunk of updates as warm-up
        models.append(model)
    speeds = np.zeros((rounds, len(models)))
    for r in range(rounds):
        for k in range(len(models)):
            i = (k + r) % len(models)
            start = time.perf_counter()
            models[i].learn(chunk, reset_num_timesteps=False)
            speeds[r, i] = chunk / (time.perf_counter() - start)
    print(f"\n{env_id}, torch threads {th.get_num_threads()}, {rounds} rounds of {chunk} env steps")
    print(f"malloc: {malloc_setting()}")
    print(f"{'configuration':<24}{'steps/s':>10}{'+- std':>8}{'/SAC fp32':>11}{'+- std':>8}{'+- s.e.':>9}{'median':>8}")
    reference = configs.index("sac:fp32") if "sac:fp32" in configs else 0
    for i, config in enumerate(configs):
        ratios = speeds[:, i] / speeds[:, reference]
        # The spread of single rounds (std) is the machine's drift; the mean's own uncertainty is its standard error
        sem = ratios.std(ddof=1) / np.sqrt(rounds) if rounds > 1 else float("nan")
        print(
            f"{config:<24}{speeds[:, i].mean():>10.1f}{speeds[:, i].std():>8.1f}{ratios.mean():>11.2f}{ratios.std():>8.2f}"
            f"{sem:>9.2f}{np.median(ratios):>8.2f}",
            flush=True,
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", nargs="+", default=["Pendulum-v1", "Hopper-v5"])
    parser.add_argument("--threads", nargs="+", default=["1", "default"], help="torch thread settings, e.g. 1 default")
    parser.add_argument(
        "--configs",
        nargs="+",
        default=DEFAULT_CONFIGS,
        help="sac:PRECISION[:fusedadam], srlJ/latentJ:PRECISION[:paper], gpmL:fp32",
    )
    parser.add_argument("--chunk", type=int, default=100, help="env steps (one update each) per model per round")
    parser.add_argument("--rounds", type=int, default=10)
    parser.add_argument("--worker", nargs=2, metavar=("ENV", "THREADS"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    for config in args.configs:
        parse_config(config)
    if args.worker:
        worker(*args.worker, args.configs, args.chunk, args.rounds)
        return
    # One process per env and thread setting: torch's thread count is set once per process
    for env_id in args.envs:
        for threads in args.threads:
            cmd = [sys.executable, __file__, "--worker", env_id, threads, "--chunk", str(args.chunk)]
            cmd += ["--rounds", str(args.rounds), "--configs", *args.configs]
            subprocess.run(cmd, check=True)


if __name__ == "__main__":
    main()
