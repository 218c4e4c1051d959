"""The weights the project ships: they hold the network `ChadetConfig.for_domain` builds, say which
training signal they used, and on held-out frames of their world beat their own prior (pull-push)
by a clear margin, through what their output head learned."""
from __future__ import annotations

import copy

import numpy as np
import pytest
import torch

from chadet_core.data.sources import synthetic_frames
from chadet_core.data.synthetic.world import HELD_OUT_SEEDS
from chadet_core.evaluation.metrics import compute_metrics, eval_range
from chadet_core.inference.predictor import Predictor, shipped_weights
from chadet_core.inference.weights import load_weights, read_weights_metadata
from chadet_core.model import ChadetConfig

from chadet_core.baselines import make_baseline
from chadet_core.training.train import TrainConfig

pytestmark = pytest.mark.usefixtures("one_torch_thread")

#: (weights, ChadetConfig domain, dataset, held-out seeds, crop) per shipped file. Native-size
#: frames (the sensors' density the networks were trained at), cropped to keep the test fast: the
#: street's full height (the network's lead over pull-push is above the LiDAR's top beam, where
#: there is no point; a crop of the LiDAR rows alone is pull-push's ground) at a third of its
#: width, the room's centre quarter.
WORLDS = {
    "street": ("outdoor", "synthetic-street", (1_000_000, 1_000_001, 1_000_002), (352, 416)),
    "room": ("indoor", "synthetic-room", (1_000_000, 1_000_001, 1_000_002, 1_000_003), (240, 320)),
}
#: The shipped RMSE must be at least this much lower than pull-push's. Measured (release 10 files,
#: 1 thread): street 4.66 m against pull-push's 5.96 m (x0.782), room 147 mm against 218 mm (x0.674).
BELOW_PULL_PUSH = 0.90
#: Zeroing the output head must raise the RMSE by more than this factor (the model card's bound on
#: the test set). Measured: x1.270 (street), x1.483 (room).
ZEROED_HEAD_RAISES = 1.10


@pytest.fixture(scope="module")
def held_out():
    """`held_out(domain) -> frames`: the held-out frames of the domain's world, rendered once."""
    cache: dict[str, list] = {}

    def frames(domain: str) -> list:
        if domain not in cache:
            _, dataset, seeds, crop = WORLDS[domain]
            assert all(seed in HELD_OUT_SEEDS for seed in seeds)       # never a training world
            rendered = synthetic_frames(dataset, seeds, 1, with_neighbours=False)
            crop_to = (lambda f: f.crop_bottom_center(*crop)) if domain == "street" else (lambda f: f.crop_center(*crop))
            cache[domain] = [crop_to(f) for f in rendered]
        return cache[domain]

    return frames


def _depths(model: torch.nn.Module, frames: list) -> list[np.ndarray]:
    predictor = Predictor(model, "model")
    return [predictor.predict(f).depth for f in frames]


def _rmse(depths: list[np.ndarray], frames: list, dataset: str) -> float:
    """RMSE (mm) per frame under the dataset's evaluation range, averaged over the frames (the
    evaluation protocol)."""
    return float(np.mean([compute_metrics(d, f.gt_depth, *eval_range(dataset))["RMSE"] for d, f in zip(depths, frames)]))


@pytest.mark.parametrize("domain", list(WORLDS))
def test_shipped_weights_hold_the_domains_network_and_their_training_signal(domain):
    preset = WORLDS[domain][0]
    path = shipped_weights(domain)
    meta = read_weights_metadata(path)
    assert meta["info"]["train_config"]["supervision"] == "gt"           # the model card's signal
    assert meta["info"]["step"] > 0 and meta["info"]["wall_time_s"] > 0
    model = load_weights(path)
    assert meta["network"] == "chadet"
    assert ChadetConfig.for_domain(preset).same_network(model.config), model.config
    assert TrainConfig(domain=preset).model_config().same_network(model.config)     # what `train` builds
    if preset == "outdoor":
        assert ChadetConfig().same_network(model.config)
    assert 1_000_000 <= sum(p.numel() for p in model.parameters()) <= 1_250_000


@pytest.mark.parametrize("domain", list(WORLDS))
def test_shipped_weights_beat_pull_push_and_need_their_output_head(domain, held_out):
    _, dataset, _, _ = WORLDS[domain]
    frames = held_out(domain)
    model = load_weights(shipped_weights(domain))
    depths = _depths(model, frames)
    for depth, frame in zip(depths, frames):
        assert depth.shape == frame.size and np.isfinite(depth).all()
        assert model.config.min_depth <= depth.min() and depth.max() <= model.config.max_depth

    shipped = _rmse(depths, frames, dataset)
    pull_push = _rmse(_depths(make_baseline("pullpush", dataset), frames), frames, dataset)
    assert shipped < BELOW_PULL_PUSH * pull_push, (shipped, pull_push)

    zeroed = copy.deepcopy(model)
    with torch.no_grad():
        zeroed.output_head.weight.zero_()
        zeroed.output_head.bias.zero_()
    without_head = _rmse(_depths(zeroed, frames), frames, dataset)
    assert without_head > ZEROED_HEAD_RAISES * shipped, (without_head, shipped)
