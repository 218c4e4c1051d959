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
from chadet_core.model.config import RELEASE9_NETWORK


# The street network at the resolution it was mostly trained at (KITTI's 375x1242; the model card
# shows how it does at a third and half of it); the room one at a quarter of VGA, where it still
# is better than its prior.
@pytest.mark.parametrize("domain,preset,world,size", [("street", "outdoor", "street", (375, 1242)),
                                                      ("room", "indoor", "room", (120, 160))])
def test_shipped_weights_load_and_complete_a_held_out_frame(domain, preset, world, size):
    path = shipped_weights(domain)
    meta = read_weights_metadata(path)
    assert meta["info"]["train_config"]["supervision"] == "gt"           # the model card's signal
    assert meta["info"]["step"] > 0 and meta["info"]["wall_time_s"] > 0
    model, name = load_depth_model(None, domain)
    assert model.config == ChadetConfig.for_domain(preset, **RELEASE9_NETWORK)     # not yet the default network
    assert 1_000_000 <= sum(p.numel() for p in model.parameters()) <= 1_250_000
    frame = SyntheticWorld(world, 1_000_005, *size).render_sequence(1)[0]
    torch.manual_seed(0)
    depth = Predictor(model, name).predict(frame).depth
    cfg = model.config
    assert depth.shape == frame.size and np.isfinite(depth).all()
    assert cfg.min_depth < depth.min() and depth.max() < cfg.max_depth
    valid = frame.gt_depth > 0
    # Near the truth: median relative error 0.56 % (street, release 8) and 0.19 % (room, release 9) when
    # measured.
    assert np.median(np.abs(depth - frame.gt_depth)[valid] / frame.gt_depth[valid]) < 0.01
    assert WEIGHTS_FORMAT == "chadet-weights-v2"
