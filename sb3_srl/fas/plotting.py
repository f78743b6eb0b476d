"""The performance-vs-ASL plot (matplotlib, PNG), shared by the FAS CLI and the benchmarks."""

import textwrap
from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np


class Curve(NamedTuple):
    """One line of the plot: returns per ASL with error bars."""

    label: str
    asls: Sequence[int]
    means: Sequence[float]
    stds: Sequence[float]


def _figure(**kwargs: Any) -> Any:
    """:return: A matplotlib Figure of its own, not pyplot's, so that the caller's backend and figures stay as they are"""
    try:
        from matplotlib.figure import Figure
    except ImportError as error:
        raise ImportError("Plots need matplotlib: pip install 'sb3-srl[plots]'") from error
    return Figure(**kwargs)


def _colours(n_curves: int) -> Sequence[Any]:
    """:return: Distinct colours for up to 20 curves (the default cycle repeats after 10)"""
    import matplotlib

    return matplotlib.colormaps["tab20" if n_curves > 10 else "tab10"].colors  # type: ignore[attr-defined]  # ListedColormaps


def plot_fas_curves(curves: Sequence[Curve], title: str, path: str) -> None:
    """
    Draw mean return against ASL, one curve per entry with error bars, and save it as a PNG.

    :param curves: The curves (labels should carry the FAS)
    :param title: Plot title
    :param path: Output file (.png)
    """
    fig = _figure(figsize=(10 if len(curves) > 6 else 8, 5))
    ax = fig.subplots()
    colours = _colours(len(curves))
    for i, curve in enumerate(curves):
        ax.errorbar(
            curve.asls,
            curve.means,
            yerr=curve.stds,
            marker="o",
            ms=3,
            capsize=2,
            label=curve.label,
            color=colours[i % len(colours)],
        )
    ax.set_xlabel("action-sequence length (primitive steps per observation)")
    ax.set_ylabel("mean episode return")
    # Wrapped to the axes' width: with the legend outside they are narrower than the figure, and a long title
    # centred on them would run off its left edge
    ax.set_title("\n".join(textwrap.wrap(title, 55 if len(curves) > 6 else 80)))
    ax.grid(alpha=0.3)
    if len(curves) > 6:
        ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.01, 0.5))
    else:
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


class LearningCurve(NamedTuple):
    """One run group's learning curve: mean and std over seeds of the return at J and at ASL 1, per step."""

    label: str
    steps: Sequence[int]
    means_at_j: Sequence[float]
    stds_at_j: Sequence[float]
    means_at_asl1: Sequence[float]
    stds_at_asl1: Sequence[float]


def plot_learning_curves(curves: Sequence[LearningCurve], title: str, path: str) -> None:
    """
    Two panels, return at the training J and at ASL 1 against primitive steps, shaded +- std; saved as a PNG.

    :param curves: The curves
    :param title: Figure title
    :param path: Output file (.png)
    """
    fig = _figure(figsize=(13, 5))
    axes = fig.subplots(1, 2, sharey=True)
    colours = _colours(len(curves))
    for ax, (means, stds, name) in zip(axes, [(2, 3, "at the training J"), (4, 5, "at ASL 1 (observing every step)")]):
        for i, curve in enumerate(curves):
            mean, std = np.asarray(curve[means]), np.asarray(curve[stds])
            ax.plot(curve.steps, mean, label=curve.label, color=colours[i % len(colours)])
            ax.fill_between(curve.steps, mean - std, mean + std, alpha=0.15, color=colours[i % len(colours)])
        ax.set_xlabel("primitive env steps")
        ax.set_title(f"return {name}")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("mean episode return")
    axes[1].legend(fontsize=7, loc="lower right")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
