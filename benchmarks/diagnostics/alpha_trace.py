"""
Where the alpha-order candidate (``reproduce.py run --candidate alphamix``) trusted the model: alpha_j, the weight of
the through-the-model gradient at position j of the sequence, over training, one panel per run of a results folder
(the JSONs' ``alpha_trace``), with the share of updates where the bias check fell back to the paper's gradient at some
position; below it, per position, how the through-the-model gradient at a_j splits: the norm of the state-path terms
(the later Q's, through the model's states) over that of a_j's own Q term (the paper's gradient), on a log scale.
In the terminal, each run's means per position over the last third of training. At the last position the two
gradients are one (no later state depends on that action), so its alpha, 0.5, says nothing.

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


def norm_ratio(entries: list[dict[str, Any]]) -> np.ndarray:
    """
    :param entries: Entries of an alpha trace
    :return: Per entry and position, the state-path terms' gradient norm over the own term's, shape (entries, J)
    """
    own = np.array([entry["own_norm"] for entry in entries])
    return np.array([entry["model_norm"] for entry in entries]) / np.maximum(own, np.finfo(float).tiny)


def late_means(trace: list[dict[str, Any]]) -> tuple[np.ndarray, float, np.ndarray]:
    """
    :param trace: A run's alpha trace
    :return: Over the entries of the last third of training: the mean alpha per position, the bias check's share, and
        the mean ratio of the state-path terms' gradient norm to the own term's per position
    """
    last = trace[-1]["step"]
    late = [entry for entry in trace if entry["step"] >= last * 2 / 3]
    alpha = np.mean([entry["alpha"] for entry in late], axis=0)
    return alpha, float(np.mean([entry["biased_share"] for entry in late])), norm_ratio(late).mean(axis=0)


def plot(traces: dict[str, list[dict[str, Any]]], path: str) -> None:
    """
    :param traces: The runs' alpha traces, by name
    :param path: The PNG to write
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    fig, axes = plt.subplots(
        3, len(traces), figsize=(4.5 * len(traces), 8), squeeze=False, sharex="col", gridspec_kw={"height_ratios": [3, 3, 1]}
    )
    for column, (name, trace) in enumerate(traces.items()):
        steps = np.array([entry["step"] for entry in trace])
        extent = (steps[0], max(steps[-1], steps[0] + 1), -0.5, len(trace[0]["alpha"]) - 0.5)  # one entry: a strip
        top, middle, bottom = axes[:, column]
        alpha = np.array([entry["alpha"] for entry in trace]).T  # (positions, entries)
        image = top.imshow(alpha, aspect="auto", origin="lower", vmin=0, vmax=1, cmap="viridis", extent=extent)
        top.set_title(name, fontsize=9)
        top.set_ylabel("position j in the sequence")
        fig.colorbar(image, ax=top, label="alpha_j (1: through the model)")
        ratio = np.log10(np.maximum(norm_ratio(trace).T, 1e-3))
        ratio[-1] = np.nan  # no later state depends on the last action: left blank
        limit = max(2.0, float(np.ceil(np.nanmax(np.abs(ratio), initial=0.0))))  # the colours span every ratio drawn
        image = middle.imshow(ratio, aspect="auto", origin="lower", vmin=-limit, vmax=limit, cmap="coolwarm", extent=extent)
        middle.set_ylabel("position j in the sequence")
        fig.colorbar(image, ax=middle, label="log10 |state-path terms| / |own Q term|")
        for axis in (top, middle):
            axis.yaxis.set_major_locator(MaxNLocator(integer=True))
        bottom.plot(steps, [entry["biased_share"] for entry in trace], marker=".")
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
    print("over the last third of training, per position j: mean alpha_j (0: the paper's gradient, 1: through the model),")
    print("and the gradient norm of the state-path terms over that of the action's own Q term")
    for name, trace in traces.items():
        alpha, biased, ratio = late_means(trace)
        print(f"{name}: j = 0..{len(alpha) - 1}: {' '.join(f'{a:.2f}' for a in alpha)}; bias check fired in {biased:.0%}")
        print(f"{' ' * len(name)}  norm ratio: {' '.join(f'{r:.2g}' for r in ratio)}")
    path = os.path.join(args.folder, "alpha_trace.png")
    plot(traces, path)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
