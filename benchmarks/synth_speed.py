"""Frames per second the synthetic worlds generate (render + sensors), single process.

    .venv/bin/python benchmarks/synth_speed.py [--frames 20] [--seed 0]

Scene building and the one-off imports are timed separately ("setup"); frames/s counts
complete `Frame`s (RGB, exact depth, pose, LiDAR / VO sparse depth). Wall-clock numbers are only
comparable on an otherwise idle machine (the load average is printed); "cpu ms" (CPU time of all
threads per frame) is what a frame costs whatever else runs.
"""
from __future__ import annotations

import argparse
import os
import time

from chadet_core.data.synthetic import SyntheticWorld

CASES = [
    ("street", 375, 1242, "KITTI raw size (what `synth` writes)"),
    ("street", 352, 1216, "KITTI crop size"),
    ("street", 176, 608, "half of the crop (training)"),
    ("room", 480, 640, "VOID / NYU size"),
    ("room", 240, 320, "half size (training)"),
]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=20, help="frames timed per case")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    print(f"cpus: {os.cpu_count()}  load average: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print(f"{'world':7s} {'size':>9s} {'setup s':>8s} {'ms/frame':>9s} {'cpu ms':>7s} {'frames/s':>9s}  note")
    for kind, height, width, note in CASES:
        start = time.perf_counter()
        world = SyntheticWorld(kind, args.seed, height=height, width=width)
        world.frame(0)  # builds the scene (and imports open3d the first time)
        setup = time.perf_counter() - start
        start, cpu = time.perf_counter(), time.process_time()
        for _ in world.frames(args.frames, start=1):
            pass
        per_frame = (time.perf_counter() - start) / args.frames
        cpu_ms = (time.process_time() - cpu) / args.frames * 1000
        print(f"{kind:7s} {width:4d}x{height:<4d} {setup:8.2f} {per_frame * 1000:9.1f} {cpu_ms:7.1f} "
              f"{1 / per_frame:9.1f}  {note}")


if __name__ == "__main__":
    main()
