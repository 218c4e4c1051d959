"""`chadet-viz bench`: latency, peak memory, parameters and FLOPs per model, backend, size and
batch, plus the data side, as a table and JSON."""
from __future__ import annotations

import json
import os
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import typer
from rich.console import Console
from rich.table import Table

from chadet_core.atomic import atomic_write
from chadet_core.errors import UserInputError
from chadet_viz.commands.common import parse_wh
from chadet_viz.errors import user_errors


def parse_size(text: str) -> tuple[int, int]:
    """'1216x352' -> (1216, 352), width first."""
    return parse_wh(text, "size")


def parse_list(text: str) -> list[str]:
    """'a, b,,c' -> ['a', 'b', 'c']."""
    return [item.strip() for item in text.split(",") if item.strip()]


def parse_batches(text: str) -> list[int]:
    try:
        batches = [int(b) for b in parse_list(text)]
    except ValueError as exc:
        raise UserInputError(f"batch sizes {text!r} must be comma-separated integers, e.g. 1,8") from exc
    if not batches or min(batches) < 1:
        raise UserInputError(f"batch sizes {text!r} must be positive")
    return batches


def results_table(results: list[dict]) -> Table:
    table = Table(title="latency per call (eval, inference_mode; data and app side: one read, module call, cloud or logged frame)")
    for col in ("model", "backend", "size", "batch", "median ms", "p90 ms", "frames/s", "peak MB", "params", "GFLOPs", "notes"):
        table.add_column(col, justify="left" if col in ("model", "backend", "notes") else "right")
    for r in results:
        backend = r["backend"] if r.get("precision", "fp32") == "fp32" else f"{r['backend']} {r['precision']}"
        row = [r["model"], backend, f"{r['width']}x{r['height']}", str(r["batch"])]
        if r["status"] != "ok":
            table.add_row(*row, *["-"] * 6, r["status"])
            continue
        peak = r["peak_cuda_mb"] if r["peak_cuda_mb"] is not None else r["peak_rss_mb"]
        notes = "peak = CUDA allocated" if r["peak_cuda_mb"] is not None else "peak = process RSS"
        if r["backend"] == "compile":
            notes += f"; first call {r['first_call_ms'] / 1000:.0f} s (compiling)"
        table.add_row(*row, f"{r['median_ms']:.1f}", f"{r['p90_ms']:.1f}", f"{r['frames_per_s']:.2f}", f"{peak:.0f}",
                      f"{r['params']:,}", "-" if r["gflops"] is None else f"{r['gflops']:.2f}", notes)
    return table


@user_errors
def bench(
    models: str = typer.Option("chadet,nearest,linear,morphological",
                               help="Comma-separated: chadet and/or baselines (nearest, linear, morphological, pullpush)."),
    backends: str = typer.Option("all", help="Comma-separated CHADET backends: eager, compile (torch.compile), "
                                 "onnx (ONNX Runtime), cuda (in fp32 and under bf16 and fp16 autocast); 'all' = "
                                 "those this machine may have."),
    sizes: str = typer.Option("1216x352,640x480", help="Comma-separated WIDTHxHEIGHT input sizes."),
    batch: str = typer.Option("1,8", help="Comma-separated batch sizes."),
    runs: int = typer.Option(20, min=1, help="Timed calls per case (after warm-up)."),
    warmup: int = typer.Option(3, min=0, help="Untimed warm-up calls per case (torch.compile compiles in the first)."),
    threads: int = typer.Option(0, min=0, help="Intra-op threads for torch / ONNX Runtime (0 = their default)."),
    data: bool = typer.Option(True, help="Also time the data and app side: a KITTI frame read, sparse-to-dense "
                                         "alone, a point cloud, and logging one frame into a Rerun recording."),
    out: Path = typer.Option(Path("benchmarks/results"), help="Folder for the JSON results file."),
) -> None:
    """Benchmark CHADET (every backend), the classical baselines and the data side on synthetic
    KITTI-like input; each case in a fresh process so its peak memory is its own."""
    # As `chadet-viz kitti` does: OpenMP threads sleep at barriers instead of spinning, which on a
    # busy machine decides between ~1 s and ~6 s a frame. Each case's fresh process reads it at
    # start; the user's own setting wins and is recorded with the machine.
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    from chadet_core.benchmark import (
        available_backends,
        describe_machine,
        export_for_benchmark,
        make_cases,
        run_case_isolated,
        unavailable,
    )

    backend_list = list(available_backends()) if backends.strip() == "all" else parse_list(backends)
    size_list = [parse_size(s) for s in parse_list(sizes)]
    cases = make_cases(parse_list(models), size_list, parse_batches(batch), backend_list, runs, warmup, threads, data=data)
    if data:
        from chadet_core.benchmark import BenchCase
        from chadet_viz.bench_stages import RERUN_LOG

        cases += [BenchCase("rerun-log", w, h, 1, runs=runs, warmup=warmup, threads=threads, preparer=RERUN_LOG)
                  for w, h in size_list]
    console = Console(width=160)
    machine = describe_machine()
    console.print(f"[bold]{machine['cpu']}[/], {machine['cores']} cores, torch {machine['torch']}, "
                  f"onnxruntime {machine['onnxruntime']}, GPU: {machine['cuda'] or 'none'}")
    results = []
    with tempfile.TemporaryDirectory(prefix="chadet-bench-") as tmp:
        onnx_failure = None
        if any(c.backend == "onnx" for c in cases):
            console.print("exporting CHADET to ONNX for the onnx backend ...")
            try:
                onnx_path = export_for_benchmark(tmp)
                cases = [replace(c, onnx_path=onnx_path) if c.backend == "onnx" else c for c in cases]
            except Exception as exc:  # the other backends still deserve their numbers
                onnx_failure = f"ONNX export failed: {type(exc).__name__}: {exc}"
        for case in cases:
            console.print(f"running {case.model} ({case.backend}) {case.width}x{case.height} batch {case.batch} ...")
            if case.backend == "onnx" and onnx_failure:
                results.append(unavailable(case, onnx_failure))
            else:
                results.append(run_case_isolated(case))
    console.print(results_table(results))
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"bench-{time.strftime('%Y%m%d-%H%M%S')}.json"
    text = json.dumps({"machine": machine, "results": results}, indent=2)
    atomic_write(path, lambda tmp: Path(tmp).write_text(text))
    console.print(f"results written to {path}")
