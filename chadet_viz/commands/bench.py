"""`chadet-viz bench`: latency, peak memory, parameters and FLOPs, as a table and JSON."""
from __future__ import annotations

import json
import time
from pathlib import Path

import typer
from rich.console import Console
from rich.table import Table

from chadet_viz.errors import user_errors


def parse_size(text: str) -> tuple[int, int]:
    """'1216x352' -> (1216, 352): width first, as image sizes are usually written."""
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ValueError(f"size {text!r} must look like WIDTHxHEIGHT, e.g. 1216x352") from None
    if w <= 0 or h <= 0:
        raise ValueError(f"size {text!r} must be positive")
    return w, h


@user_errors
def bench(
    sizes: str = typer.Option("1216x352,640x480", help="Comma-separated WIDTHxHEIGHT input sizes."),
    batch: str = typer.Option("1", help="Comma-separated batch sizes."),
    runs: int = typer.Option(20, min=1, help="Timed forward passes per case (after warm-up)."),
    warmup: int = typer.Option(3, min=0, help="Untimed warm-up passes per case."),
    threads: int = typer.Option(0, min=0, help="torch intra-op threads (0 = torch's default)."),
    out: Path = typer.Option(Path("benchmarks/results"), help="Folder for the JSON results file."),
) -> None:
    """Benchmark CHADET's forward pass (batch, eval, no grad) on synthetic KITTI-like input."""
    from chadet_core.benchmark import BenchCase, describe_machine, run_case_isolated

    cases = [BenchCase("chadet", w, h, int(b), runs, warmup, threads)
             for w, h in map(parse_size, sizes.split(",")) for b in batch.split(",")]
    console = Console(width=140)
    machine = describe_machine()
    console.print(f"[bold]{machine['cpu']}[/], {machine['cores']} cores, torch {machine['torch']}")
    results = []
    for case in cases:
        console.print(f"running {case.model} {case.width}x{case.height} batch {case.batch} ...")
        results.append(run_case_isolated(case))
    table = Table(title="forward latency (eval, inference_mode)")
    for col in ("model", "size", "batch", "median ms", "p90 ms", "frames/s", "peak RSS MB", "params", "GFLOPs"):
        table.add_column(col, justify="right")
    for r in results:
        table.add_row(r["model"], f"{r['width']}x{r['height']}", str(r["batch"]), f"{r['median_ms']:.1f}",
                      f"{r['p90_ms']:.1f}", f"{r['frames_per_s']:.2f}", f"{r['peak_rss_mb']:.0f}",
                      f"{r['params']:,}", f"{r['gflops']:.2f}")
    console.print(table)
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"bench-{time.strftime('%Y%m%d-%H%M%S')}.json"
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps({"machine": machine, "results": results}, indent=2))
    tmp.replace(path)
    console.print(f"results written to {path}")
