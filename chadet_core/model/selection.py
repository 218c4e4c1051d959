"""Per-pixel selection between the network's depth and the depths of the nearby sparse points,
weighted from the decoder's full-resolution features."""
from __future__ import annotations

import torch
from torch import nn

#: Initial softmax-logit lead of the network's own depth over every candidate map: with the eight
#: KITTI candidates it starts with 98 % of the weight, so the untrained selection passes the
#: network's depth and still gets a gradient from the first step.
OWN_DEPTH_START_LOGIT = 6.0
#: Softmax logit of an absent (0) candidate: exp of it minus any real logit is exactly 0 in float32.
ABSENT_LOGIT = -1e30


class CandidateSelection(nn.Module):
    """depth = sum_k softmax(w(z))_k * candidate_k over the sparse-to-dense module's local maps
    (the points and their min- and max-pools) and the network's own depth, absent candidates
    masked out, w a 3x3 convolution of the decoder's full-resolution features z.

    Beside a LiDAR's points, the depth at an object boundary is the depth of the nearest point on
    the same side of it: a min-pool (the foreground) or a max-pool (the background). Choosing
    between them is a classification the image features can make, where a head that regresses a
    correction to a prior that averaged both sides must reproduce the value. KBNet's
    sparse-to-dense module makes the same choice from the depth alone, before any image feature.
    Away from every point (above a LiDAR's top beam) all candidates are absent and the network's
    own depth passes unchanged. Not in the paper (model card, "Session 28").

    Shapes: features (B, C, H, W), own (B, 1, H, W) metres, candidates (B, N, H, W) metres (0 =
        absent) -> (B, 1, H, W) metres.
    """

    def __init__(self, channels: int, candidates: int) -> None:
        super().__init__()
        self.weights = nn.Conv2d(channels, candidates + 1, 3, padding=1)

    def reset_parameters(self) -> None:
        nn.init.zeros_(self.weights.weight)
        nn.init.zeros_(self.weights.bias)
        with torch.no_grad():
            self.weights.bias[-1] = OWN_DEPTH_START_LOGIT

    def forward(self, features: torch.Tensor, own: torch.Tensor, candidates: torch.Tensor) -> torch.Tensor:
        return self.choose(self.weights(features.float()), own, candidates)

    @staticmethod
    def choose(logits: torch.Tensor, own: torch.Tensor, candidates: torch.Tensor) -> torch.Tensor:
        """The softmax choice given `self.weights`' logits (B, N + 1, H, W), computed by the caller."""
        maps = torch.cat([candidates, own], dim=1)
        logits = logits.masked_fill(maps <= 0, ABSENT_LOGIT)
        return (torch.softmax(logits, dim=1) * maps).sum(dim=1, keepdim=True)
