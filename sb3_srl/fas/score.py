"""The Frequency-Averaged Score itself: its constants, the ASL list and the trapezoid."""

import itertools
import math
import warnings
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from sb3_srl.common.utils import is_positive_int

#: 1 and the even numbers to 30
DEFAULT_ASLS: tuple[int, ...] = (1, *range(2, 31, 2))
#: The paper's FAS divides by 30 although its ASLs span 29 steps (so the best possible FAS is 29/30); other ASL
#: lists are divided by their own span counted the same way, last - first + 1
FAS_SPAN = 30

#: (offset, max_reward) per env, the paper's constants on current Gymnasium ids
FAS_CONSTANTS: dict[str, tuple[float, float]] = {
    "Pendulum-v1": (1550.0, 1350.0),
    "LunarLanderContinuous-v3": (0.0, 300.0),
    "Hopper-v5": (0.0, 3600.0),
    "Walker2d-v5": (0.0, 5000.0),
    "Ant-v5": (0.0, 6500.0),
    "HalfCheetah-v5": (0.0, 17000.0),
    "Humanoid-v5": (0.0, 10500.0),
    "InvertedPendulum-v5": (0.0, 1000.0),
    "InvertedDoublePendulum-v5": (0.0, 9400.0),
    "Reacher-v5": (65.0, 60.0),
    "Swimmer-v5": (0.0, 350.0),
}


def check_asls(asls: Sequence[int]) -> tuple[int, ...]:
    """
    :param asls: Action-sequence lengths
    :return: The ASLs as a tuple of ints, after checking there are at least two (FAS is an area), positive integers,
        strictly increasing and at most ``FAS_SPAN`` (the score is defined on ASLs 1..30)
    """
    values = tuple(asls)
    if len(values) < 2:
        raise ValueError(
            f"FAS is the area under the return-vs-ASL curve: give at least two action-sequence lengths, got {list(values)} "
            "(the paper's: 1, 2, 4, ..., 30). For the return at one ASL, use sb3_srl.fas.run_episodes."
        )
    for k in values:
        if not is_positive_int(k):
            raise ValueError(f"ASLs must be positive integers, got {k!r} in {list(values)}.")
    if any(b <= a for a, b in itertools.pairwise(values)):
        raise ValueError(f"ASLs must be strictly increasing (sorted, no repeats), got {list(values)}.")
    if values[-1] > FAS_SPAN:
        raise ValueError(
            f"FAS is defined on ASLs 1..{FAS_SPAN} (its divisor is {FAS_SPAN}), got {list(values)}: drop the ASLs above "
            f"{FAS_SPAN}. To see a policy at longer intervals, evaluate them with sb3_srl.fas.run_episodes."
        )
    return tuple(int(k) for k in values)


def fas_constants(
    env_id: str | None = None, offset: float | None = None, max_reward: float | None = None
) -> tuple[float, float]:
    """
    The FAS constants for an env: the ones given, else the paper's for a known env id.

    :param env_id: Gymnasium env id
    :param offset: Added to every mean return (overrides the known value)
    :param max_reward: Normaliser (overrides the known value)
    :return: (offset, max_reward)
    """
    # "module:Hopper-v5" (gymnasium.make's form for an env registered on import) is Hopper-v5
    known = FAS_CONSTANTS.get(env_id.rpartition(":")[2]) if env_id is not None else None
    if offset is None or max_reward is None:
        if known is None:
            missing = " and ".join(name for name, v in (("offset", offset), ("max_reward", max_reward)) if v is None)
            raise ValueError(
                f"No FAS constants are known for env {env_id!r} (known: {', '.join(FAS_CONSTANTS)}); "
                f"give {missing} yourself (max_reward: the best return you expect; offset: added to returns, "
                "e.g. to make them positive)."
            )
        offset = known[0] if offset is None else offset
        max_reward = known[1] if max_reward is None else max_reward
    if not math.isfinite(offset):
        raise ValueError(f"`offset` must be a finite number, got {offset}.")
    if not (math.isfinite(max_reward) and max_reward > 0):
        raise ValueError(f"`max_reward` must be a finite number > 0, got {max_reward}.")
    return float(offset), float(max_reward)


#: The start of the warning for ASLs that do not span the paper's 1..30
NOT_THE_PAPERS_FAS = "FAS over ASLs"


def warn_if_not_the_papers_span(asls: Sequence[int], stacklevel: int = 1) -> None:
    """
    :param asls: Checked ASLs
    :param stacklevel: As ``warnings.warn``'s, counted from the caller: the warning names the line that chose the ASLs
    """
    span = asls[-1] - asls[0] + 1
    if span != FAS_SPAN:
        warnings.warn(
            f"{NOT_THE_PAPERS_FAS} {list(asls)} is normalised by their own span ({span} steps), not the paper's "
            f"1..{FAS_SPAN}: it is not the paper's FAS; compare it only with FAS over the same ASLs.",
            stacklevel=stacklevel + 1,
        )


def fas(
    mean_returns: Sequence[float],
    asls: Sequence[int] = DEFAULT_ASLS,
    env_id: str | None = None,
    offset: float | None = None,
    max_reward: float | None = None,
) -> float:
    """
    Frequency-Averaged Score: trapezoid(mean_return(k) + offset, x = k) / (max_reward * span), with span = last ASL -
    first ASL + 1: 30 on the paper's ASLs 1..30, which makes this the paper's FAS (best possible 29/30). On a list
    that spans less (e.g. ``(1, 4, 8)``, for a cheaper evaluation) it is the same average over that span, which is
    not the paper's FAS and not comparable to it: a warning says so.

    :param mean_returns: Mean undiscounted return at each ASL
    :param asls: The ASLs (at least two), same length as ``mean_returns``
    :param env_id: Env id, for the paper's constants (see :data:`FAS_CONSTANTS`)
    :param offset: Offset added to the returns (overrides the env's)
    :param max_reward: Normaliser (overrides the env's)
    :return: The FAS
    """
    asls = check_asls(asls)
    returns = np.asarray(mean_returns, dtype=np.float64)
    if returns.shape != (len(asls),):
        raise ValueError(f"Got {returns.size} mean returns for {len(asls)} ASLs.")
    offset, max_reward = fas_constants(env_id, offset, max_reward)
    span = asls[-1] - asls[0] + 1
    warn_if_not_the_papers_span(asls, stacklevel=2)
    return float(np.trapezoid(returns + offset, x=np.asarray(asls, dtype=np.float64)) / (max_reward * span))


@dataclass
class FASResult:
    """What :func:`evaluate_fas` measured."""

    asls: list[int]
    mean_returns: list[float]
    std_returns: list[float]
    decisions_per_episode: list[float]
    fas: float
    episode_returns: list[list[float]] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)
