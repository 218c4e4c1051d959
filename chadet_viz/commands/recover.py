"""`chadet-viz recover`: complete recordings from the partial files that killed runs left."""
from __future__ import annotations

from pathlib import Path

import typer

from chadet_viz.errors import user_errors


@user_errors
def recover(
    path: Path = typer.Argument(..., help="A recording a killed run was writing (NAME.rrd), one of its partial "
                                          "files (NAME.rrd.PID.partial), or a folder to search."),
) -> None:
    """Turn the partial recordings of killed runs (kill -9, the OOM killer, a power cut, a full disk)
    into complete recordings, NAME.recovered.rrd beside them, holding every frame written before
    the run stopped. Nothing is replaced: a name already taken gets -2, -3, ..."""
    from chadet_core.atomic import free_name
    from chadet_viz.rrd_files import RECOVERED_SUFFIX, RecordingError, left_behind, left_behind_in, recover, target_of

    if path.is_dir():
        partials = left_behind_in(path)
    elif target_of(path) is not None:
        if not path.is_file():
            raise RecordingError(f"{path}: no such partial recording")
        if path not in left_behind(target_of(path)):
            raise RecordingError(f"{path}: a running process is still writing it")
        partials = [path]
    elif path.suffix == ".rrd":
        partials = left_behind(path)
    else:
        raise RecordingError(f"{path}: expected a folder, an .rrd recording or its .partial file")
    if not partials:
        raise RecordingError(f"{path}: no partial recording of a killed run found there")
    for partial in partials:
        target = target_of(partial)
        out = free_name(target.with_name(target.name.removesuffix(".rrd") + RECOVERED_SUFFIX))
        timeline, count = recover(partial, out)
        if count:
            typer.echo(f"{out}: {count} {timeline}s recovered from {partial.name}")
        else:
            typer.echo(f"{partial}: held no {timeline} (its run was killed before the first); removed")
