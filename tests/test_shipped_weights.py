"""The weights the project ships: they load, are the networks the model card describes, say
which training signal they used, and complete a held-out frame of their world."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from chadet_core.inference.weights import WEIGHTS_FORMAT, read_weights_metadata
from chadet_core.data.synthetic import SyntheticWorld
from chadet_core.inference.predictor import Predictor, load_depth_model, shipped_weights
from chadet_core.model import ChadetConfig


@pytest.mark.parametrize("domain,preset,world", [("street", "outdoor", "street"), ("room", "indoor", "room")])
def test_shipped_weights_load_and_complete_a_held_out_frame(domain, preset, world):
    path = shipped_weights(domain)
    meta = read_weights_metadata(path)
    assert meta["info"]["train_config"]["supervision"] == "gt"           # the model card's signal
    assert meta["info"]["step"] > 0 and meta["info"]["wall_time_s"] > 0
    model, name = load_depth_model(None, domain)
    assert model.config == ChadetConfig.for_domain(preset)
    assert 1_000_000 <= sum(p.numel() for p in model.parameters()) <= 1_250_000
    frame = SyntheticWorld(world, 1_000_005, 64, 96).render_sequence(1)[0]
    torch.manual_seed(0)
    depth = Predictor(model, name).predict(frame).depth
    cfg = model.config
    assert depth.shape == frame.size and np.isfinite(depth).all()
    assert cfg.min_depth < depth.min() and depth.max() < cfg.max_depth
    valid = frame.gt_depth > 0
    # Near the truth: median relative error 1.4 % (street) and 0.3 % (room) when measured; an
    # untrained network of the same config is at 3.5 % and 4.9 % on these frames.
    assert np.median(np.abs(depth - frame.gt_depth)[valid] / frame.gt_depth[valid]) < 0.02
    assert WEIGHTS_FORMAT == "chadet-weights-v2"
