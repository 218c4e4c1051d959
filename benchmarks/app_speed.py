"""Speed and size of the whole app pipeline (read, infer, log) at KITTI's 1216x352, default options.

    .venv/bin/python benchmarks/app_speed.py [--frames 20] [--ckpt PATH] [--knockouts]

Reads a KITTI-layout drive of the synthetic street (rendered once, at KITTI's raw 1242x375, into
benchmarks/.cache/), runs `chadet-viz kitti`'s pipeline into a temporary .rrd, and prints frames
per second (over the run, and steady-state from the recording's own per-frame times), MB per
frame and where the time goes; results also go to
benchmarks/results/app_speed.json. Without --ckpt it uses the shipped street weights, or a
randomly initialised CHADET of the same architecture when they are not shipped yet.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).parent
CACHE = HERE / ".cache" / "kitti_synthetic"
RESULTS = HERE / "results" / "app_speed.json"
SEED = 1_000_003  # a held-out street world
DRIVE = "0001"


def kitti_drive(n_frames: int) -> Path:
    """A synthetic street drive with `n_frames` depth frames (plus the raw neighbours KITTI has)."""
    from chadet_core.data.kitti import write_kitti_drive
    from chadet_core.data.synthetic import SyntheticWorld

    root = CACHE / f"{n_frames}"
    if not (root / "data_depth_velodyne").is_dir():
        frames = SyntheticWorld("street", SEED).render_sequence(n_frames + 2)
        write_kitti_drive(root, frames, drive=DRIVE, first_depth_id=1, overwrite=True)
    return root


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=20, help="frames to run")
    parser.add_argument("--ckpt", default=None, help="weights or baseline (default: shipped street weights)")
    parser.add_argument("--knockouts", action="store_true", help="as the app's --knockouts (one forward per head)")
    args = parser.parse_args()
    # As the run commands do, and before torch loads OpenMP (see chadet_viz/commands/run.py).
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    import torch
    from rich.console import Console

    from chadet_core.allocator import keep_freed_memory

    keep_freed_memory()         # as `chadet-viz` starts (chadet_viz.cli.entry)

    from chadet_core.data.open import open_reader
    from chadet_core.inference.predictor import load_depth_model, shipped_weights
    from chadet_core.model import Chadet, ChadetConfig
    from chadet_viz.diagnostics import read_diagnostics
    from chadet_viz.pipeline import LoadedModel, PipelineOptions, run_pipeline
    from chadet_viz.recording import Output

    console = Console()

    reader = open_reader("kitti", kitti_drive(args.frames), DRIVE)
    if args.ckpt is None and not shipped_weights("street").is_file():
        torch.manual_seed(0)
        model, name, source = Chadet(ChadetConfig.for_domain("outdoor")), "chadet (random init)", "random init"
    else:
        model, name = load_depth_model(args.ckpt, "street", "kitti")
        source = args.ckpt or str(shipped_weights("street"))
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.rrd"
        started = time.perf_counter()
        summary = run_pipeline(reader, [LoadedModel(model, name, source)], "kitti", "street", Output(save=path),
                               PipelineOptions(knockouts=args.knockouts), console=Console(stderr=True, quiet=True))
        wall = time.perf_counter() - started
        size_mb = path.stat().st_size / 1e6
        frame_ms = read_diagnostics(path)["frame_ms"]

    # The first frames pay for one-off set-up (oneDNN kernels, caches); a long run does not.
    steady_ms = statistics.median(ms for frame, ms in frame_ms.items() if frame >= 2)

    n = summary.frames
    per_frame_ms = {part: 1000 * seconds / n for part, seconds in summary.timings.as_dict().items()}
    result = {
        "model": name, "frames": n, "size": "1216x352", "threads": torch.get_num_threads(), "knockouts": args.knockouts,
        "frames_per_s": n / wall, "mb_per_frame": size_mb / n, "ms_per_frame": per_frame_ms,
        "wall_ms_per_frame": 1000 * wall / n, "steady_ms_per_frame": steady_ms, "steady_frames_per_s": 1000 / steady_ms,
    }
    console.print(f"[bold]{name}[/], {n} frames of 1216x352, {torch.get_num_threads()} torch threads")
    console.print(f"  {result['frames_per_s']:.2f} frames/s over the run, {result['steady_frames_per_s']:.2f} "
                  f"frames/s from the third frame on (median), {result['mb_per_frame']:.2f} MB per frame")
    console.print(f"  {result['wall_ms_per_frame']:.0f} ms/frame in all; time per part (reading runs beside "
                  "inference; points run beside the image encodings, inside log):")
    for part, ms in per_frame_ms.items():
        console.print(f"  {part:>7}: {ms:6.1f} ms/frame")
    out = RESULTS.with_name("app_speed_knockouts.json") if args.knockouts else RESULTS
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp_json = out.with_suffix(".json.tmp")
    tmp_json.write_text(json.dumps(result, indent=2))
    tmp_json.replace(out)
    console.print(f"results written to {out}")


if __name__ == "__main__":
    main()
