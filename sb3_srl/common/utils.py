"""Argument checks shared by the algorithm, the FAS stack and the baselines."""

from typing import Any

import numpy as np


def is_positive_int(value: Any) -> bool:
    """:return: Whether ``value`` is an integer >= 1 (Python or NumPy, not a bool)."""
    return not isinstance(value, bool) and isinstance(value, (int, np.integer)) and value >= 1


def check_positive_int(name: str, value: Any, hint: str = "") -> int:
    """
    :param name: The argument's name, for the error message
    :param value: Its value
    :param hint: What the argument means, added to the error message
    :return: ``value`` as an int, after checking it is an integer >= 1 (not a bool)
    :raises ValueError: naming the argument and what it got
    """
    if not is_positive_int(value):
        raise ValueError(f"`{name}` must be an integer >= 1{f' ({hint})' if hint else ''}, got {value!r}.")
    return int(value)


def check_finite_input(name: str, value: Any) -> None:
    """
    :param name: The argument's name, for the error message
    :param value: An observation or action array
    :raises ValueError: naming the argument, where it holds NaN or inf
    """
    array = np.asarray(value)
    if array.dtype.kind in "fc" and not np.all(np.isfinite(array)):
        raise ValueError(
            f"`{name}` holds NaN or inf values: {np.array2string(array, threshold=20)}. "
            "Check the env or the observation pipeline."
        )
