"""Does a network carry over to other image sizes? Held-out synthetic worlds rendered whole at
several resolutions (the same scenes, a camera with fewer or more pixels: K scales with them),
each model evaluated at each size.

    python benchmarks/resolutions.py [--world street] [--ckpt W --ckpt pullpush ...]
        [--sizes 128x416,192x640,375x1242] [--seeds 2] [--frames 4]

Prints MAE / RMSE (mm) per model and size, and each model's RMSE relative to the first
baseline named (default: the shipped weights against pullpush).
"""
from __future__ import annotations

import argparse

import torch

from chadet_core.data.synthetic import SyntheticWorld
from chadet_core.evaluation.evaluate import evaluate
from chadet_core.inference.predictor import load_depth_model
from chadet_viz.commands.common import parse_hw

SIZES = {"street": "128x416,192x640,375x1242", "room": "120x160,240x320,480x640"}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--world", default="street", choices=sorted(SIZES))
    parser.add_argument("--ckpt", action="append", help="weights or baseline name (repeatable)")
    parser.add_argument("--sizes", help="HEIGHTxWIDTH list, comma-separated (default: a third, half and full)")
    parser.add_argument("--seeds", type=int, default=2, help="held-out seeds from 1,000,000")
    parser.add_argument("--frames", type=int, default=4, help="frames per seed")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    if min(args.seeds, args.frames, args.threads) < 1:
        parser.error("--seeds, --frames and --threads must be >= 1")
    torch.set_num_threads(args.threads)
    dataset = f"synthetic-{args.world}"
    sizes = [parse_hw(text, "--sizes") for text in (args.sizes or SIZES[args.world]).split(",")]
    models = [load_depth_model(spec, args.world, dataset) for spec in args.ckpt or [None, "pullpush"]]
    reference = next((name for _, name in models if "chadet" not in name), None)
    print(f"{dataset}: {args.seeds} held-out worlds x {args.frames} whole frames per size; MAE / RMSE mm")
    for h, w in sizes:
        frames = [f for s in range(1_000_000, 1_000_000 + args.seeds)
                  for f in SyntheticWorld(args.world, s, h, w).render_sequence(args.frames)]
        results = {name: evaluate(model, name, frames, dataset).metrics for model, name in models}
        for name, metrics in results.items():
            versus = "" if reference is None or name == reference else \
                f"  ({100 * (metrics['RMSE'] / results[reference]['RMSE'] - 1):+.1f} % RMSE vs {reference})"
            print(f"{h:4d}x{w:<4d}  {name:36s} {metrics['MAE']:8.1f} / {metrics['RMSE']:8.1f}{versus}")


if __name__ == "__main__":
    main()
