"""Devices: checking the one a user named, clocks that wait for it, and its reduced precision."""
from __future__ import annotations

import time
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Iterator

import torch

from chadet_core.errors import UserInputError

#: Precisions a run may ask for; `auto` picks the fastest one the device runs natively.
PRECISIONS = ("auto", "fp32", "bf16", "fp16")


def check_device(name: str) -> torch.device:
    """The torch device `name` (cpu, cuda, cuda:N), refused in one line when this machine has none."""
    try:
        device = torch.device(name)
    except RuntimeError as exc:
        raise UserInputError(f"--device {name!r}: not a torch device (expected cpu, cuda or cuda:N)") from exc
    if device.type == "cuda":
        if not torch.cuda.is_available():
            built = f"CUDA {torch.version.cuda}" if torch.version.cuda else "without CUDA"
            raise UserInputError(f"--device {name}: no CUDA GPU is visible to this torch {torch.__version__} ({built})")
        if device.index is not None and device.index >= torch.cuda.device_count():
            raise UserInputError(f"--device {name}: this machine has {torch.cuda.device_count()} CUDA GPU(s)")
    elif device.type != "cpu":
        raise UserInputError(f"--device {name}: only cpu and cuda are supported")
    return device


def synchronize(device: torch.device | str) -> None:
    """Wait until the device has run every kernel queued so far: CUDA runs them asynchronously,
    so a clock read without this measures the launch, not the work."""
    device = torch.device(device)
    if device.type == "cuda":
        torch.cuda.synchronize(device)


@dataclass
class Stopwatch:
    seconds: float = 0.0


@contextmanager
def timed(device: torch.device | str) -> Iterator[Stopwatch]:
    """`with timed(device) as clock: ...` then `clock.seconds`: the block's time on `device`,
    queued work before and inside it waited for."""
    clock = Stopwatch()
    synchronize(device)
    start = time.perf_counter()
    try:
        yield clock
    finally:
        synchronize(device)
        clock.seconds = time.perf_counter() - start


def resolve_precision(precision: str, device: torch.device | str) -> str:
    """fp32, bf16 or fp16 for `precision` on `device`. `auto`: bf16 where the device computes it
    natively (CUDA GPUs of compute capability 8+, CPUs with AMX or AVX512-BF16), else fp32 (fp16
    only when asked: its range needs loss scaling in training)."""
    if precision not in PRECISIONS:
        raise UserInputError(f"precision must be one of {', '.join(PRECISIONS)}, got {precision!r}")
    if precision != "auto":
        return precision
    device = torch.device(device)
    if device.type == "cuda":
        return "bf16" if torch.cuda.is_bf16_supported() else "fp32"
    return "bf16" if torch.ops.mkldnn._is_mkldnn_bf16_supported() else "fp32"


def autocast(precision: str, device: torch.device | str):
    """The autocast context of a resolved `precision` on `device` (a no-op for fp32)."""
    dtype = {"bf16": torch.bfloat16, "fp16": torch.float16}.get(precision)
    return torch.autocast(torch.device(device).type, dtype=dtype, enabled=dtype is not None)
