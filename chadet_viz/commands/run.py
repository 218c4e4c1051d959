"""`chadet-viz kitti | void | nyuv2 | folder | demo`: run CHADET over a sequence into Rerun.

The options every run command shares are Typer's reusable form: one `Annotated` alias per option
(type, flag, help), listed in each command's signature with its default, and bundled into
`RunArgs` by `RunArgs.collect(locals())`. A test checks that every command offers all of them
with `RunArgs`'s defaults.
"""
import os
import re
from dataclasses import dataclass, fields
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Callable, Optional

import typer
from rich.console import Console
from rich.table import Table

from chadet_core.errors import UserInputError
from chadet_viz.commands.common import World
from chadet_viz.errors import fail, user_errors
from chadet_viz.rrd_files import RERUN_LOG

if TYPE_CHECKING:
    from chadet_viz.pipeline import RunSummary
    from chadet_viz.recording import Output

RECORDINGS_DIR = Path("recordings")
#: The demo's world: a held-out seed (never trained on), 20 frames of KITTI's crop size.
DEMO_SEED = 1_000_042
DEMO_FRAMES = 20

Frames = Annotated[Optional[str], typer.Option(
    "--frames", help="Frame range start:stop:step within the sequence, e.g. 0:200:5 (default: all).")]
Ckpt = Annotated[Optional[str], typer.Option(
    "--ckpt", help="CHADET weights (.safetensors), an ONNX export, a baseline name (pullpush, nearest, linear, "
                   "morphological), or your own network: package.module:factory, or a torch.hub folder (DIR or "
                   "DIR:NAME). Default: the shipped weights for the data's domain.")]
Compare = Annotated[Optional[str], typer.Option(
    "--compare", help="A second model (as --ckpt) logged beside the first, with a difference map.")]
Save = Annotated[Optional[Path], typer.Option(
    "--save", help="Write the recording to this .rrd (default recordings/<dataset>_<seq>.rrd unless streaming with "
                   "--spawn / --serve / --connect).")]
Overwrite = Annotated[bool, typer.Option("--overwrite", help="Replace an existing recording (and .ply files).")]
RrdFooter = Annotated[Optional[bool], typer.Option(
    "--rrd-footer/--no-rrd-footer", show_default="auto",
    help="Write the .rrd's footer (chunk index: random access, `rerun rrd verify`). It is held in memory until the "
         "end (~180 kB a frame), so by default only runs of at most 500 frames get it; `rerun rrd optimize IN -o OUT` "
         "adds it later.")]
Spawn = Annotated[bool, typer.Option("--spawn", help="Open a local Rerun viewer and stream to it.")]
Serve = Annotated[bool, typer.Option("--serve", help="Serve a web viewer on 127.0.0.1 and print its URL.")]
Connect = Annotated[Optional[str], typer.Option(
    "--connect", help="Stream to a running viewer, e.g. rerun+http://127.0.0.1:9876/proxy.")]
MaxPoints = Annotated[int, typer.Option(
    "--max-points", min=1, help="Point budget of each frame's cloud (voxel-downsampled).")]
Stages = Annotated[str, typer.Option(
    "--stages", help="Decoder stages whose attention maps are logged: all, none or e.g. 0,2 (0 = coarsest). The "
                     "per-stage errors and head contributions are logged for every stage in any case.")]
Heads = Annotated[str, typer.Option("--heads", help="Heads logged in each chosen stage: all or e.g. 0,1.")]
Knockouts = Annotated[bool, typer.Option(
    "--knockouts", help="Also knock each head out, and cut the head chain, and log the depth change of each (one "
                        "extra forward pass per head and one more: slow; the run's summary reports the cost). By "
                        "default each head's direct contribution to its stage is logged, at no extra forward.")]
QueryPixel = Annotated[str, typer.Option(
    "--query-pixel", help="Pixels whose attention weights are shown: auto (each frame's 4 worst boundary pixels; "
                          "without ground truth, where the decoder's stages changed the depth most) or U,V pixels "
                          "separated by ';', e.g. '608,176;300,120'.")]
PlyDir = Annotated[Optional[Path], typer.Option(
    "--ply-dir", help="Also write each frame's point cloud to this folder as .ply.")]
Device = Annotated[str, typer.Option("--device", help="torch device, e.g. cpu or cuda.")]
Strict = Annotated[bool, typer.Option(
    "--strict", help="Stop at the first frame that cannot be read (the frames done are kept in the recording). "
                     "Default: skip it, say so, and go on.")]
Map = Annotated[Optional[bool], typer.Option(
    "--map/--no-map", show_default="auto",
    help="Accumulate the frames' point clouds in world coordinates: the 3D view builds the drive's map up to the "
         "current frame. Default: on when the cameras can be placed: by the data's poses (KITTI with OXTS, VOID, "
         "synthetic, a folder's poses.txt) or else by the shipped pose network.")]
MapPoints = Annotated[int, typer.Option(
    "--map-points", min=1, help="Points each frame adds to the map (an even subset of its cloud).")]


@dataclass(frozen=True)
class RunArgs:
    """The options every run command shares, with their defaults (the commands repeat these)."""

    frames: Optional[str] = None
    ckpt: Optional[str] = None
    compare: Optional[str] = None
    save: Optional[Path] = None
    overwrite: bool = False
    rrd_footer: Optional[bool] = None
    spawn: bool = False
    serve: bool = False
    connect: Optional[str] = None
    max_points: int = 40_000
    stages: str = "all"
    heads: str = "all"
    knockouts: bool = False
    query_pixel: str = "auto"
    ply_dir: Optional[Path] = None
    device: str = "cpu"
    strict: bool = False
    map: Optional[bool] = None
    map_points: int = 4000

    @classmethod
    def collect(cls, values: dict) -> "RunArgs":
        """The shared options out of a command's `locals()`."""
        return cls(**{f.name: values[f.name] for f in fields(cls)})


def parse_selection(text: str, what: str) -> Optional[tuple]:
    """'all' -> None, 'none' -> (), '0,2' -> (0, 2)."""
    text = text.strip().lower()
    if text == "all":
        return None
    if text == "none":
        return ()
    try:
        values = tuple(sorted({int(v) for v in text.split(",")}))
    except ValueError as exc:
        raise UserInputError(f"{what} {text!r}: expected all, none or a comma list of indices like 0,2") from exc
    if any(v < 0 for v in values):
        raise UserInputError(f"{what} {text!r}: indices are >= 0")
    return values


def parse_pixels(text: str) -> Optional[tuple]:
    """'auto' -> None (chosen per frame); '608,176;300,120' -> ((608, 176), (300, 120))."""
    if text.strip().lower() == "auto":
        return None
    pixels = []
    for part in filter(None, (p.strip() for p in text.split(";"))):
        match = re.fullmatch(r"(\d+)\s*,\s*(\d+)", part)
        if match is None:
            raise UserInputError(f"--query-pixel {text!r}: expected auto or U,V pixel coordinates separated by ';', "
                                 f"e.g. 608,176;300,120")
        pixels.append((int(match[1]), int(match[2])))
    if not pixels:
        raise UserInputError(f"--query-pixel {text!r}: expected auto or at least one U,V pixel")
    return tuple(pixels)


def default_recording(dataset: str, label: str) -> Path:
    """recordings/<dataset>_<sequence>.rrd, the sequence's name made safe for a file name."""
    return RECORDINGS_DIR / f"{dataset}_{re.sub(r'[^A-Za-z0-9._-]+', '-', label)}.rrd"


def _require_root(root: Optional[Path], env: str, what: str) -> Path:
    if root is None:
        raise fail(f"no {what} root: pass --root or set {env}")
    return root


def _execute(reader_factory: Callable, dataset: str, label: str, domain: str, metric_dataset: str, args: RunArgs) -> None:
    """Shared body of the run commands: output, models, reader, pipeline, final table."""
    # Before torch loads OpenMP: its threads then sleep at barriers instead of spinning, which on
    # a busy 2-core machine (or beside this app's reader and logger threads) made inference 2-3x
    # slower. The user's own setting wins.
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    # Before rerun loads: this app says itself, in one line, when a long run's .rrd has no footer
    # or could not be written; rerun's own lines would repeat that with a log prefix.
    os.environ.setdefault("RUST_LOG", RERUN_LOG)
    from chadet_core.inference.poses import load_shipped_pose_net
    from chadet_core.inference.predictor import load_depth_model, shipped_weights
    from chadet_viz.pipeline import LoadedModel, PipelineOptions, run_pipeline
    from chadet_viz.recording import Output, check_output

    streaming = args.spawn or args.serve or args.connect is not None
    output = Output(save=args.save or (None if streaming else default_recording(dataset, label)), overwrite=args.overwrite,
                    spawn=args.spawn, serve=args.serve, connect=args.connect, footer=args.rrd_footer)
    check_output(output)  # before the slow parts: an existing file should fail at once
    options = PipelineOptions(frames=args.frames, max_points=args.max_points,
                              stages=parse_selection(args.stages, "--stages"), heads=parse_selection(args.heads, "--heads"),
                              knockouts=args.knockouts, query_pixels=parse_pixels(args.query_pixel), device=args.device,
                              ply_dir=args.ply_dir, strict=args.strict, map=args.map, map_points=args.map_points)
    reader = reader_factory()
    models = []
    for spec in [args.ckpt] + ([args.compare] if args.compare else []):
        model, name = load_depth_model(spec, domain, metric_dataset)
        models.append(LoadedModel(model, name, spec or str(shipped_weights(domain))))
    console = Console(stderr=True)
    summary = run_pipeline(reader, models, metric_dataset, domain, output, options,
                           pose_net=load_shipped_pose_net(domain), console=console)

    try:
        _print_summary(summary, dataset, label, output)
        if summary.stopped_at_bad_frame:
            position, reason = summary.bad_frames[0]
            raise fail(f"--strict: stopped at frame {position} ({reason}); the {summary.frames} frames before it "
                       f"are in the recording")
        if output.serve and not summary.interrupted:
            console.print("serving the recording; press Ctrl-C to stop the web viewer")
            summary.recording.serve_until_interrupted()
    finally:
        summary.recording.close_web_viewer()


def _print_summary(summary: "RunSummary", dataset: str, label: str, output: "Output") -> None:
    """The final table of mean metrics, and where the recording went."""
    title = (f"{dataset} {label}: {summary.frames} frames{' (interrupted)' if summary.interrupted else ''}, "
             f"{summary.frames / summary.wall_s:.2f} frames/s")
    out = Console()
    if summary.means:
        table = Table(title=title)
        for column in ("model", "MAE mm", "RMSE mm", "iMAE 1/km", "iRMSE 1/km"):
            table.add_column(column, justify="right")
        for name, means in summary.means.items():
            table.add_row(name, *(f"{means[m]:.1f}" for m in ("MAE", "RMSE", "iMAE", "iRMSE")))
        out.print(table)
    else:
        out.print(f"{title} (no ground truth: no metrics)")
    for name, skipped in summary.skipped.items():
        out.print(f"{name}: {len(skipped)} frames without ground truth in range were not evaluated")
    if summary.bad_frames and not summary.stopped_at_bad_frame:
        listed = ", ".join(str(position) for position, _ in summary.bad_frames[:20])
        more = f" and {len(summary.bad_frames) - 20} more" if len(summary.bad_frames) > 20 else ""
        out.print(f"[yellow]skipped {len(summary.bad_frames)} frames that could not be read: {listed}{more}[/]")
    if summary.review is not None and summary.review.frames:
        from rich.markdown import Markdown

        from chadet_viz.review import summary_markdown

        out.print(Markdown(summary_markdown(summary.review)))
    if summary.timings.knockouts and summary.frames:
        out.print(f"knock-outs and chain cut: {1000 * summary.timings.knockouts / summary.frames:.0f} ms a frame "
                  f"of model time", soft_wrap=True)
    out.print(f"recording: {output.describe()}", soft_wrap=True)


@user_errors
def kitti(
    seq: Optional[str] = typer.Option(None, "--seq", help="Drive: number (0005) or full name "
                                      "(2011_09_26_drive_0005_sync). Default: every drive under --root, each "
                                      "into its own recording."),
    root: Optional[Path] = typer.Option(None, "--root", envvar="CHADET_KITTI_ROOT",
                                        help="Where KITTI (raw drives + depth completion) was unpacked."),
    camera: str = typer.Option("image_02", "--camera", help="image_02 (left) or image_03 (right)."),
    crop: str = typer.Option("352x1216", "--crop", help="Bottom-centre HEIGHTxWIDTH crop (KITTI's usual), or 'none' "
                                                        "for the full frames."),
    frames: Frames = None, ckpt: Ckpt = None, compare: Compare = None, save: Save = None, overwrite: Overwrite = False,
    rrd_footer: RrdFooter = None, spawn: Spawn = False, serve: Serve = False, connect: Connect = None,
    max_points: MaxPoints = 40_000, stages: Stages = "all", heads: Heads = "all", knockouts: Knockouts = False,
    query_pixel: QueryPixel = "auto", ply_dir: PlyDir = None, device: Device = "cpu", strict: Strict = False,
    map: Map = None, map_points: MapPoints = 4000,
) -> None:
    """Stream a KITTI depth-completion drive (or every drive under --root) through CHADET into Rerun."""
    from chadet_core.data.open import open_reader, sequences_of
    from chadet_viz.commands.common import parse_hw

    root = _require_root(root, "CHADET_KITTI_ROOT", "KITTI")
    window = None if crop.strip().lower() == "none" else parse_hw(crop, "--crop")
    args = RunArgs.collect(locals())
    drives = [seq] if seq is not None else sequences_of("kitti", root, camera)
    if len(drives) > 1:
        single = [name for name, given in (("--save", save is not None), ("--serve", serve), ("--ply-dir", ply_dir is not None))
                  if given]
        if single:
            raise fail(f"{len(drives)} drives under {root}, and {single[0]} is for one: give --seq, or leave "
                       f"{single[0]} out (each drive is then written to recordings/kitti_<drive>.rrd)")
        taken = [path for path in (default_recording("kitti", drive) for drive in drives) if path.exists()]
        if taken and not overwrite:
            raise fail(f"{taken[0]} already exists (pass --overwrite to replace it)")
    for drive in drives:
        _execute(lambda drive=drive: open_reader("kitti", root, drive, camera=camera, crop=window), "kitti", drive,
                 "street", "kitti", args)


@user_errors
def void(
    seq: Optional[str] = typer.Option(None, "--seq", help="Sequence folder name (default: the test split)."),
    root: Optional[Path] = typer.Option(None, "--root", envvar="CHADET_VOID_ROOT", help="void_release or a folder above it."),
    density: int = typer.Option(1500, "--density", help="Sparse points per frame: 150, 500 or 1500."),
    frames: Frames = None, ckpt: Ckpt = None, compare: Compare = None, save: Save = None, overwrite: Overwrite = False,
    rrd_footer: RrdFooter = None, spawn: Spawn = False, serve: Serve = False, connect: Connect = None,
    max_points: MaxPoints = 40_000, stages: Stages = "all", heads: Heads = "all", knockouts: Knockouts = False,
    query_pixel: QueryPixel = "auto", ply_dir: PlyDir = None, device: Device = "cpu", strict: Strict = False,
    map: Map = None, map_points: MapPoints = 4000,
) -> None:
    """Stream a VOID sequence (or its test split) through CHADET into Rerun."""
    from chadet_core.data.open import open_reader

    root = _require_root(root, "CHADET_VOID_ROOT", "VOID")
    _execute(lambda: open_reader("void", root, seq, density=density), "void", seq or "test", "room", "void",
             RunArgs.collect(locals()))


@user_errors
def nyuv2(
    root: Optional[Path] = typer.Option(None, "--root", envvar="CHADET_NYUV2_ROOT",
                                        help="nyu_depth_v2_labeled.mat or a folder of .h5 frames."),
    seq: Optional[str] = typer.Option(None, "--seq", help="For the .mat: split test / train / all (default test); "
                                                          "for a folder: a sub-folder."),
    frames: Frames = None, ckpt: Ckpt = None, compare: Compare = None, save: Save = None, overwrite: Overwrite = False,
    rrd_footer: RrdFooter = None, spawn: Spawn = False, serve: Serve = False, connect: Connect = None,
    max_points: MaxPoints = 40_000, stages: Stages = "all", heads: Heads = "all", knockouts: Knockouts = False,
    query_pixel: QueryPixel = "auto", ply_dir: PlyDir = None, device: Device = "cpu", strict: Strict = False,
    map: Map = None, map_points: MapPoints = 4000,
) -> None:
    """Stream NYU Depth v2 frames through CHADET into Rerun."""
    from chadet_core.data.open import open_reader

    root = _require_root(root, "CHADET_NYUV2_ROOT", "NYUv2")
    _execute(lambda: open_reader("nyuv2", root, seq), "nyuv2", seq or "test", "room",
             "nyuv2", RunArgs.collect(locals()))


@user_errors
def folder(
    path: Path = typer.Argument(..., help="Folder with image/, sparse_depth/, optional ground_truth/ and K.txt."),
    domain: World = typer.Option(World.street, "--domain", help="street (outdoor LiDAR: KITTI weights and "
                                                                 "ranges) or room (indoor: VOID's)."),
    frames: Frames = None, ckpt: Ckpt = None, compare: Compare = None, save: Save = None, overwrite: Overwrite = False,
    rrd_footer: RrdFooter = None, spawn: Spawn = False, serve: Serve = False, connect: Connect = None,
    max_points: MaxPoints = 40_000, stages: Stages = "all", heads: Heads = "all", knockouts: Knockouts = False,
    query_pixel: QueryPixel = "auto", ply_dir: PlyDir = None, device: Device = "cpu", strict: Strict = False,
    map: Map = None, map_points: MapPoints = 4000,
) -> None:
    """Stream your own frames (see `chadet_core/data/folder.py` for the layout) into Rerun."""
    from chadet_core.data.open import open_reader

    metric_dataset = "kitti" if domain is World.street else "void"
    _execute(lambda: open_reader("folder", path), "folder", path.name, domain.value, metric_dataset,
             RunArgs.collect(locals()))


@user_errors
def demo(
    seed: int = typer.Option(DEMO_SEED, "--seed", help="Synthetic street world (held-out seeds are >= 1000000)."),
    size: str = typer.Option("352x1216", "--size", help="Rendered HEIGHTxWIDTH."),
    frames: Frames = None, ckpt: Ckpt = None, compare: Compare = None, save: Save = None, overwrite: Overwrite = False,
    rrd_footer: RrdFooter = None, spawn: Spawn = False, serve: Serve = False, connect: Connect = None,
    max_points: MaxPoints = 40_000, stages: Stages = "all", heads: Heads = "all", knockouts: Knockouts = False,
    query_pixel: QueryPixel = "auto", ply_dir: PlyDir = None, device: Device = "cpu", strict: Strict = False,
    map: Map = None, map_points: MapPoints = 4000,
) -> None:
    """The synthetic street world (rendered in memory) through the shipped street weights: no data needed."""
    from chadet_viz.commands.common import parse_hw
    from chadet_viz.world_reader import WorldReader

    height, width = parse_hw(size, "--size")
    _execute(lambda: WorldReader("street", seed, DEMO_FRAMES, height, width), "synthetic-street", f"seed{seed}",
             "street", "synthetic-street", RunArgs.collect(locals()))

