"""One transformer decoder stage, the upsample layer between stages and the optional
full-resolution level before the output head."""
from __future__ import annotations

from typing import Literal, get_args

import torch
from torch import nn

from chadet_core.model.attention import CrossHierarchicalAttention
from chadet_core.model.blocks import ConvNormAct, DropPath, Normalization, ResidualRefine, SqueezeExcite, norm2d
from chadet_core.model.positional import PositionalEncoding3D, PositionTarget
from chadet_core.model.trace import StageTrace

#: How a decoder stage builds X_RGBD: the paper's 3x3 conv then residual refinement, or a U-Net level.
StageFuse = Literal["conv", "unet"]
STAGE_FUSES = get_args(StageFuse)
#: The layer between decoder stages: the paper's (`Upsample`) or a U-Net's (`TransposedUpsample`).
UpsampleKind = Literal["paper", "transposed"]
UPSAMPLE_KINDS = get_args(UpsampleKind)
#: How the full-resolution level merges its input features with the decoder's: one 1x1 conv or a
#: U-Net decoder level's two 3x3 convs (`FullResolutionLevel`).
FullResolutionMerge = Literal["pointwise", "dense"]
FULL_RESOLUTION_MERGES = get_args(FullResolutionMerge)


class DecoderStage(nn.Module):
    """X_RGBD = conv3x3([X_RGB, Z_{k-1}]) + PE (the 3D positional encoding); refine X_RGBD and
    X_depth; cross-hierarchical attention gives Z_k.

    `depth_in_rgbd` makes it X_RGBD = conv3x3([X_RGB, Z_{k-1}, X_depth]). In the paper's form the
    depth encoder reaches the output only through the attention's weights (X_depth is the query,
    never a value, and the upsample's skip is X_RGB), so what a 2x2 window can re-mix is all the
    depth features say; the U-Net decoder that beats it on rooms convolves them with the image
    features (model card, "Session 13").

    `position_to="rgbd"` adds the PE to X_RGBD, the paper's wording, so the metric xyz of every
    pixel also flows into the values and the residual: on 6 training rooms that let a network
    with GroupNorm learn its training rooms by their coordinates (held-out RMSE 128.7 against
    103.0 mm with the PE on the keys; model card, "Session 10"). `"keys"` adds it to the
    attention's key input only, as DETR does.

    `fuse="unet"` builds X_RGBD as a U-Net decoder level does: two 3x3 conv-norm-ReLU on the
    concatenation, the second in place of the paper's refinement of X_RGBD (X_depth keeps its
    refinement, the query's input). The coarsest stage (`first`) then reads [X_RGB, X_depth] alone:
    its Z_{k-1} is the paper's null matrix, so the weights that read it would never train. Not in
    the paper: on 192x256 rooms the attention decoder was 7 mm behind a U-Net decoder on the same
    encoders (model card, "Session 21"). With this fuse the stage without its attention branch
    closes most of that gap, but with the branch it does not (76.9 against 69.7 mm; "Session 22").

    As in every transformer block since Vaswani et al., the attention is a residual branch on
    normalised inputs: Z_k = X_RGBD + CrossAtt(norm(X_RGBD), norm(X_depth)). The paper's
    Z_k = CrossAtt(...) alone put the attention's softmax averaging and five projections on the
    only path from the output back to the coarser stages. `drop_path` (training only) drops that
    branch for a random share of the samples. `attention_norm` ends the branch in a normalisation
    whose scale starts at zero (`CrossHierarchicalAttention`): on the U-Net fuse, the branch
    otherwise grew to 2-7 times the level's output and cost 7 mm (model card, "Session 23").

    Shapes: x_rgb, x_depth, z_prev (B, C, H_k, W_k); depth (B, 1, H, W) quasi-dense metres;
        K (B, 3, 3) of the input -> Z_k (B, C, H_k, W_k).
    """

    def __init__(self, channels: int, heads: int, window: int, qk_dim: int, v_dim: int,
                 stride: int, max_depth: float, query: str, norm: Normalization = "batch",
                 drop_path: float = 0.0, position_to: PositionTarget = "rgbd", depth_in_rgbd: bool = False,
                 fuse: StageFuse = "conv", first: bool = False, refine_kernel: int = 3,
                 attention_norm: bool = False) -> None:
        super().__init__()
        self.position_to, self.depth_in_rgbd = position_to, depth_in_rgbd
        self.reads_previous = not (fuse == "unet" and first)
        inputs = (1 + self.reads_previous + depth_in_rgbd) * channels
        if fuse == "unet":
            self.fuse = nn.Sequential(ConvNormAct(inputs, channels, 3, norm), ConvNormAct(channels, channels, 3, norm))
        else:
            self.fuse = nn.Sequential(nn.Conv2d(inputs, channels, 3, 1, 1, bias=norm == "none"), norm2d(channels, norm))
        self.position = PositionalEncoding3D(channels, stride, max_depth)
        self.refine_rgbd = ResidualRefine(channels, refine_kernel, norm) if fuse == "conv" else None
        self.refine_depth = ResidualRefine(channels, refine_kernel, norm)
        self.norm_rgbd = norm2d(channels, norm)
        self.norm_depth = norm2d(channels, norm)
        self.attention = CrossHierarchicalAttention(channels, heads, window, qk_dim, v_dim, query,
                                                    norm if attention_norm else None)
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
        position = self.position(quasi_dense, K)
        parts = [x_rgb] + [z_prev] * self.reads_previous + [x_depth] * self.depth_in_rgbd
        x_rgbd = self.fuse(torch.cat(parts, dim=1))
        if self.position_to == "rgbd":
            x_rgbd = x_rgbd + position
        if self.refine_rgbd is not None:
            x_rgbd = self.refine_rgbd(x_rgbd)
        x_depth = self.refine_depth(x_depth)
        attended = self.attention(self.norm_rgbd(x_rgbd), self.norm_depth(x_depth), dropped, hierarchical, trace,
                                  position if self.position_to == "keys" else None)
        return x_rgbd + self.drop_path(attended)


class Upsample(nn.Module):
    """dw + 1x1 conv with the encoder skip added, 3x3 transposed conv (x2), squeeze-excite,
    then dw + 1x1 conv again.

    Shapes: z (B, C_in, H, W), skip (B, C_in, H, W) -> (B, C_out, 2H, 2W).
    """

    def __init__(self, in_channels: int, out_channels: int, norm: Normalization = "batch") -> None:
        super().__init__()
        self.before = ResidualRefine(in_channels, kernel=1, norm=norm)
        self.up = nn.Sequential(nn.ConvTranspose2d(in_channels, out_channels, 3, stride=2, padding=1, output_padding=1,
                                                   bias=norm == "none"), norm2d(out_channels, norm))
        self.excite = SqueezeExcite(out_channels)
        self.after = ResidualRefine(out_channels, kernel=1, norm=norm)

    def forward(self, z: torch.Tensor, skip: torch.Tensor) -> torch.Tensor:
        z = self.before(z) + skip
        return self.after(self.excite(self.up(z).relu_()))


class TransposedUpsample(nn.Module):
    """A U-Net's upsampling: one 2x2 transposed conv of stride 2, no normalisation, no encoder skip
    (the next stage's U-Net fuse reads X_RGB of its level itself). Not in the paper: with the U-Net
    fuse it gained 2.0 mm on 192x256 rooms over `Upsample`, for 0.08 M fewer weights (model card,
    "Session 22").

    Shapes: z (B, C_in, H, W) -> (B, C_out, 2H, 2W).
    """

    def __init__(self, in_channels: int, out_channels: int) -> None:
        super().__init__()
        self.up = nn.ConvTranspose2d(in_channels, out_channels, 2, stride=2)

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        return self.up(z)


class FullResolutionLevel(nn.Module):
    """A U-Net level at the input's resolution: two dense 3x3 conv-norm-ReLU on the raw inputs
    [RGB, quasi-dense, sparse], concatenated with the last upsample's output and merged for the
    output head: by one 1x1 conv-norm-ReLU (`merge="pointwise"`), or by two 3x3 conv-norm-ReLU
    (`"dense"`), a U-Net decoder level's own merge.

    Not in the paper. Its finest decoder stage works at stride 2, so every full-resolution edge
    reaches the head through one transposed convolution of stride-2 features; the plain U-Net
    that beats CHADET on rooms convolves the raw inputs at full resolution. A 1x1 merge gained as
    much as a 3x3 for a third of the multiply-adds (model card, "Session 14"). The dense merge is
    the street U-Net's own level: alone it gained nothing in CHADET ("Session 31"); with wider
    stride-2 and stride-4 levels (`WIDE_FINE_LEVELS`) CHADET matches that U-Net ("Session 35").

    Shapes: z (B, C, H, W), inputs (B, 5, H, W) -> (B, C, H, W).
    """

    def __init__(self, channels: int, width: int, norm: Normalization = "batch",
                 merge: FullResolutionMerge = "pointwise") -> None:
        super().__init__()
        self.inputs = nn.Sequential(ConvNormAct(5, width, 3, norm), ConvNormAct(width, width, 3, norm))
        if merge == "dense":
            self.merge = nn.Sequential(ConvNormAct(channels + width, channels, 3, norm),
                                       ConvNormAct(channels, channels, 3, norm))
        else:
            self.merge = ConvNormAct(channels + width, channels, 1, norm)

    def forward(self, z: torch.Tensor, inputs: torch.Tensor) -> torch.Tensor:
        return self.merge(torch.cat([z, self.inputs(inputs)], dim=1))
