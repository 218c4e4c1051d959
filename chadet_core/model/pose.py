"""Pose network for unsupervised training (KBNet-style): two images -> relative 6-DoF pose."""
from __future__ import annotations

import torch
from torch import nn


def axis_angle_to_matrix(rotation: torch.Tensor, translation: torch.Tensor) -> torch.Tensor:
    """Rigid transform from axis-angle (Rodrigues) and translation.

    Shapes: rotation (B, 3) radians * axis, translation (B, 3) metres -> (B, 4, 4).
    """
    b = rotation.shape[0]
    theta = rotation.norm(dim=1, keepdim=True).clamp(min=1e-8)
    axis = rotation / theta
    x, y, z = axis.unbind(dim=1)
    zero = torch.zeros_like(x)
    skew = torch.stack([zero, -z, y, z, zero, -x, -y, x, zero], dim=1).reshape(b, 3, 3)
    eye = torch.eye(3, dtype=rotation.dtype, device=rotation.device).expand(b, 3, 3)
    s, c = torch.sin(theta)[..., None], torch.cos(theta)[..., None]
    R = eye + s * skew + (1 - c) * (skew @ skew)
    top = torch.cat([R, translation[..., None]], dim=2)
    bottom = torch.tensor([0, 0, 0, 1], dtype=rotation.dtype, device=rotation.device).expand(b, 1, 4)
    return torch.cat([top, bottom], dim=1)


class PoseNet(nn.Module):
    """Relative pose T_{t->s} (maps camera-t points into camera s) from images t and s.

    Seven stride-2 convolutions on the concatenated pair, a 1x1 conv to 6 numbers averaged over
    space: the axis-angle rotation, in units of 0.01 rad, and the translation in metres. The 1x1
    conv starts at zero, so training starts at the identity, and the translation needs no scale
    to learn: a street moves about a metre a frame.
    Shapes: image_t, image_s (B, 3, H, W) in [0, 1] -> (B, 4, 4).
    """

    ROTATION_UNIT = 0.01

    def __init__(self, widths: tuple[int, ...] = (16, 32, 64, 128, 256, 256, 256)) -> None:
        super().__init__()
        layers, previous = [], 6
        for i, width in enumerate(widths):
            kernel = 7 if i == 0 else 5 if i == 1 else 3
            layers += [nn.Conv2d(previous, width, kernel, 2, kernel // 2), nn.LeakyReLU(0.1, inplace=True)]
            previous = width
        self.features = nn.Sequential(*layers)
        for layer in self.features:
            if isinstance(layer, nn.Conv2d):    # He init: the features keep their scale through 7 layers
                nn.init.kaiming_normal_(layer.weight, a=0.1, nonlinearity="leaky_relu")
                nn.init.zeros_(layer.bias)
        self.to_pose = nn.Conv2d(previous, 6, 1)
        nn.init.zeros_(self.to_pose.weight)
        nn.init.zeros_(self.to_pose.bias)

    def forward(self, image_t: torch.Tensor, image_s: torch.Tensor) -> torch.Tensor:
        x = torch.cat([image_t, image_s], dim=1) * 2.0 - 1.0
        pose = self.to_pose(self.features(x)).mean(dim=(2, 3))
        return axis_angle_to_matrix(self.ROTATION_UNIT * pose[:, :3], pose[:, 3:])
