"""The `chadet-viz` command line. Each command lives in `chadet_viz/commands/`."""
from __future__ import annotations

import os
import signal

import typer

from chadet_core.allocator import keep_freed_memory
from chadet_viz.commands import average, bench, evaluate, export, info, recover, run, synth, train
from chadet_viz.errors import DEBUG_ENV
from chadet_viz.rrd_files import RERUN_LOG

app = typer.Typer(
    name="chadet-viz",
    help="CHADET depth completion: run, train, evaluate and inspect it in Rerun.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


@app.callback()
def main(debug: bool = typer.Option(False, "--debug", help=f"Show the full traceback of an internal error "
                                                           f"(also: {DEBUG_ENV}=1).")) -> None:
    """CHADET depth completion: run, train, evaluate and inspect it in Rerun."""
    if debug:
        os.environ[DEBUG_ENV] = "1"


app.command("info")(info.info)
app.command("bench")(bench.bench)
app.command("train")(train.train)
app.command("eval")(evaluate.evaluate)
app.command("synth")(synth.synth)
app.command("kitti")(run.kitti)
app.command("void")(run.void)
app.command("nyuv2")(run.nyuv2)
app.command("folder")(run.folder)
app.command("demo")(run.demo)
app.command("export")(export.export)
app.command("average")(average.average)
app.command("recover")(recover.recover)


def entry() -> None:
    """The console script: `app` with SIGTERM handled like Ctrl-C, and freed tensor memory kept
    for reuse (`keep_freed_memory`: a third of the 1216x352 forward was the kernel zeroing pages).

    A `kill` or a job scheduler's stop then finalises the recording and stops a served web viewer
    (which runs in its own session, so no signal to this process group reaches it). Not done in
    `main`, so that `app` invoked in-process (tests, notebooks) leaves the caller's process alone.
    """
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    keep_freed_memory()
    os.environ.setdefault("RUST_LOG", RERUN_LOG)
    app()
