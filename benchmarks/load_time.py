"""
Time to first action on a fresh machine: ``SRL.load`` of a saved model plus one ``predict_sequence``, in a new
Python process whose ``TORCH_EXTENSIONS_DIR`` is empty (nothing built or cached), as a user evaluating, exporting
or deploying a downloaded model meets it. Also the same for the constructor.

    python benchmarks/load_time.py --env Pendulum-v1 --seq-len 16 --repeats 3
"""

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time

LOAD = """
import time, numpy as np, sys
start = time.perf_counter()
from sb3_srl import SRL
model = SRL.load(sys.argv[1])
model.predict_sequence(np.zeros(model.observation_space.shape, np.float32))
print(time.perf_counter() - start)
"""

CONSTRUCT = """
import time, sys
start = time.perf_counter()
from sb3_srl import SRL
SRL("MlpSequencePolicy", sys.argv[1], seq_len=int(sys.argv[2]))
print(time.perf_counter() - start)
"""


def fresh_process_seconds(code: str, *args: str) -> tuple[float, float]:
    """:return: The wall-clock and CPU (user + system) seconds of a new process running ``code``"""
    with tempfile.TemporaryDirectory() as extensions:
        env = {**os.environ, "TORCH_EXTENSIONS_DIR": extensions}
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        start = time.perf_counter()
        run = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, env=env, timeout=1800)
        wall = time.perf_counter() - start
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        if run.returncode != 0:
            raise SystemExit(run.stderr)
        if os.listdir(extensions):
            print(f"  (it built or cached something in TORCH_EXTENSIONS_DIR: {os.listdir(extensions)})")
        return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="Pendulum-v1")
    parser.add_argument("--seq-len", type=int, default=16)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    from sb3_srl import SRL

    with tempfile.TemporaryDirectory() as folder:
        path = os.path.join(folder, "model.zip")
        SRL("MlpSequencePolicy", args.env, seq_len=args.seq_len).save(path)
        load = os.getloadavg()[0]
        print(f"{args.env}, SRL-{args.seq_len}, a fresh process each, empty TORCH_EXTENSIONS_DIR, load average {load:.1f}")
        for name, code, code_args in (
            ("SRL.load + predict_sequence", LOAD, [path]),
            ("SRL(...) construction", CONSTRUCT, [args.env, str(args.seq_len)]),
        ):
            runs = [fresh_process_seconds(code, *code_args) for _ in range(args.repeats)]
            walls, cpus = (", ".join(f"{t:.1f}" for t in column) for column in zip(*runs))
            print(f"  {name:28s} wall {walls} s (min {min(r[0] for r in runs):.1f});  CPU {cpus} s")


if __name__ == "__main__":
    main()
