"""The weights the project ships: they load, are the networks the model card describes, say
which training signal they used, and complete a held-out frame of their world."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from chadet_core.data.synthetic import SyntheticWorld
from chadet_core.inference.predictor import Predictor, load_depth_model, shipped_weights
from chadet_core.inference.weights import WEIGHTS_FORMAT, read_weights_metadata
from chadet_core.model import ChadetConfig


# Frames at the worlds' aspect ratios (KITTI's 3.5:1, VGA's 4:3), large enough to hold the scene's
# structure (at 64x96 the street network is no better than an untrained one).
@pytest.mark.parametrize("domain,preset,world,size", [("street", "outdoor", "street", (128, 416)),
                                                      ("room", "indoor", "room", (120, 160))])
def test_shipped_weights_load_and_complete_a_held_out_frame(domain, preset, world, size):
    path = shipped_weights(domain)
    meta = read_weights_metadata(path)
    assert meta["info"]["train_config"]["supervision"] == "gt"           # the model card's signal
    assert meta["info"]["step"] > 0 and meta["info"]["wall_time_s"] > 0
    model, name = load_depth_model(None, domain)
    assert model.config == ChadetConfig.for_domain(preset)
    assert 1_000_000 <= sum(p.numel() for p in model.parameters()) <= 1_250_000
    frame = SyntheticWorld(world, 1_000_005, *size).render_sequence(1)[0]
    torch.manual_seed(0)
    depth = Predictor(model, name).predict(frame).depth
    cfg = model.config
    assert depth.shape == frame.size and np.isfinite(depth).all()
    assert cfg.min_depth < depth.min() and depth.max() < cfg.max_depth
    valid = frame.gt_depth > 0
    # Near the truth: median relative error 0.57 % (street, release 5) and 0.16 % (room) when
    # measured; an untrained network of the same config is at 1.5 % and 2.3 % on these frames.
    assert np.median(np.abs(depth - frame.gt_depth)[valid] / frame.gt_depth[valid]) < 0.01
    assert WEIGHTS_FORMAT == "chadet-weights-v2"
