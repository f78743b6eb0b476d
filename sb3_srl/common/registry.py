"""
The package's algorithms, in one place: the name each goes by (the RL Zoo's ``--algo``, the FAS CLI's ``ALGO:``
prefix, the harness's ``--algos``), its class, and what tells its saved files apart. Importing this module imports no
algorithm: a class is imported when asked for, so the FAS library and the zoo hook can read the names for free.
"""

import importlib
from dataclasses import dataclass


@dataclass(frozen=True)
class Algorithm:
    """
    One of the package's algorithms.

    :param name: Its name in the RL Zoo (``--algo``), the FAS CLI (``ALGO:PATH``) and the harness (``--algos``)
    :param module: The module that exports its class
    :param class_name: Its class
    :param saved_attribute: A saved argument only its files have (its zips hold SAC's policy class or a subclass of
        SRL's, so the policy does not tell them apart), or None
    """

    name: str
    module: str
    class_name: str
    saved_attribute: str | None = None

    def load_class(self) -> type:
        """:return: The algorithm's class (its module imported now)"""
        return getattr(importlib.import_module(self.module), self.class_name)


ALGORITHMS = (
    Algorithm("srl", "sb3_srl.srl", "SRL"),
    Algorithm("temporl", "sb3_srl.temporl", "TempoRL", saved_attribute="max_skip"),
    Algorithm("gpm", "sb3_srl.gpm", "GPM", saved_attribute="plan_length"),
)
#: The algorithms by name
BY_NAME = {algorithm.name: algorithm for algorithm in ALGORITHMS}


def algorithm_classes() -> dict[str, type]:
    """:return: Each of the package's algorithm classes by name (imported now)"""
    return {algorithm.name: algorithm.load_class() for algorithm in ALGORITHMS}
