"""What `Chadet.inspect` returns: the internals a reviewer wants to see, per stage and head."""
from __future__ import annotations

from dataclasses import dataclass, field

import torch


@dataclass
class HeadTrace:
    """One attention head of one decoder stage.

    Attributes:
        attention: (B, nWh, nWw, N, N) softmax probabilities for the window at (row, col) of the
            window grid over the padded feature map; N = window**2 tokens, row-major inside a
            window; [..., q, :] are query q's weights over the keys and sum to 1 (padded keys
            get 0).
        output: (B, C_head, H_k, W_k) CrossAtt^i brought back to the head's width.
    """

    attention: torch.Tensor
    output: torch.Tensor


@dataclass
class StageTrace:
    """One decoder stage (coarsest first).

    Attributes:
        stride: feature stride w.r.t. the input (16, 8, 4, 2 by default).
        window: attention window size in feature pixels.
        size: (H_k, W_k) feature size before window padding.
        heads: HeadTrace per head, in chain order.
        depth: (B, 1, H, W) this stage's depth estimate, upsampled to the input size, metres.
        logits: (B, 1, H_pad / stride, W_pad / stride) the stage head's logits plus the prior, at
            the stage's resolution over the padded input (`sigmoid_to_depth` of them is its depth).
    """

    stride: int
    window: int
    size: tuple[int, int]
    heads: list[HeadTrace] = field(default_factory=list)
    depth: torch.Tensor | None = None
    logits: torch.Tensor | None = None


@dataclass
class ChadetTrace:
    """Everything `inspect` records.

    Attributes:
        depth: (B, 1, H, W) final prediction, metres.
        quasi_dense: (B, 1, H, W) sparse-to-dense map, metres (0 where no point is near).
        stages: StageTrace per decoder stage, coarsest first.
    """

    depth: torch.Tensor
    quasi_dense: torch.Tensor
    stages: list[StageTrace] = field(default_factory=list)
