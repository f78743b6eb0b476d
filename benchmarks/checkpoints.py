"""
Checkpoints of one ``reproduce.py`` run, so that a run killed part-way resumes instead of starting from zero.

A checkpoint is a folder ``step-N`` (N primitive steps) holding the model (``model.zip``, with its optimizers and
counters), its replay buffer (``replay_buffer.pkl``), the best checkpoint so far (``best_model.zip``) and the
run's own state (``state.json``: learning curve, best return, training time, sittings). It is written as
``step-N.tmp`` and renamed when complete, so a kill during a save leaves the previous checkpoint the latest.

A run is trained by one process at a time: :func:`run_lock` holds it for the process that trains it, so that two
invocations of the same grid (two terminals, two machines sharing the folders) divide its runs between them instead
of writing the same checkpoints at once.

Resuming is not bit-identical to an uninterrupted run: SB3 does not save the random generators' states, and the
env is reset at the resume (the episode in progress is lost, the transitions stored before it are kept).
"""

import json
import os
import shutil
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

try:
    import fcntl
except ImportError:  # Windows: runs are not locked there (checkpoints and resuming work as elsewhere)
    fcntl = None  # type: ignore[assignment]

PREFIX = "step-"
FILES = ("model.zip", "replay_buffer.pkl", "state.json")


class RunInProgress(RuntimeError):
    """Another process is training this run: it holds the run's lock."""


@contextmanager
def run_lock(folder: str) -> Iterator[None]:
    """
    Hold one run for this process: an exclusive ``flock`` on ``folder/.lock``, which the operating system releases
    when the holder exits, however it exits (a kill leaves no stale lock). On a network filesystem it is as reliable
    as that filesystem's locks (NFSv4's are). On Windows, which has no ``flock``, nothing is locked.

    :param folder: The run's folder (created if needed); the lock file stays in it, as removing it would let two
        processes hold two different files
    :raises RunInProgress: Another process holds the run
    """
    os.makedirs(folder, exist_ok=True)
    with open(os.path.join(folder, ".lock"), "a") as lock:
        try:
            if fcntl is not None:
                fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise RunInProgress(
                f"another process is training this run (it holds {lock.name}): this one leaves it to that process; "
                "start the same command again once that one has finished to include its result"
            ) from None
        yield  # closing the file releases the lock


def save_checkpoint(folder: str, model: Any, state: dict[str, Any], best_model: str | None) -> str:
    """
    :param folder: The run's checkpoint folder (created if needed)
    :param model: The SB3 model being trained
    :param state: The run's JSON-able state; ``state["primitive_steps"]`` names the checkpoint
    :param best_model: Path of the best checkpoint so far, copied in if it exists
    :return: The new checkpoint's folder; older ones are deleted once it is complete
    """
    os.makedirs(folder, exist_ok=True)
    final = os.path.join(folder, f"{PREFIX}{int(state['primitive_steps'])}")
    partial = final + ".tmp"
    shutil.rmtree(partial, ignore_errors=True)
    os.makedirs(partial)
    model.save(os.path.join(partial, "model.zip"))
    model.save_replay_buffer(os.path.join(partial, "replay_buffer.pkl"))
    if best_model is not None and os.path.isfile(best_model):
        shutil.copy2(best_model, os.path.join(partial, "best_model.zip"))
    with open(os.path.join(partial, "state.json"), "w") as f:
        json.dump(state, f)
        f.flush()
        os.fsync(f.fileno())
    shutil.rmtree(final, ignore_errors=True)
    os.replace(partial, final)
    for name in os.listdir(folder):
        if name != os.path.basename(final):
            shutil.rmtree(os.path.join(folder, name), ignore_errors=True)
    return final


def latest_checkpoint(folder: str) -> tuple[str, dict[str, Any]] | None:
    """
    :param folder: The run's checkpoint folder
    :return: The latest complete checkpoint's folder and its state, or None; an incomplete or unreadable one is
        skipped for the one before it, with a warning
    """
    if not os.path.isdir(folder):
        return None
    steps = []
    for name in os.listdir(folder):
        if name.startswith(PREFIX) and name[len(PREFIX) :].isdigit():
            steps.append(int(name[len(PREFIX) :]))
    for step in sorted(steps, reverse=True):
        path = os.path.join(folder, f"{PREFIX}{step}")
        try:
            if not all(os.path.isfile(os.path.join(path, name)) for name in FILES):
                raise ValueError("files missing")
            with open(os.path.join(path, "state.json")) as f:
                return path, json.load(f)
        except (OSError, ValueError) as error:
            warnings.warn(f"Skipping the checkpoint {path} ({error}): resuming from the one before it.")
    return None


def delete_checkpoints(folder: str) -> None:
    """:param folder: The run's checkpoint folder, deleted with everything in it (the run has finished)"""
    shutil.rmtree(folder, ignore_errors=True)
