"""Depth completion error metrics (paper Table I), per image then averaged over images.

MAE and RMSE are on depth in millimetres; iMAE and iRMSE on inverse depth in 1/km. The mask is
"ground truth valid (> 0, finite) and inside the dataset's evaluation range", bounds inclusive:
KITTI's (0, 100] m and VOID / NYUv2's [0.2, 5.0] m. KBNet compares with strict inequalities on
both bounds; the two differ only on ground truth lying exactly on a bound.
"""
from __future__ import annotations

import numpy as np
import torch

from chadet_core.datasets import dataset_spec
from chadet_core.errors import UserInputError

METRIC_NAMES = ("MAE", "RMSE", "iMAE", "iRMSE")
METRIC_UNITS = {"MAE": "mm", "RMSE": "mm", "iMAE": "1/km", "iRMSE": "1/km"}
#: MAE and RMSE (mm) split at object boundaries (`depth_edge_mask`) and the rest of the evaluated
#: pixels, the interior (`region_metrics`).
REGION_METRIC_NAMES = ("MAE_boundary", "RMSE_boundary", "MAE_interior", "RMSE_interior")


class EmptyMaskError(ValueError):
    """A frame has no ground-truth pixel inside the evaluation range."""


def eval_range(dataset: str) -> tuple[float, float]:
    """(min, max) evaluation depth in metres for a dataset name (`DatasetSpec.eval_range`)."""
    return dataset_spec(dataset).eval_range


def _as_depth_image(depth: np.ndarray | torch.Tensor, what: str) -> np.ndarray:
    """(H, W) float64 from an (H, W), (1, H, W) or (1, 1, H, W) array or tensor."""
    if isinstance(depth, torch.Tensor):
        depth = depth.detach().to(device="cpu", dtype=torch.float64).numpy()
    depth = np.asarray(depth, dtype=np.float64)
    while depth.ndim > 2 and depth.shape[0] == 1:
        depth = depth[0]
    if depth.ndim != 2:
        raise UserInputError(f"{what} must be one (H, W) depth map (or (1, H, W), (1, 1, H, W)), got shape {depth.shape}")
    return depth


def eval_mask(gt: np.ndarray, min_depth: float, max_depth: float) -> np.ndarray:
    """(H, W) bool: ground truth valid and in [min_depth, max_depth] metres."""
    return np.isfinite(gt) & (gt > 0) & (gt >= min_depth) & (gt <= max_depth)


#: A depth edge: two neighbouring valid ground-truth pixels whose depths differ by more than this
#: share of the nearer one (a car against the road behind it, not the road's own slope).
EDGE_RELATIVE_JUMP = 0.1


def depth_edge_mask(gt: np.ndarray | torch.Tensor, relative_jump: float = EDGE_RELATIVE_JUMP,
                    radius: int = 1) -> np.ndarray:
    """Valid ground-truth pixels within `radius` pixels (Chebyshev) of an object boundary: a
    jump of more than `relative_jump` times the nearer depth between 4-neighbours, both valid.
    Boundaries are where completion fails first (pull-push blends the two sides), and a
    frame's mean hides how a network does there.

    Shapes: gt (H, W) metres, 0 = invalid (leading singleton dimensions allowed) -> (H, W) bool.
    """
    if relative_jump <= 0 or radius < 0:
        raise UserInputError(f"need relative_jump > 0 and radius >= 0, got {relative_jump}, {radius}")
    depth = _as_depth_image(gt, "ground truth")
    valid = np.isfinite(depth) & (depth > 0)
    edge = np.zeros_like(valid)
    for axis in (0, 1):
        a = np.moveaxis(depth, axis, 0)
        near, far = np.minimum(a[1:], a[:-1]), np.maximum(a[1:], a[:-1])
        both = np.moveaxis(valid, axis, 0)
        jump = both[1:] & both[:-1] & (far - near > relative_jump * near)
        marked = np.moveaxis(edge, axis, 0)
        marked[1:] |= jump
        marked[:-1] |= jump
    if radius:
        padded = np.pad(edge, radius)
        h, w = edge.shape
        edge = np.zeros_like(edge)
        for dy in range(2 * radius + 1):
            for dx in range(2 * radius + 1):
                edge |= padded[dy:dy + h, dx:dx + w]
    return edge & valid


#: An input point is wrong where its depth is off the ground truth at its pixel by more than this
#: share of it: a LiDAR's see-through points (the background seen past an object's edge from the
#: sensor's other viewpoint) and returns of thin objects that the pixel's centre misses.
WRONG_POINT_SHARE = 0.1
#: The regions of `error_regions`: the first four partition the valid pixels, `wrong_points` is a
#: subset of them.
ERROR_REGIONS = ("below_boundary", "below_elsewhere", "above_boundary", "above_elsewhere", "wrong_points")


def error_regions(gt: np.ndarray | torch.Tensor, sparse: np.ndarray | torch.Tensor,
                  valid: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Where a frame's error can sit: below or above the sparse input's top row (outdoors the
    LiDAR's top beam: above it no point exists and depth comes from the image alone), each at
    object boundaries (`depth_edge_mask`) or elsewhere; and `wrong_points`, the pixels whose input
    point is more than `WRONG_POINT_SHARE` off the ground truth, which a completion that keeps its
    points keeps wrong.

    Shapes: gt, sparse (H, W) metres, 0 = missing (leading singleton dimensions allowed); valid
        (H, W) bool, the evaluated pixels (default: valid ground truth) -> {region: (H, W) bool}.
    """
    depth = _as_depth_image(gt, "ground truth")
    points = _as_depth_image(sparse, "sparse depth")
    if points.shape != depth.shape:
        raise UserInputError(f"sparse depth is {points.shape[0]}x{points.shape[1]}, ground truth "
                             f"{depth.shape[0]}x{depth.shape[1]}: they must be the same size")
    if valid is None:
        valid = np.isfinite(depth) & (depth > 0)
    rows = np.flatnonzero((points > 0).any(axis=1))
    above = np.zeros_like(valid)
    above[:rows.min() if rows.size else depth.shape[0]] = True
    edge = depth_edge_mask(depth)
    with np.errstate(invalid="ignore"):
        wrong = (points > 0) & (np.abs(points - depth) > WRONG_POINT_SHARE * depth)
    return {"below_boundary": valid & ~above & edge, "below_elsewhere": valid & ~above & ~edge,
            "above_boundary": valid & above & edge, "above_elsewhere": valid & above & ~edge,
            "wrong_points": valid & wrong}


def compute_metrics(
    pred: np.ndarray | torch.Tensor,
    gt: np.ndarray | torch.Tensor,
    min_depth: float,
    max_depth: float,
    frame: str = "frame",
) -> dict[str, float]:
    """MAE, RMSE (mm), iMAE, iRMSE (1/km) of one frame over the evaluation mask.

    Args:
        pred: (H, W) predicted depth, metres (leading singleton dimensions allowed).
        gt: (H, W) ground truth, metres, 0 = invalid.
        min_depth, max_depth: evaluation range, metres, inclusive.
        frame: name used in error messages.
    Raises:
        EmptyMaskError: no ground-truth pixel in range.
        ValueError: shapes differ, or the prediction is not finite and positive on the mask
            (inverse depth would be undefined; clipping it silently would flatter the model).
    """
    pred_m = _as_depth_image(pred, f"{frame}: prediction")
    gt_m = _as_depth_image(gt, f"{frame}: ground truth")
    if pred_m.shape != gt_m.shape:
        raise UserInputError(f"{frame}: prediction is {pred_m.shape} but ground truth is {gt_m.shape}")
    mask = eval_mask(gt_m, min_depth, max_depth)
    if not mask.any():
        raise EmptyMaskError(f"{frame}: no ground-truth pixel in [{min_depth}, {max_depth}] m")
    p, g = pred_m[mask], gt_m[mask]
    bad = ~(np.isfinite(p) & (p > 0))
    if bad.any():
        raise UserInputError(f"{frame}: prediction is not a finite positive depth at {int(bad.sum())} evaluated pixels")
    depth_err_mm = (p - g) * 1000.0
    inv_err_per_km = (1.0 / p - 1.0 / g) * 1000.0
    return {
        "MAE": float(np.abs(depth_err_mm).mean()),
        "RMSE": float(np.sqrt((depth_err_mm**2).mean())),
        "iMAE": float(np.abs(inv_err_per_km).mean()),
        "iRMSE": float(np.sqrt((inv_err_per_km**2).mean())),
    }


def region_metrics(pred: np.ndarray | torch.Tensor, gt: np.ndarray | torch.Tensor, min_depth: float,
                   max_depth: float, frame: str = "frame", edge: np.ndarray | None = None) -> dict[str, float]:
    """MAE and RMSE (mm) of one frame on its evaluated pixels at object boundaries
    (`depth_edge_mask` of the ground truth: `MAE_boundary`, `RMSE_boundary`) and on the others
    (`MAE_interior`, `RMSE_interior`). The two regions partition `compute_metrics`' mask; a region
    without a pixel has no keys (a frame without a depth jump has no boundary to score).

    Args:
        pred, gt, min_depth, max_depth, frame: as `compute_metrics`.
        edge: `depth_edge_mask(gt)` when the caller has it already (scoring several maps of one frame).
    Raises:
        EmptyMaskError, ValueError: as `compute_metrics`.
    """
    compute_metrics(pred, gt, min_depth, max_depth, frame)    # the same checks of shapes and values
    pred_m, gt_m = _as_depth_image(pred, frame), _as_depth_image(gt, frame)
    mask = eval_mask(gt_m, min_depth, max_depth)
    edge = depth_edge_mask(gt_m) if edge is None else edge
    scores: dict[str, float] = {}
    for region, selected in (("boundary", mask & edge), ("interior", mask & ~edge)):
        if selected.any():
            error_mm = (pred_m[selected] - gt_m[selected]) * 1000.0
            scores[f"MAE_{region}"] = float(np.abs(error_mm).mean())
            scores[f"RMSE_{region}"] = float(np.sqrt((error_mm**2).mean()))
    return scores


def mean_over_frames(per_frame: list[dict[str, float]], names: tuple[str, ...]) -> dict[str, float]:
    """Each of `names` averaged over the frames that have it (the region metrics are missing
    where a frame has no pixel of the region); a name no frame has is left out."""
    means = {}
    for name in names:
        values = [m[name] for m in per_frame if name in m]
        if values:
            means[name] = float(np.mean(values))
    return means


class MetricAccumulator:
    """Collects per-frame metrics and averages them over frames (the peers' protocol).

    Frames without any ground truth in range are skipped, never silently: `skipped` lists them
    and `mean` refuses to average nothing.
    """

    def __init__(self, min_depth: float, max_depth: float) -> None:
        if not 0 <= min_depth < max_depth:
            raise UserInputError(f"evaluation range must satisfy 0 <= min < max, got [{min_depth}, {max_depth}]")
        self.min_depth = min_depth
        self.max_depth = max_depth
        self.frames: list[str] = []
        self.per_frame: list[dict[str, float]] = []
        self.skipped: list[str] = []

    @classmethod
    def for_dataset(cls, dataset: str) -> "MetricAccumulator":
        return cls(*eval_range(dataset))

    @property
    def count(self) -> int:
        """Frames evaluated (skipped ones not included)."""
        return len(self.per_frame)

    def add(self, pred: np.ndarray | torch.Tensor, gt: np.ndarray | torch.Tensor, frame: str | None = None) -> dict[str, float] | None:
        """Evaluate one frame; returns its metrics, or None when it is skipped for lack of ground truth.

        Args:
            pred, gt: as `compute_metrics`.
            frame: name recorded in `frames` / `skipped` (defaults to "#<index>").
        """
        name = frame if frame is not None else f"#{len(self.per_frame) + len(self.skipped)}"
        try:
            metrics = compute_metrics(pred, gt, self.min_depth, self.max_depth, frame=name)
        except EmptyMaskError:
            self.skipped.append(name)
            return None
        self.frames.append(name)
        self.per_frame.append(metrics)
        return metrics

    def mean(self) -> dict[str, float]:
        """Each metric averaged over the evaluated frames."""
        if not self.per_frame:
            raise UserInputError(
                f"no frame to average: {len(self.skipped)} skipped without ground truth in "
                f"[{self.min_depth}, {self.max_depth}] m"
            )
        return {name: float(np.mean([m[name] for m in self.per_frame])) for name in METRIC_NAMES}
