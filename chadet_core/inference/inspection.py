"""Per-pixel summaries of a `ChadetTrace` for display: what each head looked at, produced and
added to its stage's depth."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
import torch
import torch.nn.functional as F

from chadet_core.model import Chadet
from chadet_core.model.chadet import sigmoid_to_depth
from chadet_core.model.trace import ChadetTrace, StageTrace


@dataclass
class HeadSummary:
    """One head, as (h_k, w_k) float32 maps at its stage's feature resolution.

    Attributes:
        max_weight: the largest attention weight of each query pixel (1 = looks at one key).
        entropy: attention entropy per query pixel, divided by log(window**2) (1 = uniform).
        output_norm: L2 norm over channels of CrossAtt^i.
        query_weights: (Q, window, window) the weights of each query pixel over its window's
            keys, row-major as the window lies on the feature map (padded keys 0); (0, w, w)
            without query pixels.
    """

    max_weight: np.ndarray
    entropy: np.ndarray
    output_norm: np.ndarray
    query_weights: np.ndarray


@dataclass
class StageSummary:
    """One decoder stage. `query_windows`: per query pixel, the input-pixel box (x0, y0, x1, y1;
    x1, y1 exclusive, clipped to the image) of the attention window its weights cover."""

    stride: int
    window: int
    depth: np.ndarray                              # (H, W) metres, upsampled to the input
    heads: list[HeadSummary] = field(default_factory=list)
    query_windows: list[tuple[int, int, int, int]] = field(default_factory=list)


def _tokens_to_map(values: torch.Tensor, height: int, width: int) -> np.ndarray:
    """(nWh, nWw, N) per-token values -> (height, width) map (the windows' padding cropped)."""
    n_h, n_w, n = values.shape
    w = int(round(n ** 0.5))
    grid = values.reshape(n_h, n_w, w, w).permute(0, 2, 1, 3).reshape(n_h * w, n_w * w)
    return grid[:height, :width].float().cpu().numpy()


def _query_token(pixel: tuple[int, int], stage: StageTrace) -> tuple[int, int, int]:
    """(window row, window column, token) of input pixel (u, v) at `stage`; a pixel beyond the
    feature map (the input's own padding) is clamped to its last feature pixel."""
    h, w = stage.size
    u = min(pixel[0] // stage.stride, w - 1)
    v = min(pixel[1] // stage.stride, h - 1)
    return v // stage.window, u // stage.window, (v % stage.window) * stage.window + (u % stage.window)


def summarize_trace(trace: ChadetTrace, query_pixels: Sequence[tuple[int, int]] = (),
                    batch_index: int = 0) -> list[StageSummary]:
    """Summaries of every stage and head of one batch element, coarsest stage first.

    Args:
        query_pixels: (u, v) input pixels whose attention weights to extract.
    """
    image_h, image_w = trace.depth.shape[-2:]
    stages = []
    for stage in trace.stages:
        h, w = stage.size
        summary = StageSummary(stage.stride, stage.window, stage.depth[batch_index, 0].float().cpu().numpy())
        tokens = [_query_token(p, stage) for p in query_pixels]
        span = stage.window * stage.stride
        summary.query_windows = [(c * span, r * span, min((c + 1) * span, image_w), min((r + 1) * span, image_h))
                                 for r, c, _ in tokens]
        n = stage.window ** 2
        for head in stage.heads:
            att = head.attention[batch_index]                              # (nWh, nWw, N, N)
            entropy = -(att * torch.log(att.clamp(min=1e-12))).sum(-1) / np.log(n)
            weights = torch.stack([att[r, c, q] for r, c, q in tokens]) if tokens else att.new_zeros(0, n)
            summary.heads.append(HeadSummary(
                max_weight=_tokens_to_map(att.amax(-1), h, w),
                entropy=_tokens_to_map(entropy, h, w),
                # Not .norm(dim=0): on this strided (window-reversed) view it is ~15x slower.
                output_norm=head.output[batch_index].square().sum(0).sqrt().float().cpu().numpy(),
                query_weights=weights.reshape(-1, stage.window, stage.window).float().cpu().numpy(),
            ))
        stages.append(summary)
    return stages


@torch.no_grad()
def direct_contributions(model: Chadet, trace: ChadetTrace, batch_index: int = 0) -> dict[tuple[int, int], np.ndarray]:
    """What each head's own term adds to its stage's depth map: the stage's depth without the
    head's share of the output projection, minus its depth, upsampled (bilinear, as the stage
    depth itself) to the input. Read from the trace, without another forward: the stage's
    logits are linear in each head's output (Z_k = X_RGBD + W_P [CrossAtt^1 .. CrossAtt^n], then
    the 1x1 stage head), so a head's share is exact. It leaves out what the head fed the heads
    after it and the finer stages; a knock-out (`HeadAblation`) removes that too, at one forward
    per head.

    Returns: {(stage, head): (H, W) float32 metres}, stage 0 the coarsest.
    """
    cfg = model.config
    image_h, image_w = trace.depth.shape[-2:]
    changes = {}
    for spec, stage in zip(cfg.decoder_stages, trace.stages):
        if stage.logits is None:
            raise ValueError("the trace has no stage logits: record it with Chadet.inspect")
        attention = model.stages[spec.index].attention
        # (C,): the stage head's weight through the projection, per concatenated channel.
        readout = model.stage_heads[spec.index].weight[0, :, 0, 0].float() @ attention.project.weight[:, :, 0, 0].float()
        logits = stage.logits[batch_index:batch_index + 1].float()       # (1, 1, h, w)
        depth = sigmoid_to_depth(logits, cfg.min_depth, cfg.max_depth)
        padded = (logits.shape[-2] * stage.stride, logits.shape[-1] * stage.stride)
        for i, head in enumerate(stage.heads):
            share = readout[i * attention.head_dim:(i + 1) * attention.head_dim]
            term = torch.einsum("c,chw->hw", share, head.output[batch_index].float())
            without = sigmoid_to_depth(logits - term, cfg.min_depth, cfg.max_depth)
            full = F.interpolate(without - depth, size=padded, mode="bilinear", align_corners=False)
            changes[(spec.index, i)] = full[0, 0, :image_h, :image_w].cpu().numpy()
    return changes
