"""Gradient health: per module group, the RMS of the gradient after one backward.

A group whose gradient RMS sits near or below Adam's eps (1e-8) barely moves however long it
trains; that is how the decoder of the first releases stayed at its initialisation.
"""
from __future__ import annotations

import torch
from torch import nn

from chadet_core.training.losses import sparse_depth_loss

#: A group below this gradient RMS is starved: three orders of magnitude above Adam's eps, and
#: above every group of the un-normalised network of release 3, whose coarsest decoder stage
#: got 2.8e-10 and depth encoder 1.1e-9.
STARVED_BELOW = 1e-6


def parameter_groups(model: nn.Module) -> dict[str, list[nn.Parameter]]:
    """CHADET's parameters by module group, decoder stages named by stride (coarsest first):
    sparse_to_dense, rgb_encoder, depth_encoder, decoder_s16 ... decoder_s2, upsample_s16 ...
    upsample_s2, stage_heads, output_head."""
    cfg = model.config
    groups: dict[str, list[nn.Parameter]] = {
        "sparse_to_dense": list(model.sparse_to_dense.parameters()),
        "rgb_encoder": list(model.rgb_encoder.parameters()),
        "depth_encoder": list(model.depth_encoder.parameters()),
    }
    strides = [cfg.strides[k] for k in reversed(range(cfg.num_stages))]
    for stride, stage in zip(strides, model.stages):
        groups[f"decoder_s{stride}"] = list(stage.parameters())
    for stride, upsample in zip(strides, model.upsamples):
        groups[f"upsample_s{stride}"] = list(upsample.parameters())
    groups["stage_heads"] = list(model.stage_heads.parameters())
    groups["output_head"] = list(model.output_head.parameters())
    return {name: params for name, params in groups.items() if params}


def gradient_rms(model: nn.Module) -> dict[str, float]:
    """Per group: sqrt(mean of grad^2) over every element of its parameters (0 without grads).
    Read after `loss.backward()`."""
    report = {}
    for name, params in parameter_groups(model).items():
        square_sum = sum(float(p.grad.double().square().sum()) for p in params if p.grad is not None)
        count = sum(p.numel() for p in params)
        report[name] = (square_sum / count) ** 0.5
    return report


def sparse_l1_gradient_rms(model: nn.Module, image: torch.Tensor, sparse: torch.Tensor, K: torch.Tensor) -> dict[str, float]:
    """`gradient_rms` after one backward of the sparse-depth L1 of the final depth and every
    stage's (the deep-supervised training form), in train mode. Gradients are cleared before and
    after, and the model is restored to its mode; BatchNorm running statistics do move once.

    Shapes: image (B, 3, H, W), sparse (B, 1, H, W) metres, K (B, 3, 3).
    """

    was_training = model.training
    model.zero_grad(set_to_none=True)
    model.train()
    try:
        out = model.forward_intermediates(image, sparse, K)
        depth, stage_depths = out.depth, out.stage_depths
        loss = sparse_depth_loss(depth, sparse)
        for stage_depth in stage_depths:
            size = stage_depth.shape[-2:]
            loss = loss + 0.1 * sparse_depth_loss(stage_depth, nn.functional.interpolate(
                sparse, size=size, mode="nearest") if sparse.shape[-2:] != size else sparse)
        loss.backward()
        return gradient_rms(model)
    finally:
        model.zero_grad(set_to_none=True)
        model.train(was_training)


def starved_groups(report: dict[str, float], threshold: float = STARVED_BELOW) -> list[str]:
    """Names of the groups whose gradient RMS is below `threshold`."""
    return [name for name, rms in report.items() if rms < threshold]


def format_report(report: dict[str, float], threshold: float = STARVED_BELOW) -> str:
    """One line per group: name, gradient RMS, and 'STARVED' below the threshold."""
    width = max(map(len, report))
    return "\n".join(f"{name:<{width}}  {rms:9.2e}{'  STARVED' if rms < threshold else ''}" for name, rms in report.items())
