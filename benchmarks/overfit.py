"""Can the network memorise one frame? Supervised L1 on exact depth, Adam 1e-3, 300 steps, on one
synthetic room frame (96x128) and one street frame (96x320), for each registered network (`chadet`,
the shipped one, and `chadet-paper`). A healthy network of CHADET's size gets the room frame under 15 mm.

    python benchmarks/overfit.py [--steps 300] [--lr 1e-3] [--threads 1] [--out F.json]

Prints RMSE (mm) before and after, and the wall time, per (world, network).
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch

from chadet_core.data.synthetic import SyntheticWorld
from chadet_core.inference.predictor import frame_tensors
from chadet_core.model import NETWORKS, Chadet, ChadetConfig

CASES = {"room": ("indoor", (96, 128), 1), "street": ("outdoor", (96, 320), 3)}


def rmse_mm(depth: torch.Tensor, gt: torch.Tensor) -> float:
    valid = gt > 0
    return 1000.0 * float((depth - gt)[valid].square().mean().sqrt())


def overfit(config: ChadetConfig, frame, steps: int, lr: float, seed: int = 0) -> dict:
    """Train `config`'s network on one frame; RMSE in eval mode before and after."""
    torch.manual_seed(seed)
    net = Chadet(config)
    image, sparse, K = frame_tensors(frame)
    gt = torch.from_numpy(frame.gt_depth)[None, None].contiguous(memory_format=torch.channels_last)
    valid = gt > 0
    optimizer = torch.optim.Adam(net.parameters(), lr=lr)
    with torch.no_grad():
        before = rmse_mm(net.eval()(image, sparse, K), gt)
    net.train()
    started = time.perf_counter()
    for _ in range(steps):
        loss = (net(image, sparse, K) - gt)[valid].abs().mean()
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
    wall = time.perf_counter() - started
    with torch.no_grad():
        after = rmse_mm(net.eval()(image, sparse, K), gt)
    return {"rmse_before_mm": before, "rmse_after_mm": after, "train_loss_m": float(loss.detach()), "wall_s": wall}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--lr", type=float, default=1e-3)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--worlds", default="room,street")
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    if args.steps < 1 or args.threads < 1:
        parser.error("--steps and --threads must be >= 1")
    torch.set_num_threads(args.threads)
    results = []
    for world in args.worlds.split(","):
        if world not in CASES:
            parser.error(f"unknown world {world!r}; known: {', '.join(CASES)}")
        domain, (h, w), index = CASES[world]
        frame = SyntheticWorld(world, 7, h, w).render_sequence(index + 1)[index]
        for name, build in NETWORKS.items():
            config = build(domain)
            r = {"world": world, "network": name, "size": f"{h}x{w}", **overfit(config, frame, args.steps, args.lr)}
            results.append(r)
            print(f"{world:6s} {name:12s} {h}x{w}: RMSE {r['rmse_before_mm']:8.1f} -> {r['rmse_after_mm']:7.1f} mm "
                  f"in {r['wall_s']:.0f} s ({args.steps} steps)", flush=True)
    if args.out:
        args.out.write_text(json.dumps({"steps": args.steps, "lr": args.lr, "threads": args.threads,
                                        "torch": torch.__version__, "results": results}, indent=2))


if __name__ == "__main__":
    main()
