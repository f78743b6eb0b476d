"""
Where the alpha-order candidate (``reproduce.py run --candidate alphamix``) trusted the model: alpha_j, the weight of
the through-the-model gradient at position j of the sequence, over training, one panel per run of a results folder
(the JSONs' ``alpha_trace``), with the share of updates where the bias check fell back to the paper's gradient at some
position; and, in the terminal, each run's mean alpha per position over the last third of training. At the last
position the two gradients are one (no later state depends on that action), so its alpha, 0.5, says nothing.

    python benchmarks/diagnostics/alpha_trace.py benchmarks/results/screening/Hopper-v5   # writes alpha_trace.png there
"""

import argparse
import glob
import json
import os
from typing import Any

import numpy as np


def load_traces(folder: str) -> dict[str, list[dict[str, Any]]]:
    """
    :param folder: A ``reproduce.py`` results folder
    :return: Each alphamix run's alpha trace, by its JSON's name, in name order
    """
    traces = {}
    for path in sorted(glob.glob(os.path.join(folder, "*.json"))):
        with open(path) as f:
            record = json.load(f)
        if record.get("alpha_trace"):
            traces[os.path.basename(path).removesuffix(".json")] = record["alpha_trace"]
    return traces


def late_means(trace: list[dict[str, Any]]) -> tuple[np.ndarray, float]:
    """
    :param trace: A run's alpha trace
    :return: The mean alpha per position and the bias check's share over the entries of the last third of training
    """
    last = trace[-1]["step"]
    late = [entry for entry in trace if entry["step"] >= last * 2 / 3]
    return np.mean([entry["alpha"] for entry in late], axis=0), float(np.mean([entry["biased_share"] for entry in late]))


def plot(traces: dict[str, list[dict[str, Any]]], path: str) -> None:
    """
    :param traces: The runs' alpha traces, by name
    :param path: The PNG to write
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(
        2, len(traces), figsize=(4.5 * len(traces), 5), squeeze=False, sharex="col", gridspec_kw={"height_ratios": [3, 1]}
    )
    for column, (name, trace) in enumerate(traces.items()):
        steps = np.array([entry["step"] for entry in trace])
        alpha = np.array([entry["alpha"] for entry in trace]).T  # (positions, entries)
        top, bottom = axes[0, column], axes[1, column]
        image = top.imshow(
            alpha,
            aspect="auto",
            origin="lower",
            vmin=0,
            vmax=1,
            cmap="viridis",
            extent=(steps[0], max(steps[-1], steps[0] + 1), -0.5, alpha.shape[0] - 0.5),  # one entry: a strip
        )
        top.set_title(name, fontsize=9)
        top.set_ylabel("position j in the sequence")
        fig.colorbar(image, ax=top, label="alpha_j (1: through the model)")
        bottom.plot(steps, [entry["biased_share"] for entry in trace])
        bottom.set_ylim(-0.05, 1.05)
        bottom.set_ylabel("share of updates:\nbias check fired")
        bottom.set_xlabel("primitive steps")
        bottom.set_xlim(steps[0], max(steps[-1], steps[0] + 1))
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("folder", help="a reproduce.py results folder with alphamix runs")
    args = parser.parse_args(argv)
    traces = load_traces(args.folder)
    if not traces:
        raise SystemExit(f"No run in {args.folder} has an alpha trace: run reproduce.py with --candidate alphamix.")
    print("mean alpha_j over the last third of training (0: the paper's gradient, 1: through the model)")
    for name, trace in traces.items():
        alpha, biased = late_means(trace)
        print(f"{name}: j = 0..{len(alpha) - 1}: {' '.join(f'{a:.2f}' for a in alpha)}; bias check fired in {biased:.0%}")
    path = os.path.join(args.folder, "alpha_trace.png")
    plot(traces, path)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
