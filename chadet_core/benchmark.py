"""Latency, memory, parameter and FLOP measurements of the depth-completion models.

Each case runs in a fresh spawned process so its peak RSS is its own, not the maximum of every
case before it.
"""
from __future__ import annotations

import multiprocessing as mp
import os
import platform
import resource
import statistics
import time
from dataclasses import asdict, dataclass

import torch


@dataclass(frozen=True)
class BenchCase:
    model: str            # "chadet"
    width: int
    height: int
    batch: int = 1
    runs: int = 20
    warmup: int = 3
    threads: int = 0      # 0 = torch's default


def describe_machine() -> dict:
    """CPU model, core count and library versions, for the results file."""
    cpu = platform.processor() or "unknown"
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "torch_threads": torch.get_num_threads(),
        "torch": torch.__version__,
        "python": platform.python_version(),
        "cuda": torch.cuda.get_device_name(0) if torch.cuda.is_available() else None,
    }


def synthetic_inputs(batch: int, height: int, width: int, density: float = 0.05, seed: int = 0):
    """A KITTI-like input: random image, `density` of pixels with depth in 2-80 m, KITTI-ish K."""
    g = torch.Generator().manual_seed(seed)
    image = torch.rand(batch, 3, height, width, generator=g)
    sparse = (torch.rand(batch, 1, height, width, generator=g) < density) * (2 + 78 * torch.rand(batch, 1, height, width, generator=g))
    f = 0.59 * width
    K = torch.tensor([[f, 0, width / 2 - 0.5], [0, f, height / 2 - 0.5], [0, 0, 1.0]]).expand(batch, 3, 3).clone()
    return image, sparse, K


def count_flops(model: torch.nn.Module, inputs) -> int:
    """Floating-point operations of one forward (torch.utils.flop_counter; a multiply-add is 2)."""
    from torch.utils.flop_counter import FlopCounterMode

    with torch.inference_mode(), FlopCounterMode(display=False) as counter:
        model(*inputs)
    return int(counter.get_total_flops())


def _build(name: str) -> torch.nn.Module:
    from chadet_core.model import Chadet

    if name == "chadet":
        return Chadet().eval()
    raise ValueError(f"unknown benchmark model {name!r} (known: chadet)")


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _run_case(case: BenchCase) -> dict:
    if case.threads:
        torch.set_num_threads(case.threads)
    torch.manual_seed(0)
    model = _build(case.model)
    inputs = synthetic_inputs(case.batch, case.height, case.width)
    params = sum(p.numel() for p in model.parameters())
    rss_before = _rss_mb()
    times = []
    with torch.inference_mode():
        for i in range(case.warmup + case.runs):
            start = time.perf_counter()
            model(*inputs)
            if i >= case.warmup:
                times.append(time.perf_counter() - start)
    peak_rss = _rss_mb()  # before the FLOP counter, which keeps its own bookkeeping
    flops = count_flops(model, inputs)
    times.sort()
    median = statistics.median(times)
    return {
        **asdict(case),
        "params": params,
        "gflops": flops / 1e9,
        "median_ms": 1000 * median,
        "p90_ms": 1000 * times[min(len(times) - 1, int(round(0.9 * (len(times) - 1))))],
        "frames_per_s": case.batch / median,
        "peak_rss_mb": peak_rss,
        "rss_before_forward_mb": rss_before,
    }


def _child(case: BenchCase, queue) -> None:
    queue.put(_run_case(case))


def run_case_isolated(case: BenchCase) -> dict:
    """Run one case in a fresh spawned interpreter and return its measurements."""
    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    process = ctx.Process(target=_child, args=(case, queue))
    process.start()
    result = queue.get()
    process.join()
    return result
