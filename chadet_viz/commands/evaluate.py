"""`chadet-viz eval`: the peers' protocol for CHADET weights and the classical baselines."""
from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import typer
from rich.console import Console
from rich.table import Table

from chadet_core.datasets import DATASETS
from chadet_core.errors import UserInputError
from chadet_viz.commands.common import parse_int_range
from chadet_viz.errors import user_errors

#: Every registered dataset, and a folder of your own (scored like KITTI unless --eval-dataset says otherwise).
EVAL_DATASETS = (*DATASETS, "folder")


@user_errors
def evaluate(
    dataset: str = typer.Option(..., help=f"One of: {', '.join(EVAL_DATASETS)}."),
    ckpt: list[str] = typer.Option([], help="Weights (.safetensors), an ONNX export (.onnx, run by ONNX Runtime) "
                                   "or a baseline name (nearest, linear, morphological, pullpush); repeat to compare. "
                                   "Default: the shipped weights."),
    root: Optional[Path] = typer.Option(None, help="Dataset root (real datasets)."),
    seq: list[str] = typer.Option([], help="Sequence(s) to evaluate; repeat the option."),
    frames: Optional[str] = typer.Option(None, help="Frame range start:stop:step within each sequence."),
    seeds: str = typer.Option("1000000:1000004", help="Held-out synthetic worlds to evaluate on."),
    frames_per_seed: int = typer.Option(10, min=1, help="Frames per synthetic world."),
    eval_dataset: Optional[str] = typer.Option(None, help="Evaluation range preset for 'folder' data (e.g. kitti, void)."),
    ablations: bool = typer.Option(False, help="Also evaluate each CHADET model with its output head zeroed, with "
                                   "grey images, and with each decoder stage's attention heads dropped."),
    out: Optional[Path] = typer.Option(None, help="Write the results as JSON here."),
    overwrite: bool = typer.Option(False, help="Allow --out to replace an existing file."),
    strict: bool = typer.Option(False, help="Stop at the first frame that cannot be read (default: skip it and "
                                "list it in the table's note and the JSON)."),
    device: str = typer.Option("cpu", help="torch device."),
) -> None:
    """Evaluate models: MAE/RMSE (mm), iMAE/iRMSE (1/km) per image, averaged over images; and RMSE
    at object boundaries (pixels next to a ground-truth depth jump of more than 10 %)."""
    from chadet_core.data.sources import SYNTHETIC, dataset_frames, synthetic_frames
    from chadet_core.datasets import dataset_spec
    from chadet_core.evaluation.evaluate import ablation_variants
    from chadet_core.evaluation.evaluate import evaluate as run_eval
    from chadet_core.inference.predictor import load_depth_model
    from chadet_core.model import Chadet

    if out is not None and out.exists() and not overwrite:
        raise UserInputError(f"{out} already exists (pass --overwrite to replace it)")
    if dataset not in EVAL_DATASETS:
        raise UserInputError(f"unknown dataset {dataset!r}: expected one of {', '.join(EVAL_DATASETS)}")
    metric_set = eval_dataset or {"kitti-val-selection": "kitti", "folder": "kitti"}.get(dataset, dataset)
    if dataset in SYNTHETIC:
        from chadet_core.data.synthetic import is_held_out

        seed_list = parse_int_range(seeds, "--seeds")
        leaked = [s for s in seed_list if not is_held_out(s)]
        if leaked:
            typer.secho(f"warning: seeds {leaked[:3]} are training seeds, not held out", fg=typer.colors.YELLOW, err=True)
        data = synthetic_frames(dataset, seed_list, frames_per_seed, with_neighbours=False, crop_for_eval=True)
    else:
        data = dataset_frames(dataset, root, seq, with_neighbours=False, frame_range=frames)
    domain = dataset_spec(metric_set).world
    data = list(data) if ablations else data
    reports, ablation_rows = [], []
    for spec in ckpt or [None]:
        model, name = load_depth_model(spec, domain, metric_set)
        full = run_eval(model, name, data, metric_set, device, strict)
        reports.append(full)
        if ablations and isinstance(model, Chadet):
            for label, variant, frames_ in ablation_variants(model, data):
                report = run_eval(variant, f"{name} | {label}", frames_, metric_set, device)
                reports.append(report)
                ablation_rows.append((name, label, full.metrics, report.metrics))

    table = Table(title=f"{dataset}: {reports[0].frames} frames")
    for col in ("model", "MAE mm", "RMSE mm", "iMAE 1/km", "iRMSE 1/km", "boundary RMSE mm", "params", "latency ms"):
        table.add_column(col, justify="right")
    for r in reports:
        m = r.metrics
        boundary = f"{r.boundary_metrics['RMSE']:.1f}" if r.boundary_metrics else "-"
        table.add_row(r.model, f"{m['MAE']:.1f}", f"{m['RMSE']:.1f}", f"{m['iMAE']:.3f}", f"{m['iRMSE']:.3f}",
                      boundary, f"{r.params:,}", f"{r.median_latency_ms:.0f}")
    console = Console(width=140)
    console.print(table)
    if ablation_rows:
        changes = Table(title="ablations: change against the full model")
        for col in ("model", "ablation", "RMSE mm", "RMSE change", "MAE change"):
            changes.add_column(col, justify="right")
        for name, label, base, m in ablation_rows:
            changes.add_row(name, label, f"{m['RMSE']:.1f}", f"{100 * (m['RMSE'] / base['RMSE'] - 1):+.1f} %",
                            f"{100 * (m['MAE'] / base['MAE'] - 1):+.1f} %")
        console.print(changes)
    if reports[0].unreadable:
        listed = "; ".join(f"{u['index']}: {u['reason']}" for u in reports[0].unreadable[:5])
        typer.secho(f"skipped {len(reports[0].unreadable)} frames that could not be read ({listed})",
                    fg=typer.colors.YELLOW)
    if any(r.skipped for r in reports):
        typer.echo(f"skipped (no ground truth in range): {len(reports[0].skipped)} frames")
    if out is not None:
        from chadet_core.atomic import atomic_write

        text = json.dumps({"dataset": dataset, "reports": [r.to_dict() for r in reports]}, indent=2)
        atomic_write(out, lambda tmp: Path(tmp).write_text(text), overwrite)
        typer.echo(f"results written to {out}")
