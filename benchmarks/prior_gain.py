"""How much does each network improve on its pull-push prior? CHADET (default network) against a
plain BatchNorm U-Net of about its size, fed the same prior and correcting it the same way (eq.
8's logits added to the prior's), trained on the same frames, batches, steps and supervised
signal (L1 on exact depth, Adam 1e-3), evaluated on held-out worlds.

    python benchmarks/prior_gain.py [--world room] [--steps 600] [--threads 1] [--out F.json]
    python benchmarks/prior_gain.py --worlds 192 --frames-per-world 2 --steps 1500   # more worlds
    python benchmarks/prior_gain.py --networks chadet,chadet-stem-keys-gn,unet,unet-dw
    python benchmarks/prior_gain.py --size 256x192 ...    # frames rendered larger (about the same point density)

Networks: `chadet` (the default network), `chadet-release9` (the network of the release 8 and 9
files, `RELEASE9_NETWORK`; every `chadet-*` below is a change to it), `chadet-stem-keys-gn` (a dense stem,
the positional encoding on the keys, GroupNorm: `STEM_KEYS_GROUPNORM`), `chadet-ir-gn`
(inverted-residual encoders), `chadet-skg-depth-in-rgbd` (the candidate with X_depth fused into
X_RGBD, `depth_in_rgbd`, and a 112-wide coarsest stage: `STEM_KEYS_GROUPNORM_DEPTH`, 1.07 M
parameters), `chadet-skgd-full-res` (that with an 8-wide full-resolution level before the head:
`STEM_KEYS_GROUPNORM_DEPTH_FULL`), `chadet-skgd-full-res-pp` (that with its heads correcting the
pull-push map instead of the learned quasi-dense map: `residual_prior="pull_push"`),
`chadet-skgd-full-res-pp-bn` (that with BatchNorm; run it with `--recalibrate-batchnorm`),
`chadet-skgd-full-res-pp-bn-skip` (that with X_RGB + X_depth as each upsample's skip:
`depth_in_skip`), `chadet-ir-unet-levels` (that with inverted-residual encoders, U-Net levels
as the decoder stages' fuse and the depth encoder on [pull-push, sparse]:
`INVERTED_RESIDUAL_UNET_LEVELS`, 1.19 M parameters; run it with `--recalibrate-batchnorm`),
`chadet-unet-levels-zero-gamma` (that with 2x2 transposed-conv upsampling and each attention
branch ending in a BatchNorm whose scale starts at zero: `UNET_LEVELS_ZERO_GAMMA`, 1.11 M),
`chadet-module-maps` (that with the depth encoder also reading the sparse-to-dense maps:
`MODULE_MAPS_IN_DEPTH`, the default before session 28's candidate selection), `chadet-wide`
(the default with 24- and 48-wide stride-2 and stride-4 levels and a 24-wide full-resolution level
with a dense merge: `WIDE_FINE_LEVELS`, 1.17 M parameters, about twice the default's CPU forward), `unet`
(about CHADET's parameters, 5.5x its multiply-adds),
`unet-dw` (the same U-Net with depthwise-separable convolutions: about CHADET's multiply-adds, a
fifth of its parameters), `unet-narrow` (dense 3x3 convolutions like `unet`, 10 / 20 / 40 / 80
wide instead of 24 / 48 / 96 / 192: CHADET's multiply-adds, 0.19 M parameters) and `unet-fast` (14 /
28 / 56 / 112 wide: 0.37 M parameters, 11.9 GMAC against `chadet-skgd-full-res`'s 7.6, a faster CPU
forward); `unet-same-time` (18 / 36 / 72 / 144 wide: 0.61 M parameters, 19.3 GMAC, a CPU forward
0.86-1.15 times the default CHADET's, on 2 and 1 threads). Two diagnostic networks locate the gap:
`stem-keys-gn-unet-decoder` (the candidate's sparse-to-dense module and encoders, a U-Net decoder
instead of the attention decoder) and
`stem-keys-gn-dense-unet-decoder` (the same with dense encoder blocks); `unet-two-stream` is
`unet-narrow` with CHADET's two encoders (RGB, and [prior, sparse]), each half as wide;
`unet-two-stream-coarse` is that at CHADET's strides 2-16 (no full-resolution level), and
`unet-two-stream-coarse-wide` that at twice the width (about `unet-two-stream`'s multiply-adds).

Prints held-out RMSE / MAE (mm) of the prior and of each network, each network's gain over the
prior in percent, its RMSE on its own training frames (how well it fits them), its parameters
and its multiply-adds for one 352x1216 frame; and held-out RMSE at object boundaries (within a
pixel of a ground-truth depth jump of more than 10 %) and elsewhere; and, per region, RMSE and share
of the squared error: below / above each frame's top sparse row, at boundaries or elsewhere, and at
the input points that are more than 10 % off the ground truth (`error_regions`). `--recalibrate-batchnorm`
adds each BatchNorm network's scores with its statistics recomputed over the training frames
after training. `--eval-every N` also scores the networks every N steps (a learning curve, in
the JSON as `learning_curve`; with `--recalibrate-batchnorm` on a recalibrated copy), without
changing how they train (the model card's "Session 32" curve, to 1500 steps):

    python benchmarks/prior_gain.py --world street --networks chadet,unet --worlds 192 \
        --frames-per-world 2 --held-out-worlds 4 --steps 1500 --eval-every 750 --recalibrate-batchnorm

    python benchmarks/prior_gain.py --speed 8 --threads 2 --networks chadet-skgd-full-res,unet,unet-fast

`--speed N` trains nothing: it times each network's 1216x352 CPU forward as the app runs it
(`prepare_for_inference`: eval mode, BatchNorm folded, channels-last), N alternating rounds in one
process, and prints the median and fastest milliseconds beside parameters and multiply-adds.
"""
from __future__ import annotations

import argparse
import copy
import json
import math
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch
from torch import nn

from chadet_core.atomic import atomic_write
from chadet_core.data.synthetic import SyntheticWorld
from chadet_core.errors import UserInputError
from chadet_core.evaluation.metrics import ERROR_REGIONS, error_regions
from chadet_core.model import Chadet, ChadetConfig
from chadet_core.model.blocks import ConvNormAct, SqueezeExcite, init_conv_
from chadet_core.model.chadet import HEAD_INIT_STD, quasi_dense_logits, sigmoid_to_depth
from chadet_core.model.config import (
    INVERTED_RESIDUAL_GROUPNORM,
    INVERTED_RESIDUAL_UNET_LEVELS,
    MODULE_MAPS_IN_DEPTH,
    RELEASE9_NETWORK,
    STEM_KEYS_GROUPNORM,
    STEM_KEYS_GROUPNORM_DEPTH,
    STEM_KEYS_GROUPNORM_DEPTH_FULL,
    UNET_LEVELS_ZERO_GAMMA,
    WIDE_FINE_LEVELS,
)
from chadet_core.model.encoder import DepthwiseEncoder
from chadet_core.model.sparse_to_dense import SparseToDense, pull_push
from chadet_core.training.precise_bn import recalibrate_batchnorm
from chadet_viz.commands.common import parse_wh

SIZES = {"room": (96, 128), "street": (96, 320)}
#: `unet-narrow`'s widths: the dense U-Net at CHADET's multiply-adds (6.2 G at 352x1216).
NARROW_UNET_WIDTHS = (10, 20, 40, 80)
#: `unet-fast`'s widths: a dense U-Net whose 1216x352 CPU forward is faster than the
#: full-resolution candidate's (209 against 289 ms, 2 threads; model card, "Session 15"): 11.9 GMAC.
FAST_UNET_WIDTHS = (14, 28, 56, 112)
#: `unet-same-time`'s widths: a dense U-Net whose 1216x352 CPU forward takes about as long as the
#: default CHADET's (0.86 times it on 2 threads, 1.15 times on one; model card, "Session 34"):
#: 0.61 M parameters, 19.3 GMAC. The issue's `unet` has CHADET's parameters and takes 1.35-1.9
#: times its forward.
SAME_TIME_UNET_WIDTHS = (18, 36, 72, 144)


def conv_bn_relu(cin: int, cout: int, kernel: int, groups: int = 1) -> list[nn.Module]:
    return [nn.Conv2d(cin, cout, kernel, padding=kernel // 2, groups=groups, bias=False), nn.BatchNorm2d(cout),
            nn.ReLU(inplace=True)]


def double_conv(cin: int, cout: int, separable: bool = False) -> nn.Sequential:
    """Two 3x3 conv-BN-ReLU; `separable`: each a depthwise 3x3 then a pointwise 1x1 (MobileNet)."""
    if separable:
        return nn.Sequential(*conv_bn_relu(cin, cin, 3, cin), *conv_bn_relu(cin, cout, 1),
                             *conv_bn_relu(cout, cout, 3, cout), *conv_bn_relu(cout, cout, 1))
    return nn.Sequential(*conv_bn_relu(cin, cout, 3), *conv_bn_relu(cout, cout, 3))


class PriorUNet(nn.Module):
    """A plain U-Net (Ronneberger et al. 2015) with BatchNorm on [RGB, prior, sparse]; its output
    logits correct the prior as CHADET's heads do. Shapes: as `Chadet.forward`."""

    def __init__(self, config: ChadetConfig, widths: tuple[int, ...] = (24, 48, 96, 192),
                 separable: bool = False) -> None:
        super().__init__()
        self.config = config
        self.down = nn.ModuleList()
        previous = 5
        for width in widths:
            self.down.append(double_conv(previous, width, separable))
            previous = width
        self.build_decoder(widths, separable)

    def build_decoder(self, widths: tuple[int, ...], separable: bool = False, upsample_output: bool = False) -> None:
        """`upsample_output`: the finest level sits at stride 2, and a 2x2 transposed conv brings it
        back to the input's resolution before the head."""
        self.up = nn.ModuleList(nn.ConvTranspose2d(w, w // 2, 2, stride=2) for w in widths[:0:-1])
        self.merge = nn.ModuleList(double_conv(w, w // 2, separable) for w in widths[:0:-1])
        self.head = nn.Conv2d(widths[0], 1, 1)
        self.output_up = nn.ConvTranspose2d(widths[0], widths[0], 2, stride=2) if upsample_output else None
        nn.init.normal_(self.head.weight, std=1e-3)
        nn.init.zeros_(self.head.bias)

    def decode(self, skips: list[torch.Tensor], prior: torch.Tensor) -> torch.Tensor:
        """The decoder on the encoder's features (finest first), correcting `prior` (metres)."""
        cfg = self.config
        x = skips[-1]
        for up, merge, skip in zip(self.up, self.merge, reversed(skips[:-1])):
            x = merge(torch.cat([up(x), skip], dim=1))
        if self.output_up is not None:
            x = self.output_up(x)
        return sigmoid_to_depth(self.head(x) + quasi_dense_logits(prior, cfg.min_depth, cfg.max_depth),
                                cfg.min_depth, cfg.max_depth)

    def forward(self, image: torch.Tensor, sparse: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
        cfg = self.config
        prior = pull_push(sparse, cfg.pull_push_confidence, cfg.pull_push_planes)
        x = torch.cat([image * 2 - 1, prior / cfg.max_depth, sparse / cfg.max_depth], dim=1)
        skips = []
        for i, block in enumerate(self.down):
            x = block(x if i == 0 else nn.functional.max_pool2d(x, 2))
            skips.append(x)
        return self.decode(skips, prior)


class TwoStreamUNet(PriorUNet):
    """`PriorUNet` with CHADET's two encoders: one on the RGB, one on [prior, sparse], each half as
    wide, their features concatenated at every level as the decoder's skips.

    `coarse` moves every level one octave coarser, to CHADET's strides 2-16: each level max-pools
    first (the finest too), and a 2x2 transposed conv brings the decoder's stride-2 output back to
    full resolution before the head. Shapes: as `Chadet.forward`."""

    def __init__(self, config: ChadetConfig, widths: tuple[int, ...] = NARROW_UNET_WIDTHS,
                 coarse: bool = False) -> None:
        nn.Module.__init__(self)
        self.config, self.coarse = config, coarse
        self.rgb_down, self.depth_down = nn.ModuleList(), nn.ModuleList()
        for encoder, previous in ((self.rgb_down, 3), (self.depth_down, 2)):
            for width in widths:
                encoder.append(double_conv(previous, width // 2))
                previous = width // 2
        self.build_decoder(widths, upsample_output=coarse)

    def forward(self, image: torch.Tensor, sparse: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
        cfg = self.config
        prior = pull_push(sparse, cfg.pull_push_confidence, cfg.pull_push_planes)
        x_rgb, x_depth = image * 2 - 1, torch.cat([prior / cfg.max_depth, sparse / cfg.max_depth], dim=1)
        skips = []
        for i, (rgb_block, depth_block) in enumerate(zip(self.rgb_down, self.depth_down)):
            if i or self.coarse:
                x_rgb, x_depth = nn.functional.max_pool2d(x_rgb, 2), nn.functional.max_pool2d(x_depth, 2)
            x_rgb, x_depth = rgb_block(x_rgb), depth_block(x_depth)
            skips.append(torch.cat([x_rgb, x_depth], dim=1))
        return self.decode(skips, prior)


class DenseEncoderBlock(nn.Module):
    """Two dense 3x3 conv-norm-ReLU (the first strided), squeeze-excite, residual when shapes
    agree: `DepthwiseBlock` with U-Net convolutions. Shapes: (B, C_in, H, W) -> (B, C_out, H / s, W / s)."""

    def __init__(self, cin: int, cout: int, stride: int, norm: str) -> None:
        super().__init__()
        self.body = nn.Sequential(ConvNormAct(cin, cout, 3, norm, stride), ConvNormAct(cout, cout, 3, norm))
        self.excite = SqueezeExcite(cout)
        self.residual = stride == 1 and cin == cout

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.excite(self.body(x))
        return x + y if self.residual else y


class ChadetEncodersUNetDecoder(nn.Module):
    """Where CHADET's gap to the U-Net lies: CHADET's sparse-to-dense module and two encoders
    (depthwise, or with `dense_encoders` each block two dense 3x3 convolutions), then a U-Net
    decoder in place of the attention decoder: at each level, two dense 3x3 convolutions on
    [X_RGB, X_depth, the coarser level upsampled by a 2x2 transposed conv]; a 3x3 head at full
    resolution corrects the quasi-dense prior as CHADET's does. Shapes: as `Chadet.forward`."""

    def __init__(self, config: ChadetConfig, dense_encoders: bool = False) -> None:
        super().__init__()
        self.config = cfg = config
        widths, norm = cfg.channels, cfg.normalization
        self.sparse_to_dense = SparseToDense(cfg.min_pool_sizes, cfg.max_pool_sizes, cfg.max_depth,
                                             cfg.sparse_to_dense_channels, cfg.pull_push_confidence,
                                             cfg.pull_push_planes)
        encoders = []
        for cin in (3, 1 + cfg.sparse_to_dense_channels):
            encoder = DepthwiseEncoder(cin, widths, cfg.encoder_blocks, norm, cfg.encoder_expansion, cfg.encoder_stem)
            if dense_encoders:
                for stage, previous, width in zip(encoder.stages, (cin, *widths[:-1]), widths):
                    stage[0] = DenseEncoderBlock(previous, width, 2, norm)
                    for j in range(1, len(stage)):
                        stage[j] = DenseEncoderBlock(width, width, 1, norm)
            encoders.append(encoder)
        self.rgb_encoder, self.depth_encoder = encoders
        self.merge, self.up = nn.ModuleList(), nn.ModuleList()
        for level in reversed(range(len(widths))):
            cin = 2 * widths[level] + (widths[level + 1] // 2 if level + 1 < len(widths) else 0)
            self.merge.append(nn.Sequential(ConvNormAct(cin, widths[level], 3, norm),
                                            ConvNormAct(widths[level], widths[level], 3, norm)))
            self.up.append(nn.ConvTranspose2d(widths[level], widths[level] // 2, 2, stride=2))
        self.head = nn.Conv2d(widths[0] // 2, 1, 3, 1, 1)
        init_conv_(nn.ModuleList([self.rgb_encoder, self.depth_encoder, self.merge, self.up]))
        for module in self.modules():
            if isinstance(module, SqueezeExcite):
                module.reset_parameters()
        nn.init.normal_(self.head.weight, std=HEAD_INIT_STD)
        nn.init.zeros_(self.head.bias)

    def forward(self, image: torch.Tensor, sparse: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
        cfg = self.config
        quasi_dense, features = self.sparse_to_dense(sparse)
        x_rgb = self.rgb_encoder(image * 2 - 1)
        x_depth = self.depth_encoder(torch.cat([quasi_dense / cfg.max_depth, features], dim=1))
        z = None
        for merge, up, level in zip(self.merge, self.up, reversed(range(len(x_rgb)))):
            z = up(merge(torch.cat([x_rgb[level], x_depth[level]] + ([] if z is None else [z]), dim=1)))
        return sigmoid_to_depth(self.head(z) + quasi_dense_logits(quasi_dense, cfg.min_depth, cfg.max_depth),
                                cfg.min_depth, cfg.max_depth)


def on_release9(config: ChadetConfig, **overrides) -> Chadet:
    """CHADET built on the network of the release 8 and 9 files, with `overrides` (the earlier
    sessions' candidates were changes to it)."""
    return Chadet(replace(config, **{**RELEASE9_NETWORK, **overrides}))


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
    took the candidate past 13 GB."""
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
                        help="comma-separated: chadet, chadet-release9, chadet-stem-keys-gn, chadet-ir-gn, "
                             "chadet-skg-depth-in-rgbd, "
                             "chadet-skgd-full-res, chadet-skgd-full-res-pp, chadet-skgd-full-res-pp-bn, "
                             "chadet-skgd-full-res-pp-bn-skip, chadet-ir-unet-levels, chadet-unet-levels-zero-gamma, "
                             "chadet-module-maps, chadet-wide, "
                             "unet, unet-dw, unet-narrow, unet-fast, unet-same-time, "
                             "unet-two-stream, unet-two-stream-coarse, unet-two-stream-coarse-wide, "
                             "stem-keys-gn-unet-decoder, stem-keys-gn-dense-unet-decoder")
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
    builders = {"chadet": lambda config: Chadet(config), "unet": lambda config: PriorUNet(config),
                "chadet-release9": lambda config: on_release9(config),
                "chadet-stem-keys-gn": lambda config: on_release9(config, **STEM_KEYS_GROUPNORM),
                "chadet-ir-gn": lambda config: on_release9(config, **INVERTED_RESIDUAL_GROUPNORM),
                "chadet-skg-depth-in-rgbd": lambda config: on_release9(config, **STEM_KEYS_GROUPNORM_DEPTH),
                "chadet-skgd-full-res": lambda config: on_release9(config, **STEM_KEYS_GROUPNORM_DEPTH_FULL),
                "chadet-skgd-full-res-pp": lambda config: on_release9(config, **STEM_KEYS_GROUPNORM_DEPTH_FULL,
                                                                      residual_prior="pull_push"),
                "chadet-skgd-full-res-pp-bn": lambda config: on_release9(
                    config, **{**STEM_KEYS_GROUPNORM_DEPTH_FULL, "normalization": "batch"}, residual_prior="pull_push"),
                "chadet-skgd-full-res-pp-bn-skip": lambda config: on_release9(
                    config, **{**STEM_KEYS_GROUPNORM_DEPTH_FULL, "normalization": "batch"},
                    residual_prior="pull_push", depth_in_skip=True),
                "chadet-ir-unet-levels": lambda config: on_release9(config, **INVERTED_RESIDUAL_UNET_LEVELS),
                "chadet-unet-levels-zero-gamma": lambda config: on_release9(config, **UNET_LEVELS_ZERO_GAMMA),
                "chadet-module-maps": lambda config: on_release9(config, **MODULE_MAPS_IN_DEPTH),
                "chadet-wide": lambda config: Chadet(replace(config, **WIDE_FINE_LEVELS)),
                "unet-two-stream": lambda config: TwoStreamUNet(config),
                "unet-two-stream-coarse": lambda config: TwoStreamUNet(config, coarse=True),
                "unet-two-stream-coarse-wide": lambda config: TwoStreamUNet(
                    config, tuple(2 * w for w in NARROW_UNET_WIDTHS), coarse=True),
                "unet-dw": lambda config: PriorUNet(config, separable=True),
                "unet-narrow": lambda config: PriorUNet(config, NARROW_UNET_WIDTHS),
                "unet-fast": lambda config: PriorUNet(config, FAST_UNET_WIDTHS),
                "unet-same-time": lambda config: PriorUNet(config, SAME_TIME_UNET_WIDTHS),
                "stem-keys-gn-unet-decoder": lambda config: ChadetEncodersUNetDecoder(
                    replace(config, **{**RELEASE9_NETWORK, **STEM_KEYS_GROUPNORM})),
                "stem-keys-gn-dense-unet-decoder": lambda config: ChadetEncodersUNetDecoder(
                    replace(config, **{**RELEASE9_NETWORK, **STEM_KEYS_GROUPNORM}), dense_encoders=True)}
    networks = args.networks.split(",")
    if not networks or set(networks) - set(builders):
        parser.error(f"--networks takes a comma-separated list of {sorted(builders)}, got {args.networks!r}")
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
        print_speed(builders, networks, ChadetConfig.for_domain("outdoor"), args)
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
        net = builders[name](config)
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


def print_speed(builders: dict, networks: list[str], config: ChadetConfig, args: argparse.Namespace) -> None:
    torch.manual_seed(args.seed)
    nets = {name: builders[name](config) for name in networks}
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
