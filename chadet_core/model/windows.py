"""Non-overlapping window partition of feature maps into token sequences, and back."""
from __future__ import annotations

from functools import lru_cache

import torch
import torch.nn.functional as F


def pad_to_windows(x: torch.Tensor, window: int) -> torch.Tensor:
    """Zero-pad (B, C, H, W) on the bottom / right to multiples of `window`."""
    h, w = x.shape[-2:]
    ph, pw = -h % window, -w % window
    return F.pad(x, (0, pw, 0, ph)) if ph or pw else x


def partition(x: torch.Tensor, window: int) -> torch.Tensor:
    """(B, C, H, W) with H, W multiples of `window` -> (B * nWh * nWw, window**2, C) tokens.

    Windows are ordered row-major (batch, window row, window col), tokens row-major inside.
    """
    b, c, h, w = x.shape
    x = x.reshape(b, c, h // window, window, w // window, window)
    return x.permute(0, 2, 4, 3, 5, 1).reshape(-1, window * window, c)


def reverse(tokens: torch.Tensor, window: int, batch: int, height: int, width: int) -> torch.Tensor:
    """Inverse of `partition`: (B * nWh * nWw, window**2, C) -> (B, C, H, W)."""
    c = tokens.shape[-1]
    x = tokens.reshape(batch, height // window, width // window, window, window, c)
    return x.permute(0, 5, 1, 3, 2, 4).reshape(batch, c, height, width)


def key_padding_bias(height: int, width: int, window: int, device: torch.device, dtype: torch.dtype) -> torch.Tensor | None:
    """Additive attention bias that hides zero-padded keys: (nWh * nWw, 1, window**2) or None.

    `height`, `width` are the feature size before padding; None when no padding is needed.
    """
    return _padding_bias(height, width, window, torch.device(device), dtype)


@lru_cache(maxsize=64)
def _padding_bias(height: int, width: int, window: int, device: torch.device, dtype: torch.dtype) -> torch.Tensor | None:
    if height % window == 0 and width % window == 0:
        return None
    valid = torch.ones(1, 1, height, width, device=device, dtype=dtype)
    valid = pad_to_windows(valid, window)
    tokens = partition(valid, window)[..., 0]  # (nW, N)
    bias = torch.zeros_like(tokens).masked_fill(tokens == 0, float("-inf"))
    return bias.unsqueeze(1)
