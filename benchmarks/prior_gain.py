"""CHADET against a plain U-Net: how much each network improves on the same pull-push prior.

Both are fed that prior and correct it the same way (eq. 8's logits added to the prior's), train on
the same frames, batches, steps and supervised signal (L1 on exact depth, Adam 1e-3) and are scored
on held-out worlds.

Networks (`--networks`, comma-separated):
- `chadet`: the shipped network, `Chadet(ChadetConfig.for_domain(domain))` for the world's domain
  (1.08 M parameters);
- `unet`: a dense BatchNorm U-Net, 24 / 48 / 96 / 192 wide: about CHADET's parameters (1.09 M);
- `unet-same-time`: the same U-Net 18 / 36 / 72 / 144 wide (0.61 M), sized so that its 1216x352
  CPU forward takes about as long as CHADET's (`--speed` measures the ratio on a machine).

    python benchmarks/prior_gain.py [--world room|street] [--networks chadet,unet] [--steps 600] [--out F.json]
    python benchmarks/prior_gain.py --size 256x192 ...     # frames rendered larger (about the same point density)

The street comparison over seeds (one network and one seed per process; pool the runs with
`benchmarks/seed_summary.py`):

    python benchmarks/prior_gain.py --world street --networks chadet --worlds 192 --frames-per-world 2 \
        --held-out-worlds 4 --steps 1500 --recalibrate-batchnorm --seed S --threads 1 --out chadet_sS.json
    # the same with --networks unet and --networks unet-same-time, S = 0..3

Prints held-out RMSE / MAE (mm) of the prior and of each network, each network's gain over the
prior in percent, its RMSE on its own training frames, its parameters and its multiply-adds for one
352x1216 frame; held-out RMSE at object boundaries (within a pixel of a ground-truth depth jump of
more than 10 %) and elsewhere; and, per region, RMSE and share of the squared error: below / above
each frame's top sparse row, at boundaries or elsewhere, and at the input points more than 10 % off
the ground truth (`error_regions`).

- `--seed S`: initialisation and batch order (the frames stay the same).
- `--schedule cosine`: a 5 % linear warm-up, then a cosine decay to zero, for every network alike.
- `--recalibrate-batchnorm`: also scores each network with its BatchNorm statistics recomputed over
  the training frames after training (`recalibrate_batchnorm`, PreciseBN).
- `--eval-every N`: also scores the networks every N steps (`learning_curve` in the JSON; with
  `--recalibrate-batchnorm` on a recalibrated copy), without changing how they train.
- `--speed N`: trains nothing; times each network's 1216x352 CPU forward as the app runs it
  (`prepare_for_inference`: eval mode, BatchNorm folded, channels-last), N alternating rounds in one
  process, and prints the median and fastest milliseconds beside parameters and multiply-adds:

      python benchmarks/prior_gain.py --speed 8 --threads 2 --networks chadet,unet,unet-same-time
"""
from __future__ import annotations

import argparse
import copy
import json
import math
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from torch import nn

from chadet_core.atomic import atomic_write
from chadet_core.data.synthetic import SyntheticWorld
from chadet_core.errors import UserInputError
from chadet_core.evaluation.metrics import ERROR_REGIONS, error_regions
from chadet_core.model import Chadet, ChadetConfig
from chadet_core.model.chadet import quasi_dense_logits, sigmoid_to_depth
from chadet_core.model.sparse_to_dense import pull_push
from chadet_core.training.precise_bn import recalibrate_batchnorm
from chadet_viz.commands.common import parse_wh

SIZES = {"room": (96, 128), "street": (96, 320)}
#: `unet`'s widths, finest first: about CHADET's parameters (1.09 M).
UNET_WIDTHS = (24, 48, 96, 192)
#: `unet-same-time`'s widths: a 1216x352 CPU forward about as long as CHADET's (0.61 M parameters).
SAME_TIME_UNET_WIDTHS = (18, 36, 72, 144)


def conv_bn_relu(cin: int, cout: int) -> list[nn.Module]:
    return [nn.Conv2d(cin, cout, 3, padding=1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True)]


def double_conv(cin: int, cout: int) -> nn.Sequential:
    """Two 3x3 conv-BN-ReLU: one U-Net level."""
    return nn.Sequential(*conv_bn_relu(cin, cout), *conv_bn_relu(cout, cout))


class PriorUNet(nn.Module):
    """A plain U-Net (Ronneberger et al. 2015) with BatchNorm on [RGB, prior, sparse]; its output
    logits correct the prior as CHADET's heads do. Shapes: as `Chadet.forward`."""

    def __init__(self, config: ChadetConfig, widths: tuple[int, ...] = UNET_WIDTHS) -> None:
        super().__init__()
        self.config = config
        self.down = nn.ModuleList()
        previous = 5
        for width in widths:
            self.down.append(double_conv(previous, width))
            previous = width
        self.up = nn.ModuleList(nn.ConvTranspose2d(w, w // 2, 2, stride=2) for w in widths[:0:-1])
        self.merge = nn.ModuleList(double_conv(w, w // 2) for w in widths[:0:-1])
        self.head = nn.Conv2d(widths[0], 1, 1)
        nn.init.normal_(self.head.weight, std=1e-3)
        nn.init.zeros_(self.head.bias)

    def forward(self, image: torch.Tensor, sparse: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
        cfg = self.config
        prior = pull_push(sparse, cfg.pull_push_confidence, cfg.pull_push_planes)
        x = torch.cat([image * 2 - 1, prior / cfg.max_depth, sparse / cfg.max_depth], dim=1)
        skips = []
        for i, block in enumerate(self.down):
            x = block(x if i == 0 else nn.functional.max_pool2d(x, 2))
            skips.append(x)
        x = skips[-1]
        for up, merge, skip in zip(self.up, self.merge, reversed(skips[:-1])):
            x = merge(torch.cat([up(x), skip], dim=1))
        return sigmoid_to_depth(self.head(x) + quasi_dense_logits(prior, cfg.min_depth, cfg.max_depth),
                                cfg.min_depth, cfg.max_depth)


#: The networks `--networks` takes: name -> builder from the world's `ChadetConfig`.
NETWORKS: dict[str, Callable[[ChadetConfig], nn.Module]] = {
    "chadet": Chadet,
    "unet": PriorUNet,
    "unet-same-time": lambda config: PriorUNet(config, SAME_TIME_UNET_WIDTHS),
}


def tensors(frames) -> tuple[torch.Tensor, ...]:
    image = torch.from_numpy(np.stack([f.rgb for f in frames])).permute(0, 3, 1, 2).float() / 255
    sparse = torch.from_numpy(np.stack([f.sparse_depth for f in frames]))[:, None]
    K = torch.from_numpy(np.stack([f.K for f in frames])).float()
    gt = torch.from_numpy(np.stack([f.gt_depth for f in frames]))[:, None]
    return image, sparse, K, gt


def batches(data, batch: int):
    """The network inputs (image, sparse, K) of `data` in order, `batch` frames at a time."""
    image, sparse, K, _ = data
    return ((image[i:i + batch], sparse[i:i + batch], K[i:i + batch]) for i in range(0, len(image), batch))


def metrics_mm(net: nn.Module, data, chunk: int = 8) -> dict[str, float]:
    """Held-out RMSE / MAE in mm, overall and split at object boundaries (`boundary_*`: within a
    pixel of a ground-truth depth jump, `depth_edge_mask`) and elsewhere (`elsewhere_*`); and
    `regions`: per `error_regions` region its RMSE (mm), its share of the valid pixels and its
    share of the squared error, which is where two networks' RMSE differ. `chunk` frames per
    forward: every network here is per-sample in eval mode, and 384 frames at 192x256 in one batch
    took a network past 13 GB."""
    _, sparse, _, gt = data
    with torch.no_grad():
        net.eval()
        depth = torch.cat([net(*inputs) for inputs in batches(data, chunk)])
    per_frame = [error_regions(g, s) for g, s in zip(gt, sparse)]
    regions = {name: torch.from_numpy(np.stack([frame[name] for frame in per_frame]))[:, None]
               for name in ERROR_REGIONS}
    valid = gt > 0
    edge = regions["below_boundary"] | regions["above_boundary"]
    scores = {}
    for prefix, selected in (("", valid), ("boundary_", edge), ("elsewhere_", valid & ~edge)):
        error = (depth - gt)[selected]
        scores |= {f"{prefix}RMSE": 1000 * float(error.square().mean().sqrt()),
                   f"{prefix}MAE": 1000 * float(error.abs().mean())}
    squared = (depth - gt).square()
    total = float(squared[valid].sum())
    scores["regions"] = {
        name: {"RMSE": 1000 * float(squared[mask].mean().sqrt()) if mask.any() else float("nan"),
               "pixel_share": float(mask.sum() / valid.sum()),
               "squared_error_share": float(squared[mask].sum()) / total if total else float("nan")}
        for name, mask in regions.items()}
    return scores


def boundary_split(scores: dict[str, float]) -> str:
    """`metrics_mm`'s RMSE at object boundaries and elsewhere, for the printed table."""
    return f"boundaries {scores['boundary_RMSE']:.1f} / elsewhere {scores['elsewhere_RMSE']:.1f} mm"


def region_split(scores: dict) -> str:
    """`metrics_mm`'s regions, for the printed table: RMSE mm (share of the squared error)."""
    return "  ".join(f"{name.replace('_', ' ')} {r['RMSE']:.0f} ({100 * r['squared_error_share']:.0f} %)"
                     for name, r in scores["regions"].items())


def multiply_adds(net: nn.Module, config: ChadetConfig, h: int = 352, w: int = 1216) -> float:
    """Multiply-adds of one forward at h x w (torch's FLOP counter: convolutions, matmuls, attention)."""
    from torch.utils.flop_counter import FlopCounterMode

    image, sparse = torch.rand(1, 3, h, w), torch.zeros(1, 1, h, w)
    sparse[..., ::4, ::4] = config.max_depth / 4
    K = torch.tensor([[[0.8 * w, 0.0, w / 2], [0.0, 0.8 * w, h / 2], [0.0, 0.0, 1.0]]])
    with torch.no_grad(), FlopCounterMode(display=False) as counter:
        net.eval()(image, sparse, K)
    return counter.get_total_flops() / 2


def forward_times_ms(nets: dict[str, nn.Module], rounds: int, h: int = 352, w: int = 1216) -> dict[str, list[float]]:
    """Wall milliseconds of one forward per network at h x w, the networks taking turns in each of
    `rounds` rounds (after one warm-up each), so that the VM's drift reaches all of them alike."""
    from chadet_core.inference.predictor import prepare_for_inference

    generator = torch.Generator().manual_seed(0)
    image = torch.rand(1, 3, h, w, generator=generator).contiguous(memory_format=torch.channels_last)
    sparse = torch.zeros(1, 1, h, w)
    points = torch.rand(1, 1, h, w, generator=generator) < 0.05   # about a KITTI LiDAR's density
    sparse[points] = 2.0 + 78.0 * torch.rand(int(points.sum()), generator=generator)
    K = torch.tensor([[[721.5, 0.0, 609.6], [0.0, 721.5, 172.9], [0.0, 0.0, 1.0]]])
    prepared = {name: prepare_for_inference(net) for name, net in nets.items()}
    times: dict[str, list[float]] = {name: [] for name in nets}
    with torch.inference_mode():
        for net in prepared.values():
            net(image, sparse, K)
        for _ in range(rounds):
            for name, net in prepared.items():
                started = time.perf_counter()
                net(image, sparse, K)
                times[name].append(1000 * (time.perf_counter() - started))
    return times


#: Share of the steps `--schedule cosine` warms the learning rate up over, linearly from zero.
WARMUP_SHARE = 0.05


def learning_rate_factor(schedule: str, step: int, steps: int) -> float:
    """The learning rate at `step` of `steps`, as a share of `--lr`: `constant`, or `cosine` (a linear
    warm-up over the first `WARMUP_SHARE` of the steps, then a cosine decay to zero: the shape of the
    paper's rising-then-falling schedule, and what timm's and most transformer recipes use)."""
    if schedule == "constant":
        return 1.0
    warmup = max(1, round(WARMUP_SHARE * steps))
    if step < warmup:
        return (step + 1) / warmup
    return 0.5 * (1 + math.cos(math.pi * (step - warmup) / max(1, steps - warmup)))


def train(net: nn.Module, data, steps: int, batch: int, lr: float, seed: int, schedule: str = "constant",
          every: int = 0, checkpoint: Callable[[nn.Module, int], None] | None = None) -> float:
    """Supervised L1 training; returns its wall time in seconds. Every `every` steps before the
    last, `checkpoint(net, step)` runs (a learning curve); its time is not counted, and the
    global RNG state is restored after it, so the run trains exactly as it would without."""
    image, sparse, K, gt = data
    optimizer = torch.optim.Adam(net.parameters(), lr=lr)
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda step: learning_rate_factor(schedule, step, steps))
    g = torch.Generator().manual_seed(seed)
    net.train()
    started = time.perf_counter()
    paused = 0.0
    for step in range(1, steps + 1):
        i = torch.randint(0, image.shape[0], (batch,), generator=g)
        depth = net(image[i], sparse[i], K[i])
        valid = gt[i] > 0
        loss = (depth - gt[i])[valid].abs().mean()
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        scheduler.step()
        if checkpoint is not None and every and step % every == 0 and step < steps:
            pause, rng = time.perf_counter(), torch.get_rng_state()
            checkpoint(net, step)
            torch.set_rng_state(rng)
            net.train()
            paused += time.perf_counter() - pause
    return time.perf_counter() - started - paused


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--world", default="room", choices=sorted(SIZES))
    parser.add_argument("--size", help="WIDTHxHEIGHT the frames are rendered at (default: room 128x96, street 320x96)")
    parser.add_argument("--steps", type=int, default=600)
    parser.add_argument("--batch", type=int, default=4)
    parser.add_argument("--lr", type=float, default=1e-3)
    parser.add_argument("--schedule", default="constant", choices=("constant", "cosine"),
                        help="the learning rate over the steps: constant, or a 5 %% linear warm-up then a cosine "
                             "decay to zero (`learning_rate_factor`)")
    parser.add_argument("--worlds", type=int, default=6, help="training worlds (seeds 0 .. N-1)")
    parser.add_argument("--frames-per-world", type=int, default=6)
    parser.add_argument("--held-out-worlds", type=int, default=2, help="seeds 1,000,000 ..., 6 frames each")
    parser.add_argument("--networks", default="chadet,unet",
                        help="comma-separated: chadet (the shipped network), unet (about its parameters), "
                             "unet-same-time (about its CPU forward time)")
    parser.add_argument("--seed", type=int, default=0,
                        help="initialisation and batch order (the frames stay the same): how far two runs of one "
                             "network differ")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--speed", type=int, default=0, metavar="ROUNDS",
                        help="train nothing; time each network's 1216x352 forward over this many alternating rounds")
    parser.add_argument("--recalibrate-batchnorm", action="store_true",
                        help="after training, also evaluate each BatchNorm network with its statistics recomputed "
                             "over the training frames (`recalibrate_batchnorm`)")
    parser.add_argument("--eval-every", type=int, default=0, metavar="STEPS",
                        help="also evaluate every this many steps (a learning curve; with --recalibrate-batchnorm, "
                             "on a recalibrated copy): 0 = only at the end")
    parser.add_argument("--out", type=Path, help="also write the results as JSON (replaced atomically)")
    args = parser.parse_args()
    if args.eval_every < 0:
        parser.error("--eval-every takes a number of steps >= 1 (0 = only at the end)")
    if min(args.steps, args.batch, args.threads, args.worlds, args.frames_per_world, args.held_out_worlds) < 1:
        parser.error("--steps, --batch, --threads, --worlds, --frames-per-world and --held-out-worlds must be >= 1")
    if args.speed < 0:
        parser.error("--speed takes a number of rounds >= 1 (0 = train and evaluate)")
    networks = args.networks.split(",")
    if not networks or set(networks) - set(NETWORKS):
        parser.error(f"--networks takes a comma-separated list of {', '.join(NETWORKS)}, got {args.networks!r}")
    torch.set_num_threads(args.threads)
    h, w = SIZES[args.world]
    if args.size:
        try:
            w, h = parse_wh(args.size, "--size")
        except UserInputError as error:
            parser.error(str(error))
        if min(h, w) < 16:
            parser.error(f"--size needs both sides >= 16 (the coarsest stride), got {args.size!r}")
    domain = "indoor" if args.world == "room" else "outdoor"
    config = ChadetConfig.for_domain(domain)
    if args.speed:
        print_speed(networks, ChadetConfig.for_domain("outdoor"), args)
        return
    def render(seeds: range, n: int) -> list:
        return [f for s in seeds for f in SyntheticWorld(args.world, s, h, w).render_sequence(n)]

    train_data = tensors(render(range(args.worlds), args.frames_per_world))
    held_out = tensors(render(range(1_000_000, 1_000_000 + args.held_out_worlds), 6))

    prior = PriorUNet(config)
    with torch.no_grad():
        prior.head.weight.zero_()          # the U-Net with a zero head outputs the prior exactly
    results = {"prior": {**metrics_mm(prior, held_out), "training_frames": metrics_mm(prior, train_data)}}
    for name in networks:
        torch.manual_seed(args.seed)
        net = NETWORKS[name](config)
        macs = multiply_adds(net, config)
        before = metrics_mm(net, held_out)
        curve = {}

        def checkpoint(net: nn.Module, step: int) -> None:
            probe = copy.deepcopy(net)     # recalibrating the network itself would change how it trains on
            if args.recalibrate_batchnorm:
                recalibrate_batchnorm(probe, batches(train_data, args.batch))
            curve[step] = {**metrics_mm(probe, held_out), "training_frames": metrics_mm(probe, train_data)}
            print(f"{name} step {step}: RMSE {curve[step]['RMSE']:.1f} mm, MAE {curve[step]['MAE']:.1f} mm "
                  f"(training frames {curve[step]['training_frames']['RMSE']:.1f})", flush=True)

        wall = train(net, train_data, args.steps, args.batch, args.lr, seed=args.seed, schedule=args.schedule,
                     every=args.eval_every, checkpoint=checkpoint)
        after = metrics_mm(net, held_out)
        results[name] = {**after, "untrained": before, "training_frames": metrics_mm(net, train_data),
                         "params": sum(p.numel() for p in net.parameters()), "multiply_adds_352x1216": macs,
                         **({"config": net.config.to_dict()} if isinstance(net, Chadet) else {}),
                         "wall_s": wall, "learning_curve": curve,
                         "gain_rmse_percent": 100 * (1 - after["RMSE"] / results["prior"]["RMSE"]),
                         "gain_mae_percent": 100 * (1 - after["MAE"] / results["prior"]["MAE"])}
        if args.recalibrate_batchnorm and recalibrate_batchnorm(net, batches(train_data, args.batch)):
            recalibrated = metrics_mm(net, held_out)
            results[name]["recalibrated"] = {
                **recalibrated, "training_frames": metrics_mm(net, train_data),
                "gain_rmse_percent": 100 * (1 - recalibrated["RMSE"] / results["prior"]["RMSE"]),
                "gain_mae_percent": 100 * (1 - recalibrated["MAE"] / results["prior"]["MAE"])}
    print(f"{args.world} {h}x{w}: {len(train_data[0])} training frames ({args.worlds} worlds), {len(held_out[0])} held "
          f"out, {args.steps} steps of {args.batch}, Adam {args.lr} ({args.schedule}), seed {args.seed}")
    p = results["prior"]
    print(f"prior (pull-push)  RMSE {p['RMSE']:7.1f} mm  MAE {p['MAE']:6.1f} mm  (training frames: RMSE "
          f"{p['training_frames']['RMSE']:.1f} mm)  {boundary_split(p)}")
    print(f"{'':12s} regions, RMSE mm (share of squared error): {region_split(p)}")
    for name in networks:
        r = results[name]
        size = f"{r['params'] / 1e6:.2f} M, {r['multiply_adds_352x1216'] / 1e9:4.1f} GMAC"
        print(f"{name:12s} {size}  RMSE {r['RMSE']:7.1f} mm  MAE {r['MAE']:6.1f} mm  "
              f"gain over prior: RMSE {r['gain_rmse_percent']:+.1f} %, MAE {r['gain_mae_percent']:+.1f} %  "
              f"(training frames: RMSE {r['training_frames']['RMSE']:.1f} mm; {r['wall_s']:.0f} s)  "
              f"{boundary_split(r)}")
        print(f"{'':12s} regions, RMSE mm (share of squared error): {region_split(r)}")
        if "recalibrated" in r:
            c = r["recalibrated"]
            print(f"{'':12s} BatchNorm recalibrated: RMSE {c['RMSE']:7.1f} mm  MAE {c['MAE']:6.1f} mm  "
                  f"gain over prior: RMSE {c['gain_rmse_percent']:+.1f} %, MAE {c['gain_mae_percent']:+.1f} %  "
                  f"(training frames: RMSE {c['training_frames']['RMSE']:.1f} mm)  {boundary_split(c)}")
            print(f"{'':12s} regions, recalibrated: {region_split(c)}")
    if args.out:
        text = json.dumps({"world": args.world, "size": f"{w}x{h}", "steps": args.steps,
                           "batch": args.batch, "lr": args.lr, "schedule": args.schedule,
                           "worlds": args.worlds, "frames_per_world": args.frames_per_world,
                           "held_out_worlds": args.held_out_worlds, "seed": args.seed,
                           "recalibrate_batchnorm": args.recalibrate_batchnorm,
                           "torch": torch.__version__,
                           "results": results}, indent=2)
        atomic_write(args.out, lambda tmp: Path(tmp).write_text(text), overwrite=True)


def print_speed(networks: list[str], config: ChadetConfig, args: argparse.Namespace) -> None:
    torch.manual_seed(args.seed)
    nets = {name: NETWORKS[name](config) for name in networks}
    sizes = {name: (sum(p.numel() for p in net.parameters()), multiply_adds(net, config)) for name, net in nets.items()}
    times = forward_times_ms(nets, args.speed)
    print(f"1216x352 forward, {args.threads} threads, {args.speed} alternating rounds, BatchNorm folded, channels-last")
    for name in networks:
        params, macs = sizes[name]
        print(f"{name:32s} {params / 1e6:.2f} M  {macs / 1e9:5.1f} GMAC  median {np.median(times[name]):6.1f} ms  "
              f"fastest {min(times[name]):6.1f} ms")
    if args.out:
        text = json.dumps({"size": "1216x352", "threads": args.threads, "rounds": args.speed,
                           "torch": torch.__version__,
                           "results": {name: {"params": sizes[name][0], "multiply_adds": sizes[name][1],
                                              "forward_ms": times[name]} for name in networks}}, indent=2)
        atomic_write(args.out, lambda tmp: Path(tmp).write_text(text), overwrite=True)


if __name__ == "__main__":
    main()
