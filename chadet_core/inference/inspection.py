"""Per-pixel summaries of a `ChadetTrace` for display: what each head looked at and produced."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from chadet_core.model.trace import ChadetTrace


@dataclass
class HeadSummary:
    """One head, as (h_k, w_k) float32 maps at its stage's feature resolution.

    Attributes:
        max_weight: the largest attention weight of each query pixel (1 = looks at one key).
        entropy: attention entropy per query pixel, divided by log(window**2) (1 = uniform).
        query_weights: weights of the query pixel over its window's keys, 0 elsewhere; None when
            no query pixel was chosen.
        output_norm: L2 norm over channels of CrossAtt^i.
    """

    max_weight: np.ndarray
    entropy: np.ndarray
    output_norm: np.ndarray
    query_weights: np.ndarray | None = None


@dataclass
class StageSummary:
    stride: int
    window: int
    depth: np.ndarray                              # (H, W) metres, upsampled to the input
    heads: list[HeadSummary] = field(default_factory=list)


def _tokens_to_map(values: torch.Tensor, height: int, width: int) -> np.ndarray:
    """(nWh, nWw, N) per-token values -> (height, width) map (the windows' padding cropped)."""
    n_h, n_w, n = values.shape
    w = int(round(n ** 0.5))
    grid = values.reshape(n_h, n_w, w, w).permute(0, 2, 1, 3).reshape(n_h * w, n_w * w)
    return grid[:height, :width].float().cpu().numpy()


def summarize_trace(trace: ChadetTrace, query_pixel: tuple[int, int] | None = None, batch_index: int = 0) -> list[StageSummary]:
    """Summaries of every stage and head of one batch element, coarsest stage first.

    Args:
        query_pixel: (u, v) in input pixels whose attention weights to extract.
    """
    stages = []
    for stage in trace.stages:
        h, w = stage.size
        summary = StageSummary(stage.stride, stage.window, stage.depth[batch_index, 0].float().cpu().numpy())
        n = stage.window ** 2
        for head in stage.heads:
            att = head.attention[batch_index]                              # (nWh, nWw, N, N)
            entropy = -(att * torch.log(att.clamp(min=1e-12))).sum(-1) / np.log(n)
            query_weights = None
            if query_pixel is not None:
                u = min(query_pixel[0] // stage.stride, w - 1)
                v = min(query_pixel[1] // stage.stride, h - 1)
                r, c = v // stage.window, u // stage.window
                q = (v % stage.window) * stage.window + (u % stage.window)
                weights = torch.zeros(att.shape[:3])
                weights[r, c] = att[r, c, q].cpu()
                query_weights = _tokens_to_map(weights, h, w)
            summary.heads.append(HeadSummary(
                max_weight=_tokens_to_map(att.amax(-1), h, w),
                entropy=_tokens_to_map(entropy, h, w),
                # Not .norm(dim=0): on this strided (window-reversed) view it is ~15x slower.
                output_norm=head.output[batch_index].square().sum(0).sqrt().float().cpu().numpy(),
                query_weights=query_weights,
            ))
        stages.append(summary)
    return stages
