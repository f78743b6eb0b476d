"""The package's rooms: the libraries below (common, fas) import no algorithm; the algorithms are named in one registry."""

import ast
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: The rooms that hold algorithms or load them: what the libraries below them may not import
ABOVE = ("sb3_srl.srl", "sb3_srl.gpm", "sb3_srl.temporl", "sb3_srl.baselines", "sb3_srl.export", "sb3_srl.cli")


def imported_modules(path: Path) -> set[str]:
    """:return: Every module a file imports, at its top or inside a function (``from sb3_srl import SRL`` as sb3_srl.SRL)"""
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module is not None:
            names |= {node.module} | {f"{node.module}.{alias.name}" for alias in node.names}
    return names


@pytest.mark.parametrize("room", ["common", "fas"])
def test_the_libraries_import_no_algorithm(room):
    for path in sorted((ROOT / "sb3_srl" / room).glob("*.py")):
        if path.name == "__main__.py":
            continue  # the program `python -m sb3_srl.fas`, which runs the CLI above
        algorithms = {"sb3_srl.SRL", "sb3_srl.GPM", "sb3_srl.TempoRL"}
        wrong = sorted(m for m in imported_modules(path) if m.startswith(ABOVE) or m in algorithms)
        assert not wrong, f"sb3_srl/{room}/{path.name} imports {wrong}"


def test_one_registry_names_the_algorithms_for_the_zoo_the_fas_cli_and_the_harness():
    from sb3_srl import GPM, SRL, TempoRL
    from sb3_srl.cli.fas import algorithm_classes
    from sb3_srl.common.registry import ALGORITHMS
    from sb3_srl.common.save_util import saved_baseline

    classes = {algorithm.name: algorithm.load_class() for algorithm in ALGORITHMS}
    assert classes == {"srl": SRL, "temporl": TempoRL, "gpm": GPM}
    assert {name: algorithm_classes()[name] for name in classes} == classes
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import reproduce

    assert set(classes) <= set(reproduce.ALGOS)
    assert saved_baseline({"plan_length": 3}) == ("GPM", "gpm") and saved_baseline({"seq_len": 4}) is None
    pytest.importorskip("rl_zoo3")
    import rl_zoo3.utils

    from zoo_plugin import registration

    registration.patch_utils(rl_zoo3.utils)
    assert all(rl_zoo3.utils.ALGOS[name] is cls for name, cls in classes.items())


def test_one_action_queue_for_every_open_loop_commitment():
    """SRL's sequences, TempoRL's repeats, GPM's plans and SequenceVecWrapper's delay all use ActionQueue."""
    queues = []
    for path in sorted((ROOT / "sb3_srl").rglob("*.py")):
        tree = ast.parse(path.read_text())
        states = [node.name for node in ast.walk(tree) if isinstance(node, ast.ClassDef) and node.name.endswith("State")]
        assert not states, f"{path.relative_to(ROOT)} defines {states}: use sb3_srl.common.action_queue.ActionQueue"
        if "sb3_srl.common.action_queue.ActionQueue" in imported_modules(path):
            queues.append(path.relative_to(ROOT).as_posix())
    assert queues == [
        "sb3_srl/common/open_loop.py",
        "sb3_srl/fas/sequence_wrapper.py",
        "sb3_srl/gpm/gpm.py",
        "sb3_srl/srl/srl.py",
        "sb3_srl/temporl/temporl.py",
    ]


def test_the_three_algorithms_share_one_base():
    from sb3_srl import GPM, SRL, TempoRL
    from sb3_srl.common.open_loop import OpenLoopSAC

    for algorithm in (SRL, TempoRL, GPM):
        assert issubclass(algorithm, OpenLoopSAC)
        # predict, load and load_replay_buffer are the base's; each algorithm fills in its hooks only
        assert "predict" not in vars(algorithm) and "load_replay_buffer" not in vars(algorithm)
        assert {"_act", "_commitment_capacity"} <= set(vars(algorithm))
