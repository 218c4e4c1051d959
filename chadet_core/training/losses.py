"""Unsupervised training losses (paper section III-F): L = w_p l_p + w_d l_d + w_s l_s.

Reductions follow KBNet (Wong and Soatto 2021), whose code base the paper's weights come from:
- photometric errors are summed over the colour channels (the L1 norm of the colour difference,
  the ||.|| of the paper) and averaged over the pixels of each (image, source) pair. A pixel whose
  reconstruction falls outside the source image or behind its camera counts with the error of the
  source left unwarped (a still camera): a constant, so it pulls neither depth nor pose, and a
  pose that moves every pixel out of view gains nothing over one that explains them (left out,
  such pixels would make that pose's loss 0);
- sources (t-1, t+1) are averaged, not reduced with monodepth2's per-pixel minimum. KBNet sums
  the two sources, so with two neighbours our l_p is half of its value;
- the smoothness term is applied to metric depth, not to mean-normalised disparity.
"""
from __future__ import annotations

from dataclasses import dataclass, fields, replace

import torch
import torch.nn as nn
import torch.nn.functional as F

from chadet_core.datasets import dataset_spec
from chadet_core.errors import UserInputError
from chadet_core.training.warping import inverse_warp

# Stabilisers of Wang et al. 2004 for images in [0, 1]: (0.01 L)^2 and (0.03 L)^2 with L = 1.
SSIM_C1 = 0.01**2
SSIM_C2 = 0.03**2


@dataclass(frozen=True)
class LossWeights:
    """Weights of the unsupervised loss (section IV-A names them w_p, w_1, w_2, w_d, w_l).

    Attributes:
        photometric: w_p, on l_p.
        color: w_1, on the L1 colour term inside l_p.
        ssim: w_2, on the (1 - SSIM) / 2 term inside l_p.
        sparse: w_d, on the sparse depth term l_d (metres).
        smoothness: w_s, on the edge-aware smoothness term l_s.
    """

    photometric: float
    color: float
    ssim: float
    sparse: float
    smoothness: float

    def __post_init__(self) -> None:
        for f in fields(self):
            if getattr(self, f.name) < 0:
                raise UserInputError(f"loss weight {f.name} must be >= 0, got {getattr(self, f.name)}")

    @classmethod
    def for_dataset(cls, name: str, **overrides: float) -> "LossWeights":
        """The paper's weights for a dataset's world, with any field overridden by keyword."""
        return replace(LOSS_WEIGHT_PRESETS[dataset_spec(name).world], **overrides)


_OUTDOOR = LossWeights(photometric=1.0, color=0.15, ssim=0.95, sparse=0.60, smoothness=0.06)
_INDOOR = LossWeights(photometric=1.0, color=0.15, ssim=0.95, sparse=1.0, smoothness=0.6)
#: Per world (`chadet_core.datasets`): the paper's KITTI and VOID weights.
LOSS_WEIGHT_PRESETS: dict[str, LossWeights] = {"street": _OUTDOOR, "room": _INDOOR}


def ssim(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Per-pixel SSIM over 3x3 box windows (the usual choice in self-supervised depth).

    Reflection padding keeps the map at the input size without inventing a black border.

    Args:
        x, y: (B, C, H, W) images in [0, 1].
    Returns:
        (B, C, H, W) SSIM in [-1, 1], 1 where the windows are identical.
    """
    x = F.pad(x, (1, 1, 1, 1), mode="reflect")
    y = F.pad(y, (1, 1, 1, 1), mode="reflect")
    mu_x = F.avg_pool2d(x, 3, 1)
    mu_y = F.avg_pool2d(y, 3, 1)
    sigma_x = F.avg_pool2d(x * x, 3, 1) - mu_x * mu_x
    sigma_y = F.avg_pool2d(y * y, 3, 1) - mu_y * mu_y
    sigma_xy = F.avg_pool2d(x * y, 3, 1) - mu_x * mu_y
    numerator = (2 * mu_x * mu_y + SSIM_C1) * (2 * sigma_xy + SSIM_C2)
    denominator = (mu_x * mu_x + mu_y * mu_y + SSIM_C1) * (sigma_x + sigma_y + SSIM_C2)
    return numerator / denominator


def _check_photometric_inputs(
    image_t: torch.Tensor, neighbours: torch.Tensor, poses: torch.Tensor, depth: torch.Tensor, K: torch.Tensor
) -> None:
    b, _, h, w = depth.shape
    if image_t.shape != (b, 3, h, w):
        raise UserInputError(f"image_t must be (B, 3, H, W) = {(b, 3, h, w)}, got {tuple(image_t.shape)}")
    if neighbours.ndim != 5 or neighbours.shape[0] != b or neighbours.shape[2:] != (3, h, w) or neighbours.shape[1] < 1:
        raise UserInputError(f"neighbours must be (B, S>=1, 3, H, W) with B={b}, H={h}, W={w}, got {tuple(neighbours.shape)}")
    s = neighbours.shape[1]
    if poses.shape != (b, s, 4, 4):
        raise UserInputError(f"poses must be (B, S, 4, 4) = {(b, s, 4, 4)}, got {tuple(poses.shape)}")
    if K.shape != (b, 3, 3):
        raise UserInputError(f"K must be (B, 3, 3) = {(b, 3, 3)}, got {tuple(K.shape)}")


def photometric_terms(
    image_t: torch.Tensor,
    neighbours: torch.Tensor,
    poses: torch.Tensor,
    depth: torch.Tensor,
    K: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The two unweighted parts of l_p, each averaged over pixels, images and sources.

    Pixels whose reconstruction falls outside the source image or behind its camera count with
    the error of the unwarped source (see the module docstring).

    Args:
        image_t: (B, 3, H, W) frame t, [0, 1].
        neighbours: (B, S, 3, H, W) source frames (e.g. t-1, t+1), [0, 1].
        poses: (B, S, 4, 4) T_{t->s}, mapping points in camera t to camera s.
        depth: (B, 1, H, W) predicted depth of frame t, metres.
        K: (B, 3, 3) intrinsics shared by all frames.
    Returns:
        color: scalar, mean over pixels of sum over channels of |I_t - I_{s->t}|.
        structure: scalar, mean over pixels of sum over channels of (1 - SSIM) / 2.
    """
    _check_photometric_inputs(image_t, neighbours, poses, depth, K)
    b, s, _, h, w = neighbours.shape
    # Fold the sources into the batch so one grid_sample warps them all.
    warped, valid = inverse_warp(
        neighbours.reshape(b * s, 3, h, w),
        depth.unsqueeze(1).expand(b, s, 1, h, w).reshape(b * s, 1, h, w),
        K.unsqueeze(1).expand(b, s, 3, 3).reshape(b * s, 3, 3),
        poses.reshape(b * s, 4, 4),
    )
    target = image_t.unsqueeze(1).expand(b, s, 3, h, w).reshape(b * s, 3, h, w)
    color = (target - warped).abs().sum(dim=1, keepdim=True)
    structure = ((1 - ssim(target, warped)) / 2).clamp(0, 1).sum(dim=1, keepdim=True)
    if not bool(valid.all()):
        # The still camera's errors (the sources as they are), for the pixels out of view.
        with torch.no_grad():
            still = neighbours.reshape(b * s, 3, h, w)
            still_color = (target - still).abs().sum(dim=1, keepdim=True)
            still_structure = ((1 - ssim(target, still)) / 2).clamp(0, 1).sum(dim=1, keepdim=True)
        color = torch.where(valid, color, still_color)
        structure = torch.where(valid, structure, still_structure)
    return color.mean(), structure.mean()


def photometric_loss(
    image_t: torch.Tensor,
    neighbours: torch.Tensor,
    poses: torch.Tensor,
    depth: torch.Tensor,
    K: torch.Tensor,
    w_color: float,
    w_ssim: float,
) -> torch.Tensor:
    """l_p = w_1 * colour L1 + w_2 * (1 - SSIM) / 2; arguments as `photometric_terms`. Scalar."""
    color, structure = photometric_terms(image_t, neighbours, poses, depth, K)
    return w_color * color + w_ssim * structure


def sparse_depth_loss(depth: torch.Tensor, sparse: torch.Tensor) -> torch.Tensor:
    """l_d: mean |Z_d - Z_0| in metres over the sparse points (> 0) of each image.

    Images are averaged over those that have at least one point, so an empty map neither
    dilutes the others nor yields NaN; a batch without any point gives 0 (still differentiable).

    Args:
        depth: (B, 1, H, W) prediction, metres.
        sparse: (B, 1, H, W) sparse input, metres, 0 = no point.
    Returns:
        scalar.
    """
    if sparse.shape != depth.shape:
        raise UserInputError(f"sparse depth {tuple(sparse.shape)} does not match prediction {tuple(depth.shape)}")
    valid = (sparse > 0).to(depth.dtype)
    count = valid.sum(dim=(1, 2, 3))
    per_image = (valid * (depth - sparse).abs()).sum(dim=(1, 2, 3)) / count.clamp(min=1)
    has_points = (count > 0).to(depth.dtype)
    return (per_image * has_points).sum() / has_points.sum().clamp(min=1)


def inverse_depth_loss(depth: torch.Tensor, reference: torch.Tensor) -> torch.Tensor:
    """Mean |1 / Z_d - 1 / Z_ref| in 1/km over the reference's points (> 0), averaged per image
    as `sparse_depth_loss`. The metres L1 is ruled by far pixels (a 1 % error at 50 m costs as
    much as 50 % at 1 m); this one by near ones, which is what iMAE and iRMSE measure.

    Shapes: depth, reference (B, 1, H, W) metres (reference 0 = none) -> scalar.
    """
    inverse = lambda z: 1000.0 / z.clamp(min=1e-3)
    valid = reference > 0
    return sparse_depth_loss(inverse(depth), torch.where(valid, inverse(reference), torch.zeros_like(reference)))


def depth_rmse_loss(depth: torch.Tensor, reference: torch.Tensor) -> torch.Tensor:
    """Per-image RMSE in metres over the reference's points (> 0), averaged over the images that
    have any. Beside an L1, which is minimised by committing to one side of a depth jump, this
    is what RMSE punishes there: a wrong commitment costs its square.

    Shapes: depth, reference (B, 1, H, W) metres (reference 0 = none) -> scalar.
    """
    if reference.shape != depth.shape:
        raise UserInputError(f"reference depth {tuple(reference.shape)} does not match prediction "
                             f"{tuple(depth.shape)}")
    valid = (reference > 0).to(depth.dtype)
    count = valid.sum(dim=(1, 2, 3))
    squared = (valid * (depth - reference).square()).sum(dim=(1, 2, 3)) / count.clamp(min=1)
    has_points = (count > 0).to(depth.dtype)
    # The epsilon keeps the gradient of sqrt finite on a perfect image.
    return ((squared + 1e-8).sqrt() * has_points).sum() / has_points.sum().clamp(min=1)


def boundary_mask(reference: torch.Tensor, relative_jump: float = 0.1, radius: int = 1) -> torch.Tensor:
    """Valid reference pixels within `radius` pixels of a depth jump of more than `relative_jump`
    times the nearer depth between 4-neighbours: the torch twin of
    `chadet_core.evaluation.metrics.depth_edge_mask`, for weighting a loss on dense depth.

    Shapes: reference (B, 1, H, W) metres, 0 = invalid -> (B, 1, H, W) bool.
    """
    valid = reference > 0
    edge = torch.zeros_like(valid)
    for dim in (-2, -1):
        n = reference.shape[dim]
        after, before = reference.narrow(dim, 1, n - 1), reference.narrow(dim, 0, n - 1)
        both = valid.narrow(dim, 1, n - 1) & valid.narrow(dim, 0, n - 1)
        jump = both & ((after - before).abs() > relative_jump * torch.minimum(after, before))
        edge.narrow(dim, 1, n - 1).logical_or_(jump)
        edge.narrow(dim, 0, n - 1).logical_or_(jump)
    if radius:
        edge = F.max_pool2d(edge.float(), 2 * radius + 1, 1, radius) > 0
    return edge & valid


def pose_regression_loss(predicted: torch.Tensor, true: torch.Tensor, points: torch.Tensor,
                         valid: torch.Tensor) -> torch.Tensor:
    """The pose network against known relative poses, by where they put the frame's own points:
    the mean distance between each point moved by the predicted and by the true T_{t->s}, over
    the mean distance the true motion moves it.

    Points weigh rotation and translation as a view does: a tenth of a degree moves a point 20 m
    away by 3.5 cm. Relative, so that one recipe fits a street (a metre a frame) and a room (two
    centimetres and half a degree); the 1 mm floor keeps a still batch finite.
    Shapes: predicted, true (B, S, 4, 4); points (B, 3, N) metres in camera t; valid (B, 1, N)
    bool (e.g. the sparse depth's pixels) -> scalar.
    """
    b, s = true.shape[:2]
    if predicted.shape != true.shape or true.shape[2:] != (4, 4) or points.shape[:2] != (b, 3):
        raise UserInputError(f"expected poses (B, S, 4, 4) and points (B, 3, N), got {tuple(predicted.shape)}, "
                             f"{tuple(true.shape)} and {tuple(points.shape)}")

    def moved(T: torch.Tensor) -> torch.Tensor:            # (B, S, 3, N)
        return T[..., :3, :3] @ points.unsqueeze(1) + T[..., :3, 3:]

    weight = valid.unsqueeze(1).to(points.dtype).expand(b, s, 1, points.shape[-1])
    count = weight.sum().clamp(min=1)
    error = ((moved(predicted) - moved(true)).norm(dim=2, keepdim=True) * weight).sum() / count
    motion = ((moved(true) - points.unsqueeze(1)).norm(dim=2, keepdim=True) * weight).sum() / count
    return error / motion.clamp(min=1e-3)


def smoothness_loss(depth: torch.Tensor, image: torch.Tensor) -> torch.Tensor:
    """l_s: mean exp(-|dI/dx|) |dZ/dx| + mean exp(-|dI/dy|) |dZ/dy| (forward differences).

    Image gradients are averaged over the colour channels, so an edge in any channel relaxes the
    penalty; depth is in metres, as in KBNet.

    Args:
        depth: (B, 1, H, W) metres.
        image: (B, 3, H, W) [0, 1].
    Returns:
        scalar.
    """
    if image.shape[0] != depth.shape[0] or image.shape[-2:] != depth.shape[-2:]:
        raise UserInputError(f"image {tuple(image.shape)} does not match depth {tuple(depth.shape)}")
    depth_dx = (depth[..., :, 1:] - depth[..., :, :-1]).abs()
    depth_dy = (depth[..., 1:, :] - depth[..., :-1, :]).abs()
    weight_x = torch.exp(-(image[..., :, 1:] - image[..., :, :-1]).abs().mean(dim=1, keepdim=True))
    weight_y = torch.exp(-(image[..., 1:, :] - image[..., :-1, :]).abs().mean(dim=1, keepdim=True))
    return (weight_x * depth_dx).mean() + (weight_y * depth_dy).mean()


class UnsupervisedLoss(nn.Module):
    """The paper's total loss L = w_p l_p + w_d l_d + w_s l_s."""

    def __init__(self, weights: LossWeights) -> None:
        super().__init__()
        self.weights = weights

    def forward(
        self,
        image_t: torch.Tensor,
        neighbours: torch.Tensor,
        poses: torch.Tensor,
        depth: torch.Tensor,
        sparse: torch.Tensor,
        K: torch.Tensor,
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Total loss and its unweighted terms.

        Args:
            image_t: (B, 3, H, W) frame t, [0, 1].
            neighbours: (B, S, 3, H, W) source frames, [0, 1].
            poses: (B, S, 4, 4) T_{t->s} (may carry gradients from a pose network).
            depth: (B, 1, H, W) predicted depth, metres (may carry gradients).
            sparse: (B, 1, H, W) sparse input depth, metres, 0 = no point.
            K: (B, 3, 3) intrinsics.
        Returns:
            total: scalar with the graph.
            terms: detached scalars "photometric", "color", "ssim", "sparse", "smoothness"
                (unweighted; "photometric" is l_p = w_1 color + w_2 ssim) and "total". They stay
                tensors so logging does not force a device sync every step.
        """
        w = self.weights
        color, structure = photometric_terms(image_t, neighbours, poses, depth, K)
        l_p = w.color * color + w.ssim * structure
        l_d = sparse_depth_loss(depth, sparse)
        l_s = smoothness_loss(depth, image_t)
        total = w.photometric * l_p + w.sparse * l_d + w.smoothness * l_s
        terms = {"photometric": l_p, "color": color, "ssim": structure, "sparse": l_d, "smoothness": l_s, "total": total}
        return total, {name: value.detach() for name, value in terms.items()}
