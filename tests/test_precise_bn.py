"""PreciseBN: BatchNorm statistics recomputed over given batches under fixed weights."""
from __future__ import annotations

import torch
from torch import nn

from chadet_core.training.precise_bn import recalibrate_batchnorm


def test_statistics_become_the_mean_over_the_batches_and_weights_stay():
    torch.manual_seed(0)
    net = nn.Sequential(nn.Conv2d(2, 3, 1), nn.BatchNorm2d(3))
    net[1].running_mean.fill_(5.0)               # a stale exponential average
    weights = {k: v.clone() for k, v in net.state_dict().items() if "running" not in k and "num_batches" not in k}
    batches = [(torch.randn(4, 2, 5, 6) * 3 + 1,) for _ in range(3)]
    assert recalibrate_batchnorm(net, batches)
    with torch.no_grad():
        features = torch.cat([net[0](x) for (x,) in batches])
    # Equal batches: the mean of the batch means is the mean over all of them.
    torch.testing.assert_close(net[1].running_mean, features.mean(dim=(0, 2, 3)))
    per_batch_var = torch.stack([net[0](x).var(dim=(0, 2, 3)) for (x,) in batches]).mean(0).detach()
    torch.testing.assert_close(net[1].running_var, per_batch_var)
    assert not net.training and net[1].momentum == 0.1
    assert all(torch.equal(net.state_dict()[k], v) for k, v in weights.items())


def test_a_network_without_batchnorm_is_left_alone():
    net = nn.Sequential(nn.Conv2d(2, 3, 1), nn.GroupNorm(1, 3)).train()
    assert not recalibrate_batchnorm(net, [(torch.randn(1, 2, 4, 4),)])
    assert net.training
