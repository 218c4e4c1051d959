"""`chadet-viz eval`: the peers' protocol for CHADET weights and the classical baselines."""
from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Optional

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from chadet_core.datasets import DATASETS
from chadet_core.errors import UserInputError
from chadet_viz.commands.common import parse_int_range
from chadet_viz.errors import user_errors

if TYPE_CHECKING:
    from chadet_core.evaluation.evaluate import EvalReport

#: Every registered dataset, and a folder of your own (scored like KITTI unless --eval-dataset says otherwise).
EVAL_DATASETS = (*DATASETS, "folder")
#: The metrics of the intervals table (the JSON has every one of `INTERVAL_METRICS`).
TABLE_INTERVAL_METRICS = ("RMSE", "MAE", "iRMSE", "RMSE_boundary", "RMSE_interior")
#: The reference of the paired differences when --reference is not given and it is evaluated.
DEFAULT_REFERENCE = "pullpush"


@user_errors
def evaluate(
    dataset: str = typer.Option(..., help=f"One of: {', '.join(EVAL_DATASETS)}."),
    ckpt: list[str] = typer.Option([], help="Weights (.safetensors), an ONNX export (.onnx, run by ONNX Runtime), "
                                   "a baseline name (nearest, linear, morphological, pullpush), or your own network: "
                                   "package.module:factory, or a torch.hub folder (DIR or DIR:NAME); repeat to "
                                   "compare. Default: the shipped weights."),
    root: Optional[Path] = typer.Option(None, help="Dataset root (real datasets)."),
    seq: list[str] = typer.Option([], help="Sequence(s) to evaluate; repeat the option. Default: all of them "
                                  "(every KITTI drive under --root; the whole split or folder otherwise)."),
    frames: Optional[str] = typer.Option(None, help="Frame range start:stop:step within each sequence."),
    seeds: str = typer.Option("1000000:1000004", help="Held-out synthetic worlds to evaluate on."),
    frames_per_seed: int = typer.Option(10, min=1, help="Frames per synthetic world."),
    eval_dataset: Optional[str] = typer.Option(None, help="Evaluation range preset for 'folder' data (e.g. kitti, void)."),
    ablations: bool = typer.Option(False, help="Also evaluate each CHADET model with its output head zeroed, with "
                                   "grey images, and with each decoder stage's attention heads dropped."),
    reference: Optional[str] = typer.Option(None, help="Model the others are compared with, world by world (a "
                                            "--ckpt value or a model name as the table shows it). Default: "
                                            "pullpush when it is among the --ckpt ones, else none."),
    out: Optional[Path] = typer.Option(None, help="Write the results as JSON here."),
    overwrite: bool = typer.Option(False, help="Allow --out to replace an existing file."),
    strict: bool = typer.Option(False, help="Stop at the first frame that cannot be read (default: skip it and "
                                "list it in the table's note and the JSON)."),
    device: str = typer.Option("cpu", help="torch device."),
) -> None:
    """Evaluate models: MAE/RMSE (mm), iMAE/iRMSE (1/km) per image, averaged over images; RMSE at
    object boundaries (pixels next to a ground-truth depth jump of more than 10 %) and in the
    interior; RMSE and MAE by ground-truth depth band (10 m outdoors, 1 m indoors); and 95 %
    bootstrap intervals over worlds (synthetic seeds, drives, sequences), with each model's
    paired difference to the reference."""
    from chadet_core.data.sources import SYNTHETIC, dataset_frames, synthetic_frames
    from chadet_core.datasets import dataset_spec
    from chadet_core.evaluation.evaluate import ablation_variants, compare_with_reference
    from chadet_core.evaluation.evaluate import evaluate as run_eval
    from chadet_core.inference.predictor import Predictor, load_depth_model, parameter_count
    from chadet_core.model import Chadet

    if out is not None and out.exists() and not overwrite:
        raise UserInputError(f"{out} already exists (pass --overwrite to replace it)")
    if dataset not in EVAL_DATASETS:
        raise UserInputError(f"unknown dataset {dataset!r}: expected one of {', '.join(EVAL_DATASETS)}")
    metric_set = eval_dataset or {"kitti-val-selection": "kitti", "folder": "kitti"}.get(dataset, dataset)
    # Loaded before any frame is read, so a bad --ckpt or --reference fails at once.
    models = [load_depth_model(spec, dataset_spec(metric_set).world, metric_set) for spec in ckpt or [None]]
    reference_index = _reference_index(reference, ckpt, [name for _, name in models])
    if dataset in SYNTHETIC:
        from chadet_core.data.synthetic import is_held_out

        seed_list = parse_int_range(seeds, "--seeds")
        leaked = [s for s in seed_list if not is_held_out(s)]
        if leaked:
            typer.secho(f"warning: seeds {leaked[:3]} are training seeds, not held out", fg=typer.colors.YELLOW, err=True)
        data = synthetic_frames(dataset, seed_list, frames_per_seed, with_neighbours=False, crop_for_eval=True)
    else:
        data = dataset_frames(dataset, root, seq, with_neighbours=False, frame_range=frames)
    data = list(data) if ablations else data
    reports, ablation_rows, full_reports = [], [], []
    for model, name in models:
        full = run_eval(Predictor(model, name, device, stage_depths=True), data, metric_set, parameter_count(model),
                        strict)
        reports.append(full)
        full_reports.append(full)
        if ablations and isinstance(model, Chadet):
            for label, variant, frames_ in ablation_variants(model, data):
                report = run_eval(Predictor(variant, f"{name} | {label}", device), frames_, metric_set,
                                  parameter_count(variant))
                reports.append(report)
                ablation_rows.append((name, label, full.metrics, report.metrics))
    if reference_index is not None:
        compare_with_reference(reports, full_reports[reference_index])

    table = Table(title=f"{dataset}: {reports[0].frames} frames")
    for col in ("model", "MAE mm", "RMSE mm", "iMAE 1/km", "iRMSE 1/km", "boundary RMSE mm", "interior RMSE mm",
                "params", "latency ms"):
        table.add_column(col, justify="right")
    for r in reports:
        m = r.metrics
        table.add_row(r.model, f"{m['MAE']:.1f}", f"{m['RMSE']:.1f}", f"{m['iMAE']:.3f}", f"{m['iRMSE']:.3f}",
                      _value(m, "RMSE_boundary"), _value(m, "RMSE_interior"), f"{r.params:,}",
                      f"{r.median_latency_ms:.0f}")
    console = Console(width=140)
    console.print(table)
    console.print(_interval_table(reports, None if reference_index is None else full_reports[reference_index].model))
    if any(r.bands for r in full_reports):
        console.print(_band_table(full_reports))
    if any(r.stages for r in full_reports):
        console.print(_stage_table(full_reports))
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


def _band_table(reports: list[EvalReport]) -> Table:
    """Error by distance: one row per ground-truth depth band ("0-10 m"), the share of the
    evaluated pixels in it, and each model's RMSE and MAE (mm, per image then averaged over the
    frames with pixels in the band; "-" where none has)."""
    from chadet_core.evaluation.bands import band_label

    bands = reports[0].bands
    total = sum(b["pixels"] for b in bands) or 1
    table = Table(title="by depth band (ground truth)")
    table.add_column("band", justify="right")
    table.add_column("pixels %", justify="right")
    for r in reports:
        table.add_column(f"{escape(r.model)} RMSE mm", justify="right")
        table.add_column(f"{escape(r.model)} MAE mm", justify="right")
    for i, band in enumerate(bands):
        row = [band_label(band["band"]), f"{100 * band['pixels'] / total:.1f}"]
        for r in reports:
            row += [_value(r.bands[i], "RMSE"), _value(r.bands[i], "MAE")]
        table.add_row(*row)
    return table


def _stage_table(reports: list[EvalReport]) -> Table:
    """Each CHADET model's decoder stages, coarse to fine: what each stage's own depth map scores
    on the same pixels as the output."""
    table = Table(title="decoder stages: each stage's own depth, upsampled to the image")
    for col in ("model", "stage stride", "MAE mm", "RMSE mm", "boundary RMSE mm", "interior RMSE mm"):
        table.add_column(col, justify="right")
    for r in reports:
        for stage in r.stages:
            table.add_row(r.model, str(stage["stride"]), f"{stage['MAE']:.1f}", f"{stage['RMSE']:.1f}",
                          _value(stage, "RMSE_boundary"), _value(stage, "RMSE_interior"))
        if r.stages:
            m = r.metrics
            table.add_row(r.model, "output", f"{m['MAE']:.1f}", f"{m['RMSE']:.1f}", _value(m, "RMSE_boundary"),
                          _value(m, "RMSE_interior"))
    return table


def _reference_index(requested: str | None, specs: list[str], names: list[str]) -> int | None:
    """Which of the evaluated models (`names`, loaded from `specs`) the others are compared with:
    `requested` as a --ckpt value or a model name; by default pull-push where it is evaluated."""
    if requested is None:
        return specs.index(DEFAULT_REFERENCE) if DEFAULT_REFERENCE in specs else None
    for candidates in (specs, names):
        if requested in candidates:
            return candidates.index(requested)
    raise UserInputError(f"--reference {requested!r} is not an evaluated model: expected a --ckpt value or one of "
                         f"{', '.join(names)}")


def _value(metrics: dict[str, float], name: str) -> str:
    """One mm metric for the table; "-" where no frame had the region."""
    return f"{metrics[name]:.1f}" if name in metrics else "-"


def _interval_table(reports: list[EvalReport], reference: str | None) -> Table:
    """model, metric, mean [95 % interval] over worlds and, with a reference, the paired
    difference to it [interval] and in percent."""
    first = reports[0].intervals
    worlds = first["metrics"]["RMSE"]["worlds"]
    table = Table(title=f"{100 * first['level']:.0f} % bootstrap intervals over {worlds} worlds "
                        f"({first['resamples']} resamples of the per-world means)")
    columns = ["model", "metric", "mean [low, high]"] + ([f"minus {reference} [low, high]"] if reference else [])
    for col in columns:
        table.add_column(escape(col), justify="right")    # "[low, high]" is not Rich markup
    for r in reports:
        for name in TABLE_INTERVAL_METRICS:
            if name not in r.intervals["metrics"]:
                continue
            digits = 3 if name.startswith("i") else 1
            cell = r.intervals["metrics"][name]
            row = [r.model, name, f"{cell['mean']:.{digits}f} [{cell['low']:.{digits}f}, {cell['high']:.{digits}f}]"]
            if reference:
                row.append(_difference(r, name, digits))
            table.add_row(*map(escape, row))
    return table


def _difference(report: EvalReport, name: str, digits: int) -> str:
    """The difference cell: "+d [+low, +high] (+p % [+low, +high])", "reference" for the reference."""
    if report.against_reference is None:
        return "reference"
    cell = report.against_reference["metrics"].get(name)
    if cell is None:
        return "-"
    return (f"{cell['difference']:+.{digits}f} [{cell['low']:+.{digits}f}, {cell['high']:+.{digits}f}] "
            f"({cell['percent']:+.1f} % [{cell['percent_low']:+.1f}, {cell['percent_high']:+.1f}])")
