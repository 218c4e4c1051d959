"""Non-overlapping window partition of feature maps into token sequences, and back."""
from __future__ import annotations

from functools import lru_cache

import torch
import torch.nn.functional as F


def pad_to_windows(x: torch.Tensor, window: int) -> torch.Tensor:
    """Zero-pad (B, C, H, W) on the bottom / right to multiples of `window`."""
    h, w = x.shape[-2:]
    ph, pw = padding_to_multiple(h, window), padding_to_multiple(w, window)
    # Exported sizes are symbolic: always pad there (a zero pad is a no-op) instead of branching.
    return F.pad(x, (0, pw, 0, ph)) if torch.compiler.is_exporting() or ph or pw else x


def padding_to_multiple(size: int, multiple: int) -> int:
    """How much to add to `size` to reach a multiple of `multiple` (i.e. -size % multiple).

    Written as ceil(size / multiple) * multiple - size: with symbolic export sizes the padded
    size is then visibly a multiple, which keeps the tracer's shape expressions and guards simple.
    """
    return (size + multiple - 1) // multiple * multiple - size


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
    Under export the sizes are symbolic (unhashable, undecidable), so the bias is always built,
    in the graph; it is all zeros where nothing was padded.
    """
    if torch.compiler.is_exporting():
        return _build_padding_bias(height, width, window, device, dtype)
    if height % window == 0 and width % window == 0:
        return None
    return _cached_padding_bias(height, width, window, torch.device(device), dtype)


def _build_padding_bias(height: int, width: int, window: int, device: torch.device, dtype: torch.dtype) -> torch.Tensor:
    valid = torch.ones(1, 1, height, width, device=device, dtype=dtype)
    valid = pad_to_windows(valid, window)
    tokens = partition(valid, window)[..., 0]  # (nW, N)
    bias = torch.zeros_like(tokens).masked_fill(tokens == 0, float("-inf"))
    return bias.unsqueeze(1)


_cached_padding_bias = lru_cache(maxsize=64)(_build_padding_bias)
