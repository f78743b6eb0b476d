"""bfloat16 mixed precision for the matrix products of training: where it runs, and the context that turns it on."""

import contextlib
import functools
import warnings

import torch as th

PRECISIONS = ("fp32", "bf16")


@functools.cache
def _cpu_has_bf16() -> bool:
    # AVX512-BF16 or AMX: oneDNN runs bf16 products natively there; elsewhere they are emulated, and slower
    try:
        with open("/proc/cpuinfo") as f:
            flags = f.read()
    except OSError:
        return False
    return "avx512_bf16" in flags or "amx_bf16" in flags


def bf16_supported(device: th.device) -> bool:
    """:return: Whether ``device`` runs bfloat16 matrix products natively (AMX / AVX512-BF16 CPUs, Ampere+ GPUs)."""
    if device.type == "cuda":
        return th.cuda.is_bf16_supported()
    return device.type == "cpu" and _cpu_has_bf16()


def resolve_precision(precision: str, device: th.device) -> str:
    """
    :param precision: ``"fp32"`` or ``"bf16"``
    :param device: The training device
    :return: The precision to train with: ``"fp32"`` with a warning where bf16 is asked for but not native
    """
    if precision not in PRECISIONS:
        raise ValueError(f"`precision` must be one of {PRECISIONS}, got {precision!r}.")
    if precision == "bf16" and not bf16_supported(device):
        warnings.warn(
            f"precision='bf16' asked for, but {device} has no native bfloat16 matrix products (CPU: AVX512-BF16 or "
            "AMX; GPU: Ampere or newer), where it would be slower than fp32: training in fp32.",
            stacklevel=3,
        )
        return "fp32"
    return precision


def matmul_precision(precision: str, device: th.device) -> contextlib.AbstractContextManager:
    """
    :param precision: ``"fp32"`` or ``"bf16"``
    :param device: The device of the tensors
    :return: A context in which linear layers run in bfloat16 (autocast) for ``"bf16"``; callers cast what they
        keep back to float32 (losses, targets, Q-values, model states)
    """
    if precision != "bf16":
        return contextlib.nullcontext()
    return th.autocast(device_type=device.type, dtype=th.bfloat16)
