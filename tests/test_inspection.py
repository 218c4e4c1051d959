"""summarize_trace's index arithmetic: window grid -> feature map, and the query pixel's window."""
from __future__ import annotations

import numpy as np
import torch

from chadet_core.inference.inspection import summarize_trace
from chadet_core.model.trace import ChadetTrace, HeadTrace, StageTrace


def _trace(h: int = 5, w: int = 7, window: int = 2, stride: int = 4) -> tuple[ChadetTrace, torch.Tensor]:
    """One stage whose feature map (h, w) is padded to whole windows; attention[r, c, q, k] is a
    number that names its own indices."""
    n_h, n_w, n = -(-h // window), -(-w // window), window ** 2
    r, c, q, k = torch.meshgrid(*(torch.arange(s, dtype=torch.float32) for s in (n_h, n_w, n, n)), indexing="ij")
    attention = (1000 * r + 100 * c + 10 * q + k)[None]                 # (1, nWh, nWw, N, N)
    stage = StageTrace(stride, window, (h, w), [HeadTrace(attention, torch.ones(1, 3, h, w))],
                       depth=torch.zeros(1, 1, h * stride, w * stride))
    return ChadetTrace(torch.zeros(1, 1, h * stride, w * stride), torch.zeros(1, 1, h * stride, w * stride), [stage]), attention[0]


def test_per_token_maps_put_each_windows_tokens_where_they_are():
    trace, attention = _trace()
    head = summarize_trace(trace)[0].heads[0]
    assert head.max_weight.shape == (5, 7)                              # window padding cropped
    for y in range(5):
        for x in range(7):
            q = (y % 2) * 2 + x % 2                                     # row-major inside a window
            assert head.max_weight[y, x] == attention[y // 2, x // 2, q].max()
    np.testing.assert_allclose(head.output_norm, np.sqrt(3.0))


def test_the_query_pixels_weights_fill_its_window_only():
    trace, attention = _trace()
    # Input pixel (u, v) = (21, 9) at stride 4 is feature pixel (x, y) = (5, 2): window (1, 2), token 1.
    weights = summarize_trace(trace, query_pixel=(21, 9))[0].heads[0].query_weights
    expected = np.zeros((5, 7), np.float32)
    expected[2:4, 4:6] = attention[1, 2, 1].reshape(2, 2).numpy()
    np.testing.assert_array_equal(weights, expected)
    # A pixel beyond the map (the input's own padding) is clamped to the last feature pixel.
    corner = summarize_trace(trace, query_pixel=(10_000, 10_000))[0].heads[0].query_weights
    last = (4 % 2) * 2 + 6 % 2
    assert corner[4, 6] == attention[2, 3, last, 0] and corner[:4].sum() == 0
