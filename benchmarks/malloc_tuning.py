"""glibc malloc tuning for the benchmarks: the setting the harness applies, and how a run reports the one it had."""

import os

#: glibc keeps freed memory instead of unmapping and page-faulting it in again every update (docs/performance.md)
MALLOC_TUNING = {"MALLOC_MMAP_THRESHOLD_": "4000000000", "MALLOC_TRIM_THRESHOLD_": "40000000000"}


def malloc_setting() -> str:
    """:return: The ``MALLOC_*`` variables of this process's environment (which subprocesses inherit), or ``glibc defaults``"""
    tuned = [f"{k}={v}" for k, v in sorted(os.environ.items()) if k.startswith("MALLOC_")]
    return " ".join(tuned) or "glibc defaults"
