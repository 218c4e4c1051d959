"""The CHADET network: depthwise encoders, sparse-to-dense, transformer decoder, depth head."""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from chadet_core.model.attention import HeadAblation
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
        coarse_to_fine = list(reversed(range(config.num_stages)))
        self.stages = nn.ModuleList()
        self.upsamples = nn.ModuleList()
        self.stage_heads = nn.ModuleList()
        for k in coarse_to_fine:
            _, qk_dim, v_dim = config.head_dims(k)
            self.stages.append(DecoderStage(widths[k], config.heads[k], config.windows[k], qk_dim, v_dim,
                                            config.strides[k], config.max_depth, config.query))
            self.upsamples.append(Upsample(widths[k], widths[max(k - 1, 0)]))
            self.stage_heads.append(nn.Conv2d(widths[k], 1, 1))
        self._stage_index = coarse_to_fine
        self.output_head = nn.Conv2d(widths[0], 1, 3, 1, 1)
        for head in [self.output_head, *self.stage_heads]:
            if config.residual_to_quasi_dense:
                # Small corrections: the untrained network outputs nearly the quasi-dense map.
                # Not zero: the decoder's gradient flows through these weights, and zero-initialised
                # heads stayed below 0.01 over 1600 Adam steps, leaving the decoder untrained.
                with torch.no_grad():
                    head.weight.mul_(0.1)
                nn.init.zeros_(head.bias)
            else:
                # The geometric mean of the range (the middle in inverse depth) rather than
                # sigmoid(0), which sits near 2 * min_depth.
                start = depth_to_logit(math.sqrt(config.min_depth * config.max_depth), config.min_depth, config.max_depth)
                nn.init.constant_(head.bias, start)

    def forward(self, image: torch.Tensor, sparse: torch.Tensor, K: torch.Tensor,
                ablation: HeadAblation | None = None) -> torch.Tensor:
        return self._run(image, sparse, K, ablation)[0]

    def forward_with_stages(self, image: torch.Tensor, sparse: torch.Tensor, K: torch.Tensor) -> tuple[torch.Tensor, list[torch.Tensor]]:
        """Final depth and each decoder stage's depth at its own scale (coarsest first), for
        multi-scale training losses. Stage k's map is (B, 1, H_pad / stride_k, W_pad / stride_k)."""
        depth, stage_depths, _ = self._run(image, sparse, K, None, want_stages=True)
        return depth, stage_depths

    @torch.no_grad()
    def inspect(self, image: torch.Tensor, sparse: torch.Tensor, K: torch.Tensor,
                ablation: HeadAblation | None = None) -> ChadetTrace:
        """Run once and record attention probabilities, head outputs, stage depths and the
        sparse-to-dense map (see `ChadetTrace`). The plain `forward` records nothing."""
        depth, _, trace = self._run(image, sparse, K, ablation, want_stages=True, want_trace=True)
        return trace

    def _run(self, image, sparse, K, ablation, want_stages=False, want_trace=False):
        image, sparse, K = validate_inputs(image, sparse, K)
        ablation = ablation or HeadAblation()
        cfg = self.config
        h, w = image.shape[-2:]
        m = cfg.input_multiple
        ph, pw = padding_to_multiple(h, m), padding_to_multiple(w, m)
        # Exported sizes are symbolic: always pad there (a zero pad is a no-op) instead of branching.
        if torch.compiler.is_exporting() or ph or pw:
            image = F.pad(image, (0, pw, 0, ph), mode="replicate")
            sparse = F.pad(sparse, (0, pw, 0, ph))

        quasi_dense, sd_features = self.sparse_to_dense(sparse)
        if cfg.residual_to_quasi_dense:
            start = quasi_dense if self.sparse_to_dense.dense else fill_from_coarser(quasi_dense)
            prior = quasi_dense_logits(start, cfg.min_depth, cfg.max_depth)
        else:
            prior = torch.zeros_like(quasi_dense)
        x_rgb = self.rgb_encoder(image * 2.0 - 1.0)
        x_depth = self.depth_encoder(torch.cat([quasi_dense / cfg.max_depth, sd_features], dim=1))

        z = torch.zeros_like(x_rgb[-1])
        stage_depths, stage_traces = [], []
        for j, k in enumerate(self._stage_index):
            dropped = frozenset(head for stage, head in ablation.dropped if stage == j)
            trace = StageTrace(cfg.strides[k], cfg.windows[k], tuple(x_rgb[k].shape[-2:])) if want_trace else None
            z = self.stages[j](x_rgb[k], x_depth[k], z, quasi_dense, K, dropped, ablation.hierarchical, trace)
            if want_stages:
                stage_prior = F.avg_pool2d(prior, cfg.strides[k])
                stage_depths.append(sigmoid_to_depth(self.stage_heads[j](z) + stage_prior, cfg.min_depth, cfg.max_depth))
            if trace is not None:
                full = F.interpolate(stage_depths[-1], size=image.shape[-2:], mode="bilinear", align_corners=False)
                trace.depth = full[..., :h, :w]
                stage_traces.append(trace)
            z = self.upsamples[j](z, x_rgb[k])

        depth = sigmoid_to_depth(self.output_head(z) + prior, cfg.min_depth, cfg.max_depth)[..., :h, :w]
        trace = ChadetTrace(depth, quasi_dense[..., :h, :w], stage_traces) if want_trace else None
        return depth, stage_depths, trace
