"""Closing SB3's progress bars when ``learn()`` ends with an exception."""

import contextlib
from collections.abc import Callable, Iterator

from stable_baselines3.common.callbacks import BaseCallback, CallbackList, ProgressBarCallback


def progress_bars(callback: BaseCallback | None) -> list[ProgressBarCallback]:
    """:return: The progress-bar callbacks in ``callback`` (itself, or inside a CallbackList, at any depth)"""
    if isinstance(callback, ProgressBarCallback):
        return [callback]
    if isinstance(callback, CallbackList):
        return [bar for child in callback.callbacks for bar in progress_bars(child)]
    return []


@contextlib.contextmanager
def close_progress_bars(callback: Callable[[], BaseCallback | None]) -> Iterator[None]:
    """
    SB3 closes its progress bar only when training ends normally; one left open by an exception (Ctrl-C) is closed
    by its ``__del__`` at interpreter exit, too late to import what closing needs ("Exception ignored in ...").

    :param callback: Returns the callback ``learn()`` built (it exists only once training has started)
    """
    try:
        yield
    except BaseException:
        for bar in progress_bars(callback()):
            if bar.pbar is not None:
                bar.pbar.close()
        raise
