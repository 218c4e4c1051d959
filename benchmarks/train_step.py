"""Seconds per training step on the synthetic street (median of steps 3..N), one config per run.

    python benchmarks/train_step.py [--supervision holdout] [--precision fp32] [--known-poses]
        [--crop 224x768] [--batch 4] [--steps 10] [--threads 1]

Run two of these side by side (one thread each), or against a checkout of another version, to
compare: this 2-core VM's speed drifts over a session.
"""
from __future__ import annotations

import argparse
import statistics
import tempfile
import time

import torch

from chadet_core.data.sources import synthetic_frames
from chadet_core.training.train import SUPERVISION, TrainConfig, Trainer
from chadet_viz.commands.common import parse_hw


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--supervision", default="holdout", choices=SUPERVISION)
    parser.add_argument("--precision", default="fp32", choices=("fp32", "bf16"))
    parser.add_argument("--known-poses", action="store_true", help="use the world's poses instead of the pose network")
    parser.add_argument("--crop", default="224x768", help="HEIGHTxWIDTH")
    parser.add_argument("--batch", type=int, default=4)
    parser.add_argument("--steps", type=int, default=10)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    if args.steps < 3 or args.batch < 1 or args.threads < 1:
        parser.error("need --steps >= 3, --batch >= 1, --threads >= 1")
    try:
        crop = parse_hw(args.crop, "--crop")
    except ValueError as exc:
        parser.error(str(exc))
    torch.set_num_threads(args.threads)
    frames = synthetic_frames("synthetic-street", [0, 1], 4, with_neighbours=args.supervision != "gt")
    config = TrainConfig(dataset="synthetic-street", domain="outdoor", steps=10**6, batch_size=args.batch, crop=crop,
                         supervision=args.supervision, precision=args.precision, known_poses=args.known_poses,
                         checkpoint_every=10**6)
    with tempfile.TemporaryDirectory() as out:
        trainer = Trainer(config, frames, out)
        times = []
        for _ in range(args.steps):
            started = time.perf_counter()
            trainer.train_step()
            times.append(time.perf_counter() - started)
    step = statistics.median(times[2:])
    print(f"{args.supervision} {args.precision} poses={'known' if args.known_poses else 'network'} crop {args.crop} "
          f"batch {args.batch}: {step:.2f} s a step, {args.batch / step:.2f} samples/s ({args.threads} thread(s))")


if __name__ == "__main__":
    main()
