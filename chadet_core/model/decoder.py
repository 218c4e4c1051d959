"""One transformer decoder stage and the upsample layer between stages."""
from __future__ import annotations

import torch
from torch import nn

from chadet_core.model.attention import CrossHierarchicalAttention
from chadet_core.model.blocks import DropPath, ResidualRefine, SqueezeExcite
from chadet_core.model.positional import PositionalEncoding3D
from chadet_core.model.trace import StageTrace


class DecoderStage(nn.Module):
    """X_RGBD = conv3x3([X_RGB, Z_{k-1}]) + PE (the 3D positional encoding); X_RGBD and X_depth
    each refined (`ResidualRefine`); cross-hierarchical attention of the two gives Z_k.

    As in every transformer block since Vaswani et al., the attention is a residual branch on
    normalised inputs: Z_k = X_RGBD + CrossAtt(norm(X_RGBD), norm(X_depth)). The paper's
    Z_k = CrossAtt(...) alone puts the attention's softmax averaging and five projections on the
    only path from the output back to the coarser stages. `drop_path` (training only) drops that
    branch for a random share of the samples.

    Shapes: x_rgb, x_depth, z_prev (B, C, H_k, W_k); depth (B, 1, H, W) quasi-dense metres;
        K (B, 3, 3) of the input -> Z_k (B, C, H_k, W_k).
    """

    def __init__(self, channels: int, heads: int, window: int, qk_dim: int, v_dim: int,
                 stride: int, max_depth: float, query: str, drop_path: float = 0.0) -> None:
        super().__init__()
        self.fuse = nn.Sequential(nn.Conv2d(2 * channels, channels, 3, 1, 1, bias=False), nn.BatchNorm2d(channels))
        self.position = PositionalEncoding3D(channels, stride, max_depth)
        self.refine_rgbd = ResidualRefine(channels)
        self.refine_depth = ResidualRefine(channels)
        self.norm_rgbd = nn.BatchNorm2d(channels)
        self.norm_depth = nn.BatchNorm2d(channels)
        self.attention = CrossHierarchicalAttention(channels, heads, window, qk_dim, v_dim, query)
        self.drop_path = DropPath(drop_path)

    def forward(
        self,
        x_rgb: torch.Tensor,
        x_depth: torch.Tensor,
        z_prev: torch.Tensor,
        quasi_dense: torch.Tensor,
        K: torch.Tensor,
        dropped: frozenset[int] = frozenset(),
        hierarchical: bool = True,
        trace: StageTrace | None = None,
    ) -> torch.Tensor:
        x_rgbd = self.fuse(torch.cat([x_rgb, z_prev], dim=1)) + self.position(quasi_dense, K)
        x_rgbd = self.refine_rgbd(x_rgbd)
        x_depth = self.refine_depth(x_depth)
        attended = self.attention(self.norm_rgbd(x_rgbd), self.norm_depth(x_depth), dropped, hierarchical, trace)
        return x_rgbd + self.drop_path(attended)


class Upsample(nn.Module):
    """dw + 1x1 conv with the encoder skip added, 3x3 transposed conv (x2), squeeze-excite,
    then dw + 1x1 conv again (the paper's upsample layer).

    Shapes: z (B, C_in, H, W), skip (B, C_in, H, W) -> (B, C_out, 2H, 2W).
    """

    def __init__(self, in_channels: int, out_channels: int) -> None:
        super().__init__()
        self.before = ResidualRefine(in_channels, kernel=1)
        self.up = nn.Sequential(nn.ConvTranspose2d(in_channels, out_channels, 3, stride=2, padding=1, output_padding=1,
                                                   bias=False), nn.BatchNorm2d(out_channels))
        self.excite = SqueezeExcite(out_channels)
        self.after = ResidualRefine(out_channels, kernel=1)

    def forward(self, z: torch.Tensor, skip: torch.Tensor) -> torch.Tensor:
        z = self.before(z) + skip
        return self.after(self.excite(self.up(z).relu_()))
