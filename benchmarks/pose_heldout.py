"""Pose networks against the synthetic worlds' known camera poses, on worlds no run trained on.

Scores the motion the app chains when data has no poses (`chadet_core.evaluation.poses`): per
consecutive pair, translation error (m) and rotation error (degrees), per world, then the mean
over worlds with a 95 % bootstrap interval over worlds. Beside each pose network, the ablation of
what it learned: a still camera (identity motion), which is what the app falls back to without one.

    python benchmarks/pose_heldout.py --world street --seeds 1700000:1700032 --frames 8 \
        --out benchmarks/results/poses_test_street.json
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

from chadet_core.atomic import atomic_write
from chadet_core.data.sources import synthetic_frames
from chadet_core.evaluation.intervals import world_intervals, world_of
from chadet_core.evaluation.poses import POSE_METRICS, score_motion
from chadet_core.inference.poses import frame_motion, shipped_pose_weights
from chadet_core.inference.weights import load_pose_weights

MODELS_STILL = "still camera (identity)"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--world", choices=["street", "room"], default="street")
    parser.add_argument("--pose", action="append", type=Path,
                        help="pose network file (repeatable); default: the shipped one for --world")
    parser.add_argument("--seeds", default="1700000:1700032", help="worlds A:B (validation 1600000:1600008, "
                        "test 1700000:1700032, as the model card)")
    parser.add_argument("--frames", type=int, default=8, help="consecutive frames per world")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", type=Path, help="write the results here (JSON)")
    args = parser.parse_args()
    if args.frames < 2:
        parser.error("--frames must be >= 2 (one pair)")
    torch.set_num_threads(args.threads)
    low, high = (int(v) for v in args.seeds.split(":"))
    paths = args.pose or [shipped_pose_weights(args.world)]
    networks = {str(p): load_pose_weights(p).eval() for p in paths}

    started = time.perf_counter()
    rows: dict[str, list[dict]] = {name: [] for name in [*networks, MODELS_STILL]}
    worlds: dict[str, str] = {}
    for seed in range(low, high):
        sequence = synthetic_frames(f"synthetic-{args.world}", [seed], args.frames, with_neighbours=False)
        worlds.update({str(f.id): world_of(f.id) for f in sequence})
        for name, net in networks.items():
            rows[name] += score_motion(sequence, lambda frame, previous: frame_motion(net, frame, previous))
        rows[MODELS_STILL] += score_motion(sequence, lambda frame, previous: np.eye(4))
    results = {name: world_intervals(per_pair, worlds, POSE_METRICS) for name, per_pair in rows.items()}

    print(f"{args.world}: {high - low} worlds x {args.frames - 1} pairs, {time.perf_counter() - started:.0f} s")
    print(f"{'model':40s} {'translation m':>24s} {'rotation deg':>24s}")
    for name, result in results.items():
        cells = [f"{m['mean']:.3f} [{m['low']:.3f}, {m['high']:.3f}]"
                 for m in (result["metrics"][k] for k in ("translation_m", "rotation_deg"))]
        print(f"{Path(name).name:40s} {cells[0]:>24s} {cells[1]:>24s}")
    true = results[MODELS_STILL]["metrics"]
    print(f"true motion per pair: {true['motion_m']['mean']:.3f} m, {true['turn_deg']['mean']:.3f} deg (mean over worlds)")
    if args.out is not None:
        report = {"command": " ".join(["python", *sys.argv]), "world": args.world, "seeds": args.seeds,
                  "frames_per_world": args.frames,
                  "models": {name: {"summary": {k: {s: v for s, v in m.items() if s != "per_world"}
                                                for k, m in result["metrics"].items()},
                                    "per_pair": rows[name]} for name, result in results.items()}}
        text = json.dumps(report, indent=1)
        atomic_write(args.out, lambda tmp: Path(tmp).write_text(text), overwrite=True)
        print(f"written to {args.out}")


if __name__ == "__main__":
    main()
