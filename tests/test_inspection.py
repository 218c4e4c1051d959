"""summarize_trace's index arithmetic (window grid -> feature map, the query pixels' windows) and
the heads' direct contributions read from a trace."""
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


def test_each_query_pixels_weights_and_window_box_are_its_windows():
    trace, attention = _trace()
    # Input pixel (u, v) = (21, 9) at stride 4 is feature pixel (x, y) = (5, 2): window (1, 2), token 1.
    # A pixel beyond the map (the input's own padding) is clamped to the last feature pixel (6, 4):
    # window (2, 3), token (4 % 2) * 2 + 6 % 2 = 0.
    stage = summarize_trace(trace, query_pixels=[(21, 9), (10_000, 10_000)])[0]
    weights = stage.heads[0].query_weights
    assert weights.shape == (2, 2, 2)
    np.testing.assert_array_equal(weights[0], attention[1, 2, 1].reshape(2, 2).numpy())
    np.testing.assert_array_equal(weights[1], attention[2, 3, 0].reshape(2, 2).numpy())
    # Windows of 2 feature pixels at stride 4 span 8 input pixels; the image is 20x28.
    assert stage.query_windows == [(16, 8, 24, 16), (24, 16, 28, 20)]
    assert summarize_trace(trace)[0].heads[0].query_weights.shape == (0, 2, 2)


def test_direct_contributions_are_each_heads_share_of_its_stages_depth(untrained_chadet):
    """Zeroing a head's columns of the stage's output projection removes exactly its own term
    (the chain, which feeds the head's output before the projection, is untouched): the stage
    depth then moves by the head's direct contribution."""
    import copy

    from chadet_core.inference.inspection import direct_contributions
    from chadet_core.model.inputs import synthetic_inputs

    model = untrained_chadet()
    image, sparse, K = synthetic_inputs(1, 64, 96)
    trace = model.inspect(image, sparse, K)
    changes = direct_contributions(model, trace)
    assert set(changes) == {(s.index, h) for s in model.config.decoder_stages for h in range(s.heads)}
    for stage, head in [(0, 0), (1, 3), (3, 1)]:
        cut = copy.deepcopy(model)
        attention = cut.stages[stage].attention
        with torch.no_grad():
            attention.project.weight[:, head * attention.head_dim:(head + 1) * attention.head_dim] = 0
        moved = (cut.inspect(image, sparse, K).stages[stage].depth - trace.stages[stage].depth)[0, 0].numpy()
        assert np.abs(moved).max() > 1e-3
        np.testing.assert_allclose(changes[(stage, head)], moved, atol=1e-4 * np.abs(moved).max())
