"""The performance-vs-ASL plot (matplotlib, PNG), shared by the FAS CLI and the benchmarks."""

from collections.abc import Sequence
from typing import NamedTuple


class Curve(NamedTuple):
    """One line of the plot: returns per ASL with error bars."""

    label: str
    asls: Sequence[int]
    means: Sequence[float]
    stds: Sequence[float]


def plot_fas_curves(curves: Sequence[Curve], title: str, path: str) -> None:
    """
    Draw mean return against ASL, one curve per entry with error bars, and save it as a PNG.

    :param curves: The curves (labels should carry the FAS)
    :param title: Plot title
    :param path: Output file (.png)
    """
    try:
        import matplotlib
    except ImportError as error:
        raise ImportError("Plots need matplotlib: pip install 'sb3-srl[plots]'") from error
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(10 if len(curves) > 6 else 8, 5))
    # Distinct colours for up to 20 curves (the default cycle repeats after 10)
    colours = plt.get_cmap("tab20" if len(curves) > 10 else "tab10").colors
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
    ax.set_title(title)
    ax.grid(alpha=0.3)
    if len(curves) > 6:
        ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.01, 0.5))
    else:
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
