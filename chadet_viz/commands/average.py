"""`chadet-viz average`: the weight average (model soup) of fine-tunes of one network."""
from __future__ import annotations

from pathlib import Path

import typer

from chadet_core.errors import UserInputError
from chadet_viz.errors import user_errors


@user_errors
def average(
    weights: list[Path] = typer.Argument(..., help="Two or more weights files (.safetensors) of one network, "
                                                   "e.g. a release and its fine-tunes; the last one's info is kept."),
    out: Path = typer.Option(..., "--out", help="Where to write the averaged weights (.safetensors)."),
    overwrite: bool = typer.Option(False, help="Replace an existing file."),
) -> None:
    """Average weights files tensor by tensor, BatchNorm statistics included (Wortsman et al.'s
    model soup). Evaluate the result with `chadet-viz eval` beside its sources before using it."""
    from chadet_core.inference.weights import average_weights, save_weights

    if out.suffix != ".safetensors":
        raise UserInputError(f"{out}: --out must end in .safetensors")
    if out.exists() and not overwrite:
        raise UserInputError(f"{out} already exists (pass --overwrite to replace it)")
    if out.resolve() in {w.resolve() for w in weights}:
        raise UserInputError(f"{out} is one of the files being averaged; write the average elsewhere")
    model, info = average_weights(weights)
    save_weights(out, model, info=info, overwrite=overwrite)
    typer.echo(f"wrote {out}: the average of {', '.join(w.name for w in weights)}")
