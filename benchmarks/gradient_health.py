"""Gradient RMS per module group after one backward of the sparse-depth L1 (final depth and every
stage), for each registered network (`chadet`, the shipped one, and `chadet-paper`) in both domains,
or for a weights file.

    python benchmarks/gradient_health.py [--size 320x96] [--weights W.safetensors] [--out F.json]

A group below `chadet_core.training.health.STARVED_BELOW` is marked STARVED: Adam barely moves it.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from chadet_core.model import NETWORKS, Chadet
from chadet_core.model.inputs import synthetic_inputs
from chadet_core.training.health import format_report, sparse_l1_gradient_rms
from chadet_viz.commands.common import parse_wh


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", default="320x96", help="WIDTHxHEIGHT of the random KITTI-like batch of 2")
    parser.add_argument("--weights", type=Path, help="a .safetensors file instead of the freshly built networks")
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    try:
        width, height = parse_wh(args.size, "--size")
    except ValueError as exc:
        parser.error(str(exc))
    torch.manual_seed(0)
    if args.weights:
        from chadet_core.inference.weights import load_weights

        networks = {args.weights.name: load_weights(args.weights)}
    else:
        networks = {f"{name} {domain}": Chadet(build(domain))
                    for name, build in NETWORKS.items() for domain in ("outdoor", "indoor")}
    inputs = synthetic_inputs(2, height, width, seed=1)
    reports = {}
    for name, net in networks.items():
        reports[name] = sparse_l1_gradient_rms(net, *inputs)
        print(f"== {name} ({width}x{height})\n{format_report(reports[name])}\n")
    if args.out:
        args.out.write_text(json.dumps({"size": [width, height], "torch": torch.__version__, "reports": reports}, indent=2))


if __name__ == "__main__":
    main()
