"""The CHADET network: depthwise encoders, sparse-to-dense, transformer decoder, depth head."""
from __future__ import annotations

import contextlib
import math
from dataclasses import dataclass, field

import torch
import torch.nn.functional as F
from torch import nn

from chadet_core.model.attention import CrossHierarchicalAttention, HeadAblation
from chadet_core.model.blocks import SqueezeExcite, init_conv_
from chadet_core.model.config import ChadetConfig
from chadet_core.model.decoder import DecoderStage, Upsample
from chadet_core.model.encoder import DepthwiseEncoder
from chadet_core.model.inputs import validate_inputs
from chadet_core.model.sparse_to_dense import SparseToDense, fill_from_coarser
from chadet_core.model.trace import ChadetTrace, StageTrace
from chadet_core.model.windows import padding_to_multiple


def sigmoid_to_depth(logits: torch.Tensor, min_depth: float, max_depth: float) -> torch.Tensor:
    """Depth from the network's normalised inverse depth (paper eq. 8).

    Z = min_d / (sigmoid(z) * (1 - min_d / max_d) + min_d / max_d). The factor (1 - min_d / max_d)
    (about 1 for KITTI's 1.5-100 m) makes the range exactly (min_d, max_d): the paper's form
    would reach slightly below min_d when sigmoid -> 1.
    """
    ratio = min_depth / max_depth
    return min_depth / (torch.sigmoid(logits) * (1.0 - ratio) + ratio)


def depth_to_logit(depth: float, min_depth: float, max_depth: float) -> float:
    """Inverse of `sigmoid_to_depth` for one depth inside (min_depth, max_depth)."""
    ratio = min_depth / max_depth
    p = (min_depth / depth - ratio) / (1.0 - ratio)
    return math.log(p / (1.0 - p))


def quasi_dense_logits(quasi_dense: torch.Tensor, min_depth: float, max_depth: float) -> torch.Tensor:
    """Per-pixel inverse of `sigmoid_to_depth` for a depth map; empty pixels (0) get the logit of
    the range's geometric mean. Depths outside the range are clamped just inside it.

    Shapes: (B, 1, H, W) metres -> (B, 1, H, W).
    """
    ratio = min_depth / max_depth
    empty = quasi_dense <= 0
    p = (min_depth / quasi_dense.masked_fill(empty, 1.0) - ratio) / (1.0 - ratio)
    logits = torch.logit(p.clamp(1e-4, 1.0 - 1e-4))
    return logits.masked_fill(empty, depth_to_logit(math.sqrt(min_depth * max_depth), min_depth, max_depth))


#: Standard deviation of the depth heads' initial weights: small enough that the untrained
#: output is its prior to about 1 %, large enough that the decoder's gradient is far above Adam's
#: eps from the first step (a zero head passes it none).
HEAD_INIT_STD = 1e-3


def full_precision(device_type: str) -> contextlib.AbstractContextManager:
    """Leaves autocast inside the block (a no-op without it). Metric depth does not fit bfloat16's
    8-bit mantissa (50 m would be +-0.2 m), so the sparse-to-dense maps and the depth heads stay
    in float32 when training runs the rest of the network in bfloat16."""
    if torch.is_autocast_enabled(device_type):
        return torch.autocast(device_type, enabled=False)
    return contextlib.nullcontext()


@dataclass
class Intermediates:
    """What `Chadet.forward_intermediates` returns.

    Attributes:
        depth: (B, 1, H, W) metres, the network's output.
        stage_depths: each decoder stage's own estimate, coarsest first (empty unless asked).
        trace: attention, head outputs and stage depths for inspection (None unless asked).
    """

    depth: torch.Tensor
    stage_depths: list[torch.Tensor] = field(default_factory=list)
    trace: ChadetTrace | None = None


class Chadet(nn.Module):
    """CHADET (Marsim et al.): RGB + sparse depth + K -> dense depth.

    Shapes: image (B, 3, H, W) in [0, 1], sparse (B, 1, H, W) metres (0 = missing),
        K (B, 3, 3) or (3, 3) -> depth (B, 1, H, W) metres in (min_depth, max_depth).
    Any H, W: inputs are padded to a multiple of the coarsest stride and the output cropped.
    """

    def __init__(self, config: ChadetConfig | None = None) -> None:
        super().__init__()
        self.config = config = config or ChadetConfig()
        widths = config.channels
        self.sparse_to_dense = SparseToDense(config.min_pool_sizes, config.max_pool_sizes, config.max_depth,
                                             config.sparse_to_dense_channels, config.pull_push_confidence,
                                             config.pull_push_planes)
        self.rgb_encoder = DepthwiseEncoder(3, widths, config.encoder_blocks)
        self.depth_encoder = DepthwiseEncoder(1 + config.sparse_to_dense_channels, widths, config.encoder_blocks)
        self.stages = nn.ModuleList()
        self.upsamples = nn.ModuleList()
        self.stage_heads = nn.ModuleList()
        for spec in config.decoder_stages:
            _, qk_dim, v_dim = config.head_dims(spec.level)
            self.stages.append(DecoderStage(spec.channels, spec.heads, spec.window, qk_dim, v_dim, spec.stride,
                                            config.max_depth, config.query, config.drop_path_rate(spec.index)))
            self.upsamples.append(Upsample(spec.channels, widths[max(spec.level - 1, 0)]))
            self.stage_heads.append(nn.Conv2d(spec.channels, 1, 1))
        self.output_head = nn.Conv2d(widths[0], 1, 3, 1, 1)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """He initialisation throughout (`init_conv_`); the sparse-to-dense module keeps its own
        (its candidate maps start as designed); depth heads start small.

        With `residual_to_quasi_dense` the heads' logits are a correction: they start at
        HEAD_INIT_STD, so the untrained network outputs the quasi-dense map to about 1 % and the
        decoder still gets a gradient from the first step. Without it, the heads' bias starts at
        the geometric mean of the range (the middle in inverse depth) rather than sigmoid(0),
        which sits near 2 * min_depth.
        """
        cfg = self.config
        for part in (self.rgb_encoder, self.depth_encoder, self.stages, self.upsamples):
            init_conv_(part)
        for module in self.modules():
            if isinstance(module, SqueezeExcite):
                module.reset_parameters()
        start = 0.0 if cfg.residual_to_quasi_dense else depth_to_logit(
            math.sqrt(cfg.min_depth * cfg.max_depth), cfg.min_depth, cfg.max_depth)
        for head in [self.output_head, *self.stage_heads]:
            nn.init.normal_(head.weight, std=HEAD_INIT_STD)
            nn.init.constant_(head.bias, start)

    def forward(self, image: torch.Tensor, sparse: torch.Tensor, K: torch.Tensor,
                ablation: HeadAblation | None = None) -> torch.Tensor:
        return self.forward_intermediates(image, sparse, K, ablation, stage_depths=False).depth

    def forward_intermediates(self, image: torch.Tensor, sparse: torch.Tensor, K: torch.Tensor,
                              ablation: HeadAblation | None = None, *, stage_depths: bool = True,
                              trace: bool = False) -> Intermediates:
        """The depth and, as asked, each decoder stage's own depth estimate (for multi-scale
        losses) and the full trace (attention, head outputs; for inspection, costs memory).

        Shapes: as `forward`; `Intermediates.stage_depths[i]` is decoder stage i's map
        (`config.decoder_stages[i]`, coarsest first) at (B, 1, H_pad / stride, W_pad / stride).
        """
        return self._run(image, sparse, K, ablation or HeadAblation(), stage_depths or trace, trace)

    @torch.no_grad()
    def inspect(self, image: torch.Tensor, sparse: torch.Tensor, K: torch.Tensor,
                ablation: HeadAblation | None = None) -> ChadetTrace:
        """Run once and record attention probabilities, head outputs, stage depths and the
        sparse-to-dense map (see `ChadetTrace`). The plain `forward` records nothing."""
        return self.forward_intermediates(image, sparse, K, ablation, trace=True).trace

    def _depth(self, head: nn.Conv2d, z: torch.Tensor, prior: torch.Tensor,
               trace: StageTrace | None = None) -> torch.Tensor:
        """Eq. 8 on a head's logits plus the prior, in float32 (the logits go to `trace`). Shapes:
        z (B, C, h, w), prior (B, 1, h, w) -> (B, 1, h, w) metres."""
        with full_precision(z.device.type):
            logits = head(z.float()) + prior
            if trace is not None:
                trace.logits = logits
            return sigmoid_to_depth(logits, self.config.min_depth, self.config.max_depth)

    def _run(self, image: torch.Tensor, sparse: torch.Tensor, K: torch.Tensor, ablation: HeadAblation,
             want_stages: bool, want_trace: bool) -> Intermediates:
        image, sparse, K = validate_inputs(image, sparse, K)
        cfg = self.config
        h, w = image.shape[-2:]
        m = cfg.input_multiple
        ph, pw = padding_to_multiple(h, m), padding_to_multiple(w, m)
        # Exported sizes are symbolic: always pad there (a zero pad is a no-op) instead of branching.
        if torch.compiler.is_exporting() or ph or pw:
            image = F.pad(image, (0, pw, 0, ph), mode="replicate")
            sparse = F.pad(sparse, (0, pw, 0, ph))

        with full_precision(sparse.device.type):
            quasi_dense, sd_features = self.sparse_to_dense(sparse)
            if cfg.residual_to_quasi_dense:
                start = quasi_dense if self.sparse_to_dense.dense else fill_from_coarser(quasi_dense)
                prior = quasi_dense_logits(start, cfg.min_depth, cfg.max_depth)
            else:
                prior = torch.zeros_like(quasi_dense)
        rgb = image * 2.0 - 1.0
        x_rgb = self.rgb_encoder(rgb)
        x_depth = self.depth_encoder(torch.cat([quasi_dense / cfg.max_depth, sd_features], dim=1))

        z = torch.zeros_like(x_rgb[-1])
        stage_depths, stage_traces = [], []
        for spec in cfg.decoder_stages:
            i, level = spec.index, spec.level
            dropped = frozenset(head for stage, head in ablation.dropped if stage == i)
            trace = StageTrace(spec.stride, spec.window, tuple(x_rgb[level].shape[-2:])) if want_trace else None
            z = self.stages[i](x_rgb[level], x_depth[level], z, quasi_dense, K, dropped, ablation.hierarchical, trace)
            if want_stages:
                stage_depths.append(self._depth(self.stage_heads[i], z, F.avg_pool2d(prior, spec.stride), trace))
            if trace is not None:
                full = F.interpolate(stage_depths[-1], size=image.shape[-2:], mode="bilinear", align_corners=False)
                trace.depth = full[..., :h, :w]
                stage_traces.append(trace)
            z = self.upsamples[i](z, x_rgb[level])

        depth = self._depth(self.output_head, z, prior)[..., :h, :w]
        trace = ChadetTrace(depth, quasi_dense[..., :h, :w], stage_traces) if want_trace else None
        return Intermediates(depth, stage_depths, trace)
