"""BatchNorm statistics recomputed under the final weights (PreciseBN)."""
from __future__ import annotations

from collections.abc import Iterable

import torch
from torch import nn


def recalibrate_batchnorm(net: nn.Module, batches: Iterable[tuple[torch.Tensor, ...]]) -> bool:
    """Replace every BatchNorm's running statistics by their mean over `batches` (each the
    network's positional inputs), computed under the final weights in train mode without a
    gradient, and leave `net` in eval mode (PreciseBN; Wu and Johnson 2021, "Rethinking 'Batch'
    in BatchNorm"). Training leaves an exponential average (momentum 0.1) of about the last 10
    steps, taken while the weights still moved; on 4-frame batches that average is noisy.

    Weights are not changed. Returns False, and changes nothing, when `net` has no BatchNorm.
    """
    norms = [m for m in net.modules() if isinstance(m, nn.modules.batchnorm._BatchNorm)]
    if not norms:
        return False
    momenta = [norm.momentum for norm in norms]
    for norm in norms:
        norm.reset_running_stats()
        norm.momentum = None                     # None: a cumulative average over the batches
    net.train()
    with torch.no_grad():
        for inputs in batches:
            net(*inputs)
    for norm, momentum in zip(norms, momenta):
        norm.momentum = momentum
    net.eval()
    return True
