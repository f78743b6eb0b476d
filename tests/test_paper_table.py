"""The paper's table (``reproduce.py table``): which runs enter its cells, its text, and that the docs hold it."""

import json
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

import paper_table  # noqa: E402
import reproduce  # noqa: E402


def record(algo, j, seed, fas, **changes):
    """A run's JSON record as the harness writes it, of the configuration it builds by default but ``config_changes``."""
    config_changes = changes.pop("config_changes", {})
    base = dict(env_id="Pendulum-v1", algo=algo, j=j, seed=seed, budget=3000, learning_starts=100, precision="fp32")
    base.update(trained_precision="fp32", fas_final=fas, fas_best=fas + 0.1, asls=[1, 2], mean_returns_final=[0, 0])
    base.update({"curve": [], "env_kwargs": {}, **changes})
    base["config"] = {**reproduce.default_config(base), **config_changes}
    return base


def write(folder, name, content):
    folder.mkdir(parents=True, exist_ok=True)
    (folder / name).write_text(content if isinstance(content, str) else json.dumps(content))


def test_only_runs_of_the_cells_configuration_enter_it(tmp_path):
    pendulum = tmp_path / "Pendulum-v1"
    for seed, fas in enumerate((0.5, 0.7, 0.6)):
        write(pendulum, f"srl-16-term-s{seed}.json", record("srl", 16, seed, fas))
    write(pendulum, "sac-1-s0.json", record("sac", 1, 0, 0.2))
    write(pendulum, "sac-16-bf16-s0.json", record("sac", 16, 0, 0.3, precision="bf16", trained_precision="bf16"))
    write(pendulum, "sac-16-bf16-s1.json", record("sac", 16, 1, 0.4, precision="bf16", trained_precision="bf16"))
    # Named as the default's, trained with the paper's loss: its configuration keeps it out
    write(pendulum, "srl-16-term-s3.json", record("srl", 16, 3, 0.0, config_changes={"termination_model": False}))
    # Another env argument, a candidate, an older record without its configuration, another J: out too
    write(pendulum, "srl-16-term-s4.json", record("srl", 16, 4, 0.0, env_kwargs={"g": 5.0}))
    write(pendulum, "srl-16-share-s5.json", record("srl", 16, 5, 0.0, candidate="share50"))
    older = record("srl", 16, 6, 0.0)
    del older["config"]
    write(pendulum, "srl-16-s6.json", older)
    write(pendulum, "srl-8-term-s0.json", record("srl", 8, 0, 0.0))
    # A seed a cell already has, at another budget (its own row), and files that are no run's record
    write(tmp_path / "Pendulum-v1-long", "srl-16-term-s0.json", record("srl", 16, 0, 0.9, budget=6000))
    write(pendulum, "notes.json", "{not json")
    write(pendulum, "other.json", {"tool": "something else"})
    # The investigations' runs chose something: never in the table
    write(tmp_path / "screening" / "Pendulum-v1", "srl-16-term-s100.json", record("srl", 16, 100, 0.99))
    with pytest.warns(UserWarning) as warned:
        records = paper_table.results_records(str(tmp_path), reproduce.read_records)
    messages = [str(w.message) for w in warned]
    assert any("notes.json: not a readable JSON file" in m for m in messages)
    assert any("other.json: not a run's record of reproduce.py (no env_id" in m for m in messages)
    rows = paper_table.collect(records, reproduce.default_config)
    pendulum_rows = [row for row in rows if row.env_id == "Pendulum-v1"]
    assert [row.budget for row in pendulum_rows] == [3000, 6000]
    short = pendulum_rows[0]
    assert short.final == {"SRL-16": [0.5, 0.7, 0.6], "SAC-1": [0.2], "SAC-16": [0.3, 0.4]}
    assert short.best["SRL-16"] == pytest.approx([0.6, 0.8, 0.7]) and short.precisions == {"fp32", "bf16"}
    line = next(line for line in paper_table.markdown(rows).splitlines() if line.startswith("| Pendulum-v1 | 3k"))
    cells = [cell.strip() for cell in line.strip("|").split("|")]
    assert cells[:9] == [
        "Pendulum-v1",
        "3k (10%)",
        "0.60 +- 0.08",
        "0.70 +- 0.08",
        "0.20 (n=1)",
        "0.30 (n=1)",
        "0.35 +- 0.05 (n=2)",
        "0.45 +- 0.05 (n=2)",
        "bf16, fp32",
    ]
    assert cells[9:] == ["0.88 / 0.44 / 0.33", "0.50 (J=4)"]
    # Every paper task has a row: one not run says so, Humanoid why
    table = paper_table.markdown(rows)
    assert "| Reacher-v5 | not run yet |" in table and "| Humanoid-v5 | not run: the paper trains it 10M steps |" in table
    assert "Pendulum-v1 6k: SRL-16 0.90 (1 seed; the paper 0.88)" in paper_table.summary_line(rows)
    # Two runs of one cell and seed count once
    duplicate = record("srl", 16, 0, 0.1)
    with pytest.warns(UserWarning, match="Pendulum-v1 3k SRL-16 seed 0: two runs of this cell and seed"):
        assert paper_table.collect([*records, duplicate], reproduce.default_config)[0].final["SRL-16"] == [0.5, 0.7, 0.6]


def test_the_docs_hold_the_table_the_committed_results_give():
    """A JSON committed without `reproduce.py table --write` fails here."""
    rows = paper_table.collect(
        paper_table.results_records(str(ROOT / "benchmarks" / "results"), reproduce.read_records), reproduce.default_config
    )
    fix = "run `python benchmarks/reproduce.py table --write --plot` and commit the docs"
    for name, what in reproduce.DOCUMENTS:
        markers = paper_table.TABLE_MARKERS if what == "table" else paper_table.LINE_MARKERS
        expected = paper_table.markdown(rows) if what == "table" else paper_table.summary_line(rows)
        assert paper_table.generated((ROOT / name).read_text(), markers) == expected, f"{name} is out of date: {fix}"


def test_the_table_is_written_between_its_markers_and_only_there():
    document = "intro\n<!-- paper-table -->\nold\n<!-- /paper-table -->\nafter\n"
    assert paper_table.replace_between(document, paper_table.TABLE_MARKERS, "new") == (
        "intro\n<!-- paper-table -->\nnew\n<!-- /paper-table -->\nafter\n"
    )
    with pytest.raises(ValueError, match=r"must hold <!-- paper-table --> \.\.\. <!-- /paper-table --> once"):
        paper_table.replace_between("no markers", paper_table.TABLE_MARKERS, "new")
