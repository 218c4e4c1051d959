"""Soak run: 1000 frames through `chadet-viz kitti` with default options and the map on, memory
and open files sampled every 50 frames.

    .venv/bin/python benchmarks/soak.py [--frames 1000] [--every 50] [--unique 200] [--rrd-footer]

Writes a KITTI-layout drive of a held-out synthetic street world (`--unique` rendered frames,
repeated in order to reach `--frames`: the files are all distinct, only the pictures repeat)
into benchmarks/.cache/ (with OXTS packets from the world's poses, so the cameras move and the
map grows; the poses cycle with the pictures), runs the real command line on it in a subprocess
with `--map`, and reads the app's
own per-frame diagnostics (`diagnostics/rss_mb`, `diagnostics/open_files`,
`diagnostics/frame_ms`) back from the recording. Prints the curve and the growth after warm-up
(least-squares slope over the frames past the first sample) and writes
benchmarks/results/soak.json. The recording (1.6-2.7 MB a frame) goes to a temporary folder and is
deleted afterwards. By default the app writes runs this long without the .rrd footer, whose
in-memory chunk manifest grows with every frame; `--rrd-footer` measures the run with it.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from chadet_core.atomic import atomic_write
from chadet_viz.diagnostics import read_diagnostics

HERE = Path(__file__).parent
RESULTS = HERE / "results" / "soak.json"
SEED = 1_000_005      # a held-out street world
DRIVE = "0005"


def soak_drive(n_frames: int, unique: int) -> Path:
    """A drive whose depth frames are `n_frames` files cycling over `unique` rendered frames."""
    from chadet_core.data.kitti import write_kitti_drive
    from chadet_core.data.synthetic import SyntheticWorld

    root = HERE / ".cache" / f"soak_{n_frames}_{unique}"
    if not (root / "2011_09_26" / f"2011_09_26_drive_{DRIVE}_sync" / "oxts").is_dir():
        rendered = SyntheticWorld("street", SEED).render_sequence(unique)
        # KITTI keeps no depth for the first and last frame ids (first_depth_id = 1).
        frames = [rendered[i % unique] for i in range(n_frames + 2)]
        write_kitti_drive(root, frames, drive=DRIVE, first_depth_id=1, overwrite=True)
    return root


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=1000)
    parser.add_argument("--every", type=int, default=50, help="report every this many frames")
    parser.add_argument("--unique", type=int, default=200, help="distinct rendered frames in the drive")
    parser.add_argument("--rrd-footer", action="store_true", help="make the app write the .rrd footer")
    args = parser.parse_args()
    if min(args.frames, args.every, args.unique) < 1 or args.frames <= args.every:
        parser.error("--frames, --every and --unique must be positive, and --frames larger than --every "
                     "(the trend is fitted after the first sample)")

    started = time.perf_counter()
    root = soak_drive(args.frames, min(args.unique, args.frames))
    print(f"drive ready in {time.perf_counter() - started:.0f} s: {root}", flush=True)
    app = Path(sys.executable).with_name("chadet-viz")
    with tempfile.TemporaryDirectory(prefix="chadet-soak-") as tmp:
        recording = Path(tmp) / "soak.rrd"
        command = [str(app), "kitti", "--seq", DRIVE, "--root", str(root), "--save", str(recording), "--map"]
        command += ["--rrd-footer"] if args.rrd_footer else []
        print("running:", " ".join(command), flush=True)
        tick = time.perf_counter()
        subprocess.run(command, check=True)
        wall = time.perf_counter() - tick
        size_mb = recording.stat().st_size / 1e6
        series = read_diagnostics(recording)   # the app's own per-frame samples

    rss, files, frame_ms = series["rss_mb"], series["open_files"], series["frame_ms"]
    frames = sorted(rss)
    if len(frames) != args.frames:
        raise SystemExit(f"expected {args.frames} frames of diagnostics, got {len(frames)}")
    samples = [f for f in frames if f % args.every == 0] + ([frames[-1]] if frames[-1] % args.every else [])
    print(f"\n{'frame':>6} {'RSS MB':>8} {'open files':>11} {'ms/frame':>9}")
    for f in samples:
        print(f"{f:>6} {rss[f]:>8.1f} {int(files[f]):>11} {frame_ms[f]:>9.0f}")
    settled = [f for f in frames if f >= samples[1]]          # after the first sample: warm-up done
    slope = float(np.polyfit(settled, [rss[f] for f in settled], 1)[0]) * 100
    report = {
        "frames": args.frames, "unique_frames": min(args.unique, args.frames), "rrd_footer_forced": args.rrd_footer,
        "map": True,
        "wall_s": wall,
        "frames_per_s": args.frames / wall, "recording_mb": size_mb,
        "rss_mb": {f: rss[f] for f in samples}, "open_files": {f: int(files[f]) for f in samples},
        "rss_growth_mb_per_100_frames": slope,
        "rss_range_after_warmup_mb": [min(rss[f] for f in settled), max(rss[f] for f in settled)],
        "open_files_range": [int(min(files.values())), int(max(files.values()))],
    }
    print(f"\n{args.frames} frames in {wall:.0f} s ({report['frames_per_s']:.2f} frames/s), recording {size_mb:.0f} MB")
    print(f"RSS after warm-up: {report['rss_range_after_warmup_mb'][0]:.1f}-{report['rss_range_after_warmup_mb'][1]:.1f} MB, "
          f"trend {slope:+.2f} MB per 100 frames; open files {report['open_files_range'][0]}-{report['open_files_range'][1]}")
    text = json.dumps(report, indent=2)
    atomic_write(RESULTS, lambda tmp: Path(tmp).write_text(text), overwrite=True)
    print(f"results written to {RESULTS}")


if __name__ == "__main__":
    main()
