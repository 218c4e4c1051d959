"""Cross-hierarchical attention (paper eq. 6-7): windowed cross-attention split into heads,
each head's output added to the next head's key/value input."""
from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from chadet_core.model.trace import HeadTrace, StageTrace
from chadet_core.model.windows import key_padding_bias, pad_to_windows, partition, reverse


@dataclass(frozen=True)
class HeadAblation:
    """Knock-outs for inspecting what the heads contribute.

    Attributes:
        dropped: (stage, head) pairs whose CrossAtt^i is replaced by zeros (in the concatenation
            and in the chain); stage 0 is the coarsest decoder stage.
        hierarchical: False cuts the chain, so head i sees only X_RGBD^i (late fusion).
    """

    dropped: frozenset[tuple[int, int]] = frozenset()
    hierarchical: bool = True


class CrossHierarchicalAttention(nn.Module):
    """Q from one feature, K/V from the other plus the previous head's output, in windows.

    With `query="depth"`: Q^i = W_Q^i X_depth^i, K^i/V^i = W_{K,V}^i (X_RGBD^i + CrossAtt^{i-1}),
    CrossAtt^i = W_O^i softmax(Q^i K^i^T / sqrt(d_k)) V^i (W_O^i brings d_v back to d_c so the
    next head can add it); the heads are concatenated and projected by a 1x1 conv.

    Shapes: x_rgbd, x_depth (B, C, H, W) -> (B, C, H, W).
    """

    def __init__(self, channels: int, heads: int, window: int, qk_dim: int, v_dim: int, query: str = "depth") -> None:
        super().__init__()
        self.heads, self.window, self.query = heads, window, query
        self.head_dim = channels // heads
        self.scale = qk_dim ** -0.5
        # Queries do not depend on the chain, so all heads' projections run as one grouped conv.
        self.to_q = nn.Conv2d(channels, heads * qk_dim, 1, groups=heads)
        self.to_k = nn.ModuleList(nn.Linear(self.head_dim, qk_dim) for _ in range(heads))
        self.to_v = nn.ModuleList(nn.Linear(self.head_dim, v_dim) for _ in range(heads))
        self.to_head = nn.ModuleList(nn.Linear(v_dim, self.head_dim) for _ in range(heads))
        self.project = nn.Conv2d(channels, channels, 1)

    def forward(
        self,
        x_rgbd: torch.Tensor,
        x_depth: torch.Tensor,
        dropped: frozenset[int] = frozenset(),
        hierarchical: bool = True,
        trace: StageTrace | None = None,
    ) -> torch.Tensor:
        b, c, h, w = x_rgbd.shape
        query_source, memory = (x_depth, x_rgbd) if self.query == "depth" else (x_rgbd, x_depth)
        q = self.to_q(pad_to_windows(query_source, self.window))
        hp, wp = q.shape[-2:]
        q = partition(q, self.window).unflatten(-1, (self.heads, -1))             # (T, N, n, d_qk)
        memory = partition(pad_to_windows(memory, self.window), self.window)
        memory = memory.unflatten(-1, (self.heads, self.head_dim))                 # (T, N, n, d_c)
        bias = key_padding_bias(h, w, self.window, x_rgbd.device, x_rgbd.dtype)
        if bias is not None:
            bias = bias.expand(b, -1, -1, -1).reshape(-1, 1, bias.shape[-1])       # (T, 1, N)

        outputs: list[torch.Tensor] = []
        previous = None
        for i in range(self.heads):
            source = memory[:, :, i]
            if hierarchical and previous is not None:
                source = source + previous
            k = self.to_k[i](source)
            v = self.to_v[i](source)
            # Batched matmuls rather than scaled_dot_product_attention, whose CPU kernel's per-window
            # overhead made it 2x slower on 4-16 tokens a window (20.6 against 10.1 ms on the finest
            # stage's 26,752 windows at 1216x352, 2 threads); the softmax runs over the keys as dim 1
            # of (T, N_k, N_q), since over a last dim of 4 it took 5.6 ms there against 2.4.
            logits = k @ q[:, :, i].transpose(1, 2) * self.scale                  # (T, N_k, N_q)
            probs = torch.softmax(logits if bias is None else logits + bias.transpose(1, 2), dim=1).transpose(1, 2)
            attended = probs @ v                                                    # (T, N_q, d_v)
            out = self.to_head[i](attended)                                         # (T, N, d_c)
            if i in dropped:
                out = torch.zeros_like(out)
            if trace is not None:
                n_tok = probs.shape[-1]
                trace.heads.append(HeadTrace(
                    attention=probs.reshape(b, hp // self.window, wp // self.window, n_tok, n_tok),
                    output=reverse(out, self.window, b, hp, wp)[..., :h, :w],
                ))
            outputs.append(out)
            previous = out
        fused = reverse(torch.cat(outputs, dim=-1), self.window, b, hp, wp)[..., :h, :w]
        return self.project(fused)
