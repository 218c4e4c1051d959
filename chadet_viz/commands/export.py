"""`chadet-viz export`: CHADET weights to an ONNX file (K an input, dynamic or fixed size)."""
from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from chadet_core.errors import UserInputError
from chadet_viz.errors import user_errors

#: The frame the export is checked on when no fixed size is given: KITTI's evaluation crop.
CHECK_SIZE = (352, 1216)


@user_errors
def export(
    onnx: Path = typer.Option(..., "--onnx", help="Where to write the .onnx file."),
    ckpt: Optional[Path] = typer.Option(None, help="Weights (.safetensors). Default: the shipped street weights."),
    height: Optional[int] = typer.Option(None, min=1, help="Fixed input height (with --width); default: dynamic."),
    width: Optional[int] = typer.Option(None, min=1, help="Fixed input width (with --height); default: dynamic."),
    opset: Optional[int] = typer.Option(None, min=18, help="ONNX opset (default: the exporter's, 20)."),
    overwrite: bool = typer.Option(False, help="Replace an existing file."),
) -> None:
    """Export CHADET to ONNX, then report how far ONNX Runtime is from PyTorch on a synthetic frame."""
    from chadet_core.errors import CheckpointError
    from chadet_core.inference.onnx import OnnxDepthModel, export_onnx, max_difference
    from chadet_core.inference.predictor import shipped_weights
    from chadet_core.inference.weights import load_weights

    if (height is None) != (width is None):
        raise UserInputError("give both --height and --width for a fixed-size export, or neither for a dynamic one")
    # Checked here, before minutes of export, with the option's name in the message.
    if onnx.exists() and not overwrite:
        raise UserInputError(f"{onnx} already exists (pass --overwrite to replace it)")
    if ckpt is None:
        ckpt = shipped_weights("street")
        if not ckpt.is_file():
            raise CheckpointError(f"{ckpt}: shipped street weights are missing (pass --ckpt WEIGHTS.safetensors)")
    model = load_weights(ckpt)
    size = (height, width) if height is not None else None
    shape = f"fixed {height}x{width} (HxW), dynamic batch" if size else "dynamic batch, height and width"
    typer.echo(f"exporting {ckpt.name} ({shape}); this takes a minute ...")
    export_onnx(model, onnx, size=size, opset=opset, overwrite=overwrite, info={"weights": ckpt.name})
    check = size or CHECK_SIZE
    diff = max_difference(model, OnnxDepthModel(onnx), *check)
    typer.echo(f"wrote {onnx} ({onnx.stat().st_size / 1e6:.1f} MB); PyTorch vs ONNX Runtime on a synthetic "
               f"{check[1]}x{check[0]} frame: max |difference| {1000 * diff:.4f} mm")
