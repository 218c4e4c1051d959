"""Latency, memory, parameter and FLOP measurements of the depth-completion models and of the
data side (reading a KITTI frame, the sparse-to-dense module alone).

Each case runs in a fresh spawned process so its peak RSS is its own, not the maximum of every
case before it. A case that cannot run (torch.compile without a working compiler, no GPU, ...)
comes back with status "unavailable: reason" instead of stopping the benchmark.
"""
from __future__ import annotations

import contextlib
import copy
import importlib
import itertools
import multiprocessing as mp
import os
import platform
import queue as queue_module
import resource
import statistics
import tempfile
import warnings
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

from chadet_core import installed_version
from chadet_core.allocator import keep_freed_memory
from chadet_core.data.frame import Frame, FrameId
from chadet_core.data.kitti import KittiReader, write_kitti_drive
from chadet_core.devices import autocast, timed
from chadet_core.errors import UserInputError
from chadet_core.baselines import BASELINES, make_baseline
from chadet_core.geometry.pointcloud import point_cloud
from chadet_core.inference.predictor import memory_format_for, prepare_for_inference
from chadet_core.model import Chadet, ChadetConfig
from chadet_core.model.inputs import synthetic_inputs

#: Backends of the network: torch eager / torch.compile / ONNX Runtime on the CPU, eager on CUDA.
BACKENDS = ("eager", "compile", "onnx", "cuda")
#: The "cuda" backend runs in float32 and under each reduced-precision autocast.
CUDA_PRECISIONS = ("fp32", "bf16", "fp16")
#: What the data side times: one KITTI frame read from disk, the sparse-to-dense module alone,
#: one frame's coloured point cloud (back-projection + voxel thinning to 50k points).
DATA_STAGES = ("kitti-read", "sparse-to-dense", "point-cloud")
#: The raw KITTI frame size (width, height) the read is timed at.
KITTI_RAW_SIZE = (1242, 375)


@dataclass(frozen=True)
class BenchCase:
    """One measurement.

    Attributes:
        model: "chadet", a baseline name (`chadet_core.baselines.BASELINES`) or a data stage
            (`DATA_STAGES`).
        backend: one of `BACKENDS`; baselines and data stages run eager only.
        onnx_path: the exported CHADET the "onnx" backend loads.
        preparer: `module:function` preparing a stage defined outside this module (the app's
            Rerun logging); imported in the case's own process, called like `_prepare`.
        precision: fp32, or bf16 / fp16 autocast (the "cuda" backend's variants).
    """

    model: str
    width: int
    height: int
    batch: int = 1
    runs: int = 20
    warmup: int = 3
    threads: int = 0      # 0 = the library's default
    backend: str = "eager"
    onnx_path: str | None = None
    preparer: str | None = None
    precision: str = "fp32"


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
        "load_average": os.getloadavg() if hasattr(os, "getloadavg") else None,
        "torch_threads": torch.get_num_threads(),
        "omp_wait_policy": os.environ.get("OMP_WAIT_POLICY"),
        "torch": torch.__version__,
        "onnxruntime": installed_version("onnxruntime"),
        "python": platform.python_version(),
        "cuda": torch.cuda.get_device_name(0) if torch.cuda.is_available() else None,
    }


def available_backends() -> tuple[str, ...]:
    """The backends worth trying here: CUDA only with a GPU (torch.compile is tried, and
    reported unavailable, rather than guessed)."""
    return tuple(b for b in BACKENDS if b != "cuda" or torch.cuda.is_available())


def count_flops(model: torch.nn.Module, inputs) -> int:
    """Floating-point operations of one forward (torch.utils.flop_counter; a multiply-add is 2)."""
    with torch.inference_mode(), FlopCounterMode(display=False) as counter:
        model(*inputs)
    return int(counter.get_total_flops())


def make_cases(models: list[str], sizes: list[tuple[int, int]], batches: list[int], backends: list[str],
               runs: int = 20, warmup: int = 3, threads: int = 0, data: bool = True) -> list[BenchCase]:
    """The benchmark matrix: CHADET on every backend, baselines eager (NumPy / OpenCV), then
    the data side (a KITTI read at the raw size, sparse-to-dense at each size and batch).
    "onnx" cases still need `onnx_path` (see `export_for_benchmark`)."""

    known = ("chadet", *BASELINES)
    unknown = [m for m in models if m not in known]
    if unknown:
        raise UserInputError(f"unknown benchmark model(s) {unknown}; known: {', '.join(known)}")
    bad = [b for b in backends if b not in BACKENDS]
    if bad:
        raise UserInputError(f"unknown backend(s) {bad}; known: {', '.join(BACKENDS)}")
    common = dict(runs=runs, warmup=warmup, threads=threads)
    cases = []
    for model in models:
        for w, h in sizes:
            for b in batches:
                for backend in (backends if model == "chadet" else ["eager"]):
                    for precision in (CUDA_PRECISIONS if backend == "cuda" else ("fp32",)):
                        cases.append(BenchCase(model, w, h, b, backend=backend, precision=precision, **common))
    if data:
        cases.append(BenchCase("kitti-read", *KITTI_RAW_SIZE, 1, **common))
        cases += [BenchCase("sparse-to-dense", w, h, b, **common) for w, h in sizes for b in batches]
        cases += [BenchCase("point-cloud", w, h, 1, **common) for w, h in sizes]
    return cases


def default_network() -> Chadet:
    """What the benchmark times: the default street network, at random init (latency does not
    depend on the weights)."""
    return Chadet(ChadetConfig.for_domain("outdoor"))


def export_for_benchmark(folder: str | Path) -> str:
    """A random-init CHADET exported (dynamic size and batch) for the "onnx" backend; latency
    does not depend on the weights."""
    from chadet_core.inference.onnx import export_onnx

    torch.manual_seed(0)
    return str(export_onnx(default_network(), Path(folder) / "chadet.onnx", overwrite=True))


#: What a case prepares: the call to time, and a function giving params and GFLOPs.
Preparation = tuple[Callable[[], object], Callable[[], dict]]


def _rss_mb() -> float:
    """Peak resident memory of this process so far, MB.

    Linux's VmHWM belongs to the address space, which exec replaces; ru_maxrss survives exec,
    so a spawned child would report at least its parent's peak (e.g. after the ONNX export).
    """
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _network(case: BenchCase, stack: contextlib.ExitStack) -> Preparation:

    if case.backend not in BACKENDS:
        raise UserInputError(f"unknown backend {case.backend!r}")
    if case.backend == "cuda" and not torch.cuda.is_available():
        raise RuntimeError("no CUDA device")
    if case.backend == "onnx" and case.onnx_path is None:
        raise UserInputError("the onnx backend needs an exported model (onnx_path)")
    net = default_network().eval()

    def facts() -> dict:
        # Called after the timing and the memory peak: the FLOP counter's forward must not count
        # there. FLOPs are per sample (every op is batch-parallel): count one frame, scale.
        flops = count_flops(net.cpu(), synthetic_inputs(1, case.height, case.width))
        return {"params": sum(p.numel() for p in net.parameters()), "gflops": case.batch * flops / 1e9}

    inputs = synthetic_inputs(case.batch, case.height, case.width)
    if case.backend == "onnx":
        from chadet_core.inference.onnx import OnnxDepthModel

        model = OnnxDepthModel(case.onnx_path, threads=case.threads)
    elif case.backend == "cuda":
        model = prepare_for_inference(copy.deepcopy(net), "cuda")
        inputs = tuple(t.cuda() for t in inputs)
        torch.cuda.reset_peak_memory_stats()

        def run_cuda():
            with autocast(case.precision, "cuda"):
                return model(*inputs)

        return run_cuda, facts
    else:  # eager or compile, with the app's own CPU set-up (channels-last), so the numbers are the app's
        layout = memory_format_for("cpu")
        inputs = tuple(t.contiguous(memory_format=layout) if t.dim() == 4 else t for t in inputs)
        model = prepare_for_inference(copy.deepcopy(net), "cpu")
        if case.backend == "compile":
            # Dynamo traces through the lru_caches of the pixel grid and the padding masks (it
            # says so in a warning); building them inside the compiled graph gives the same values.
            warnings.filterwarnings("ignore", message="Dynamo detected a call to a `functools.lru_cache`")
            model = torch.compile(model)
    return (lambda: model(*inputs)), facts


def _baseline(case: BenchCase, stack: contextlib.ExitStack) -> Preparation:

    model = make_baseline(case.model)
    inputs = synthetic_inputs(case.batch, case.height, case.width)
    return (lambda: model(*inputs)), lambda: {"params": 0, "gflops": None}


def kitti_like_K(width: int, height: int) -> np.ndarray:
    """KITTI's focal length (721.5 px) with the principal point at the image centre."""
    return np.array([[721.5, 0.0, width / 2 - 0.5], [0.0, 721.5, height / 2 - 0.5], [0.0, 0.0, 1.0]])


def _kitti_read(case: BenchCase, stack: contextlib.ExitStack) -> Preparation:
    """Read frames (RGB, sparse and ground-truth PNGs, the default 352x1216 crop) round-robin
    from a drive written at the raw size; the page cache is warm after the first pass."""

    root = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="chadet-bench-")))
    rng = np.random.default_rng(0)
    w, h = case.width, case.height
    K = kitti_like_K(w, h)
    # Smooth image plus noise: compresses like a photo, not like pure noise.
    ramp = np.linspace(0, 200, w, dtype=np.float32)[None, :, None] + np.linspace(0, 40, h, dtype=np.float32)[:, None, None]
    frames = []
    for i in range(4):
        rgb = np.clip(ramp + rng.normal(0, 12, (h, w, 3)), 0, 255).astype(np.uint8)
        dense = rng.uniform(2.0, 80.0, (h, w)).astype(np.float32)
        sparse = np.where(rng.random((h, w)) < 0.05, dense, 0).astype(np.float32)
        gt = np.where(rng.random((h, w)) < 0.3, dense, 0).astype(np.float32)
        frames.append(Frame(rgb=rgb, sparse_depth=sparse, K=K, id=FrameId("bench", "0005", str(i)), gt_depth=gt))
    write_kitti_drive(root, frames, first_depth_id=0)
    reader = KittiReader(root, "0005")
    counter = itertools.count()
    return (lambda: reader[next(counter) % len(reader)]), lambda: {"params": 0, "gflops": None}


def _sparse_to_dense(case: BenchCase, stack: contextlib.ExitStack) -> Preparation:

    module = default_network().sparse_to_dense.eval()
    sparse = synthetic_inputs(case.batch, case.height, case.width)[1]
    return (lambda: module(sparse)), lambda: {"params": sum(p.numel() for p in module.parameters()), "gflops": None}


def _point_cloud(case: BenchCase, stack: contextlib.ExitStack) -> Preparation:

    rng = np.random.default_rng(0)
    w, h = case.width, case.height
    K = kitti_like_K(w, h)
    depth = rng.uniform(2.0, 80.0, (h, w)).astype(np.float32)
    rgb = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    return (lambda: point_cloud(depth, rgb, K, np.eye(4), 50_000, 80.0)), lambda: {"params": 0, "gflops": None}


def _prepare(case: BenchCase, stack: contextlib.ExitStack) -> Preparation:
    """The timed call of `case`, and a function giving its static facts (params, GFLOPs)."""
    if case.preparer is not None:

        module, _, function = case.preparer.partition(":")
        return getattr(importlib.import_module(module), function)(case, stack)
    if case.model == "point-cloud":
        return _point_cloud(case, stack)
    if case.model == "chadet":
        return _network(case, stack)
    if case.model == "kitti-read":
        return _kitti_read(case, stack)
    if case.model == "sparse-to-dense":
        return _sparse_to_dense(case, stack)
    return _baseline(case, stack)


def _percentile(sorted_times: list[float], q: float) -> float:
    return sorted_times[min(len(sorted_times) - 1, int(round(q * (len(sorted_times) - 1))))]


def _run_case(case: BenchCase) -> dict:
    if case.threads:
        torch.set_num_threads(case.threads)
    torch.manual_seed(0)
    cuda = case.backend == "cuda"
    with contextlib.ExitStack() as stack:
        call, facts = _prepare(case, stack)
        rss_before = _rss_mb()
        times = []
        with torch.inference_mode():
            for _ in range(case.warmup + case.runs):
                with timed("cuda" if cuda else "cpu") as clock:
                    call()
                times.append(clock.seconds)
        peak_rss = _rss_mb()
        peak_cuda = torch.cuda.max_memory_allocated() / 2**20 if cuda else None
        info = facts()
    first_call = times[0]
    times = sorted(times[case.warmup:])
    median = statistics.median(times)
    return {
        **asdict(case),
        "status": "ok",
        **info,
        "median_ms": 1000 * median,
        "p90_ms": 1000 * _percentile(times, 0.9),
        "frames_per_s": case.batch / median,
        "first_call_ms": 1000 * first_call,  # includes torch.compile's compilation
        "peak_rss_mb": peak_rss,
        "rss_before_forward_mb": rss_before,
        "peak_cuda_mb": peak_cuda,
    }


def unavailable(case: BenchCase, reason: str) -> dict:
    """The result row of a case that could not run."""
    first_line = reason.strip().splitlines()[0] if reason.strip() else "unknown error"
    return {**asdict(case), "status": f"unavailable: {first_line[:200]}"}


def _child(case: BenchCase, queue) -> None:
    # A spawned interpreter starts with glibc's defaults: measure what the app runs.
    tuned = keep_freed_memory()
    try:
        result = _run_case(case)
    except Exception as exc:  # any failure of one backend is a result, not a crash of the benchmark
        result = unavailable(case, f"{type(exc).__name__}: {exc}")
    queue.put({**result, "keep_freed_memory": tuned})


def run_case_isolated(case: BenchCase) -> dict:
    """Run one case in a fresh spawned interpreter and return its measurements."""
    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    process = ctx.Process(target=_child, args=(case, queue))
    process.start()
    while True:
        # Sampled before waiting: a child that exits has flushed its result into the queue.
        alive = process.is_alive()
        try:
            result = queue.get(timeout=1.0)
            break
        except queue_module.Empty:
            if not alive:  # killed (e.g. out of memory) before it could report
                result = unavailable(case, f"benchmark process died with exit code {process.exitcode}")
                break
    process.join()
    return result
