"""
Checkpoints of one ``reproduce.py`` run, so that a run killed part-way resumes instead of starting from zero.

A checkpoint is a folder ``step-N`` (N primitive steps) holding the model (``model.zip``, with its optimizers and
counters), its replay buffer (``replay_buffer.pkl``), the best checkpoint so far (``best_model.zip``) and the
run's own state (``state.json``: learning curve, best return, training time, sittings). It is written as
``step-N.tmp`` and renamed when complete, so a kill during a save leaves the previous checkpoint the latest.

Resuming is not bit-identical to an uninterrupted run: SB3 does not save the random generators' states, and the
env is reset at the resume (the episode in progress is lost, the transitions stored before it are kept).
"""

import json
import os
import shutil
import warnings
from typing import Any

PREFIX = "step-"
FILES = ("model.zip", "replay_buffer.pkl", "state.json")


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
