"""What the held-out benchmarks share: their command-line options and their frames."""
from __future__ import annotations

import argparse

import torch

from chadet_core.data.synthetic import SyntheticWorld


def held_out_parser(doc: str, worlds: list[str]) -> argparse.ArgumentParser:
    """A parser with --world, --ckpt (repeatable), --seeds, --frames and --threads."""
    parser = argparse.ArgumentParser(description=doc.splitlines()[0])
    parser.add_argument("--world", default="street", choices=worlds)
    parser.add_argument("--ckpt", action="append", help="weights or baseline name (repeatable)")
    parser.add_argument("--seeds", type=int, default=2, help="held-out seeds from 1,000,000")
    parser.add_argument("--frames", type=int, default=4, help="frames per seed")
    parser.add_argument("--threads", type=int, default=1)
    return parser


def parse_held_out(parser: argparse.ArgumentParser) -> argparse.Namespace:
    """Parse, check the counts and set torch's threads."""
    args = parser.parse_args()
    if min(args.seeds, args.frames, args.threads) < 1:
        parser.error("--seeds, --frames and --threads must be >= 1")
    torch.set_num_threads(args.threads)
    return args


def held_out_frames(world: str, seeds: int, frames: int, height: int, width: int) -> list:
    """`frames` whole frames of each of the first `seeds` held-out worlds, rendered at the size."""
    return [f for s in range(1_000_000, 1_000_000 + seeds)
            for f in SyntheticWorld(world, s, height, width).render_sequence(frames)]
