"""
The paper's table from the runs' JSONs (``reproduce.py table``): a row per task and budget, SRL-16 (the default),
SAC-1 and SAC-16 final-model FAS (mean +- population std over the runs, the best checkpoint beside), the paper's
figures. A run enters a cell only if its resolved configuration (``config`` in its JSON) is the one the harness builds
for that cell today, on the paper's env arguments: what decides is what trained, not the file name. Training precision
(bf16 where the CPU has it natively, fp32 elsewhere) is the paper's method at another precision, so both enter a cell
and the row says which trained.

The Markdown table goes between ``<!-- paper-table -->`` and ``<!-- /paper-table -->`` in the docs, and a one-line
summary between ``<!-- paper-table-line -->`` and ``<!-- /paper-table-line -->`` in the README (``--write``); the test
suite checks that they hold what the committed JSONs give.
"""

import os
import re
import warnings
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np
from paper_numbers import PAPER_BUDGETS, PAPER_ENV_KWARGS, PAPER_FAS

#: Tasks the table does not run, and why
NOT_RUN = {"Humanoid-v5": "not run: the paper trains it 10M steps"}
#: A task whose runs all predate the JSONs' resolved configuration: what they trained cannot be read from them
OLDER_RUNS = "no run that records its configuration (results.md has the older runs)"
#: The table's columns: (name, algorithm, J)
CELLS = (("SRL-16", "srl", 16), ("SAC-1", "sac", 1), ("SAC-16", "sac", 16))
#: Settings of a run's configuration that do not change what is trained
NOT_THE_METHOD = ("seed", "device", "verbose", "tensorboard_log", "precision", "_init_setup_model")
#: The folders of the investigations that chose the defaults (seeds 100 and 101, docs/experiments.md): their runs
#: selected something, so they stay out of the table
INVESTIGATIONS = ("screening", "diagnosis")
#: The markers of the generated parts of a document
TABLE_MARKERS = ("<!-- paper-table -->", "<!-- /paper-table -->")
LINE_MARKERS = ("<!-- paper-table-line -->", "<!-- /paper-table-line -->")


@dataclass
class Row:
    """One task at one budget: each cell's final and best-checkpoint FAS over its runs."""

    env_id: str
    budget: int
    final: dict[str, list[float]]
    best: dict[str, list[float]]
    precisions: set[str]
    #: Why a task has no runs in its cells (its only row then)
    reason: str = ""


def budget_text(steps: int) -> str:
    """:return: ``100k``, ``1M``, ``30k``: a budget as the docs write it"""
    if steps % 1_000_000 == 0:
        return f"{steps // 1_000_000}M"
    return f"{steps / 1000:g}k"


def cell_of(record: dict[str, Any], default_config: Callable[[dict[str, Any]], dict[str, Any] | None]) -> str | None:
    """
    :param record: A run's JSON record
    :param default_config: The resolved configuration the harness builds for a record's cell (None: none)
    :return: The column the run enters (``"SRL-16"``, ...), or None where it is another configuration
    """
    name = next((name for name, algo, j in CELLS if (algo, j) == (record["algo"], record["j"])), None)
    if name is None or record.get("candidate") is not None or "config" not in record:
        return None
    if (record.get("env_kwargs") or {}) != PAPER_ENV_KWARGS.get(record["env_id"], {}):
        return None
    expected = default_config(record)
    if expected is None:
        return None
    return name if method(record["config"]) == method(expected) else None


def method(config: dict[str, Any]) -> dict[str, Any]:
    """:return: A resolved configuration without the settings that do not change what is trained (at any depth)"""
    return {k: method(v) if isinstance(v, dict) else v for k, v in config.items() if k not in NOT_THE_METHOD}


def collect(records: Iterable[dict[str, Any]], default_config: Callable[[dict[str, Any]], dict[str, Any] | None]) -> list[Row]:
    """
    :param records: Runs' JSON records, from any folder
    :param default_config: As for :func:`cell_of`
    :return: A row per paper task and budget that has runs in a cell (and one for each task without any), in the
        paper's order, budgets ascending; a seed that two runs of one cell share enters once, with a warning
    """
    rows: dict[tuple[str, int], Row] = {}
    seen: dict[tuple[str, int, str, int], str] = {}
    tasks_run = set()
    for record in records:
        if record["env_id"] not in PAPER_BUDGETS:
            continue
        tasks_run.add(record["env_id"])
        cell = cell_of(record, default_config)
        if cell is None:
            continue
        key = (record["env_id"], record["budget"])
        run = f"{record['env_id']} {budget_text(record['budget'])} {cell} seed {record['seed']}"
        if (*key, cell, record["seed"]) in seen:
            warnings.warn(f"{run}: two runs of this cell and seed; the table counts the first only.", stacklevel=2)
            continue
        seen[(*key, cell, record["seed"])] = run
        row = rows.setdefault(key, Row(*key, {}, {}, set()))
        row.final.setdefault(cell, []).append(float(record["fas_final"]))
        row.best.setdefault(cell, []).append(float(record["fas_best"]))
        row.precisions.add(str(record.get("trained_precision", record.get("precision", "fp32"))))
    for env_id in PAPER_BUDGETS:
        if not any(key[0] == env_id for key in rows):
            reason = NOT_RUN.get(env_id, OLDER_RUNS if env_id in tasks_run else "not run yet")
            rows[(env_id, 0)] = Row(env_id, 0, {}, {}, set(), reason)
    order = list(PAPER_BUDGETS)
    return sorted(rows.values(), key=lambda row: (order.index(row.env_id), row.budget))


def spread(values: list[float] | None) -> str:
    """:return: ``0.55 +- 0.03`` over three runs or more, with ``(n=2)`` below three, ``0.55 (n=1)`` for one"""
    if not values:
        return "-"
    if len(values) == 1:
        return f"{values[0]:.2f} (n=1)"
    text = f"{np.mean(values):.2f} +- {np.std(values, ddof=0):.2f}"
    return text if len(values) >= 3 else f"{text} (n={len(values)})"


def paper_best_sac(env_id: str) -> str:
    """:return: The paper's best SAC-J FAS on the task and its J: ``0.26 (J=16)``"""
    sac = {j: value for (algo, j), value in PAPER_FAS[env_id].items() if algo == "sac"}
    j = max(sac, key=lambda k: sac[k])
    return f"{sac[j]:.2f} (J={j})"


def markdown(rows: list[Row]) -> str:
    """:return: The table, in Markdown"""
    columns = ["task", "budget (of the paper's)"]
    for name, _, _ in CELLS:
        columns += [f"{name}, final", f"{name}, best checkpoint"]
    columns += ["trained", "paper: SRL-16 / SAC-1 / SAC-16", "paper: best SAC-J"]
    lines = ["| " + " | ".join(columns) + " |", "|" + " --- |" * len(columns)]
    for row in rows:
        paper = PAPER_FAS[row.env_id]
        published = f"{paper[('srl', 16)]:.2f} / {paper[('sac', 1)]:.2f} / {paper[('sac', 16)]:.2f}"
        if row.budget == 0:
            budget = row.reason
            cells = ["-"] * (2 * len(CELLS)) + ["-"]
        else:
            budget = f"{budget_text(row.budget)} ({row.budget / PAPER_BUDGETS[row.env_id]:.0%})"
            cells = [text for name, _, _ in CELLS for text in (spread(row.final.get(name)), spread(row.best.get(name)))]
            cells.append(", ".join(sorted(row.precisions)))
        lines.append("| " + " | ".join([row.env_id, budget, *cells, published, paper_best_sac(row.env_id)]) + " |")
    return "\n".join(lines)


def summary_line(rows: list[Row]) -> str:
    """
    :return: One line for the README: per task, at its largest budget with an SRL-16 run, each cell's mean final-model
        FAS, the seeds behind them where not 3, and the paper's figures
    """
    largest: dict[str, Row] = {}
    for row in rows:
        if row.budget and "SRL-16" in row.final and row.budget >= getattr(largest.get(row.env_id), "budget", 0):
            largest[row.env_id] = row
    parts = []
    for env_id, row in largest.items():
        names = [name for name, _, _ in CELLS if name in row.final]
        counts = {len(row.final[name]) for name in names}
        seeds = [f"{len(row.final[name])} seed{'s' * (len(row.final[name]) != 1)}" for name in names]
        if counts == {3}:
            n = ""
        else:
            n = (f"{seeds[0]} each" if len(names) > 1 else seeds[0]) if len(counts) == 1 else ", ".join(seeds)
        paper = " / ".join(f"{PAPER_FAS[env_id][(algo, j)]:.2f}" for name, algo, j in CELLS if name in row.final)
        values = ", ".join(f"{name} {np.mean(row.final[name]):.2f}" for name in names)
        parts.append(f"{env_id} {budget_text(row.budget)}: {values} ({n + '; ' if n else ''}the paper {paper})")
    return "Final-model FAS, mean over seeds 0-2 unless stated: " + "; ".join(parts) + "."


def replace_between(text: str, markers: tuple[str, str], content: str) -> str:
    """
    :param text: A document
    :param markers: Its begin and end markers
    :param content: What goes between them
    :return: The document with ``content`` between the markers
    :raises ValueError: where the document does not hold the markers, once each
    """
    begin, end = (re.escape(marker) for marker in markers)
    pattern = re.compile(f"{begin}\n.*?\n?{end}", re.S)
    if len(pattern.findall(text)) != 1:
        raise ValueError(f"the document must hold {markers[0]} ... {markers[1]} once")
    return pattern.sub(lambda _: f"{markers[0]}\n{content}\n{markers[1]}", text)


def generated(text: str, markers: tuple[str, str]) -> str | None:
    """:return: What a document holds between the markers (None without them)"""
    begin, end = (re.escape(marker) for marker in markers)
    match = re.search(f"{begin}\n(.*?)\n{end}", text, re.S)
    return None if match is None else match.group(1)


def plot(rows: list[Row], path: str) -> None:
    """
    Our final-model FAS against the paper's, one point per task (at its largest budget run) for SRL-16 and SAC-16,
    the diagonal drawn.

    :param rows: The table's rows
    :param path: The PNG to write
    """
    from matplotlib.figure import Figure

    largest: dict[str, Row] = {}
    for row in rows:
        if row.budget and row.budget >= getattr(largest.get(row.env_id), "budget", 0):
            largest[row.env_id] = row
    figure = Figure(figsize=(6.5, 6))
    axes = figure.subplots()
    for name, algo, j, marker in (("SRL-16", "srl", 16, "o"), ("SAC-16", "sac", 16, "s")):
        points = [
            (PAPER_FAS[env_id][(algo, j)], np.mean(row.final[name]), env_id, row)
            for env_id, row in largest.items()
            if name in row.final
        ]
        if not points:
            continue
        axes.scatter([p[0] for p in points], [p[1] for p in points], marker=marker, label=name, s=50)
        for x, y, env_id, row in points:
            axes.annotate(
                f"{env_id.split('-')[0]} {budget_text(row.budget)}",
                (x, y),
                fontsize=7,
                xytext=(4, 3),
                textcoords="offset points",
            )
    axes.plot([-0.1, 1.0], [-0.1, 1.0], color="grey", linestyle="--", linewidth=1, label="ours = the paper's")
    axes.set_xlabel("the paper's FAS (best checkpoints, 5 seeds, its budget)")
    axes.set_ylabel("our FAS (final models, mean over seeds, the budget run)")
    axes.set_title("Final-model FAS against the paper's, per task")
    axes.legend(loc="upper left")
    axes.grid(alpha=0.3)
    figure.tight_layout()
    figure.savefig(path, dpi=120)


def results_records(root: str, read: Callable[[str], tuple[list[str], list[dict[str, Any]]]]) -> list[dict[str, Any]]:
    """
    :param root: The results tree (``benchmarks/results``)
    :param read: Reads one folder's records (``reproduce.read_records``)
    :return: The records of every folder under it (but :data:`INVESTIGATIONS`), in path order
    """
    folders = []
    for folder, subfolders, _ in os.walk(root):
        # Not the runs' checkpoints and models, nor the investigations' runs
        subfolders[:] = [d for d in subfolders if d != "models" and not (folder == root and d in INVESTIGATIONS)]
        folders.append(folder)
    return [record for folder in sorted(folders) for record in read(folder)[1]]
