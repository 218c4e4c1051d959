"""Frame-to-frame camera motion against known poses: how well a pose network places cameras.

The motion scored is the one the app chains into a trajectory (`CameraTrajectory`): for each
pair of consecutive frames (t-1, t), the transform T_{t->t-1} mapping camera-t points into
camera t-1 (`relative_pose`). Its translation error is in metres (the depth, and so the pose
network's scale, is metric), its rotation error the angle of the residual rotation in degrees.
"""
from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from chadet_core.data.frame import Frame
from chadet_core.errors import DataError
from chadet_core.geometry.camera import relative_pose

#: Names of the per-pair values, as `world_intervals` takes them.
POSE_METRICS = ("translation_m", "rotation_deg", "motion_m", "turn_deg")


def rotation_angle_deg(rotation: np.ndarray) -> float:
    """The angle (degrees) of a (3, 3) rotation matrix."""
    cosine = np.clip((np.trace(rotation) - 1.0) / 2.0, -1.0, 1.0)
    return float(np.degrees(np.arccos(cosine)))


def motion_errors(predicted: np.ndarray, true: np.ndarray) -> dict[str, float]:
    """Errors of a predicted (4, 4) relative transform against the true one.

    Returns:
        translation_m: |t_pred - t_true| (m); rotation_deg: the angle of R_true^T R_pred;
        motion_m, turn_deg: the true motion's length and angle, the scale of both errors.
    """
    predicted, true = np.asarray(predicted, np.float64), np.asarray(true, np.float64)
    return {"translation_m": float(np.linalg.norm(predicted[:3, 3] - true[:3, 3])),
            "rotation_deg": rotation_angle_deg(true[:3, :3].T @ predicted[:3, :3]),
            "motion_m": float(np.linalg.norm(true[:3, 3])), "turn_deg": rotation_angle_deg(true[:3, :3])}


def score_motion(sequence: Sequence[Frame], motion: Callable[[Frame, Frame], np.ndarray]) -> list[dict]:
    """One entry per consecutive pair of `sequence`: its name ("frame", the later frame's id)
    and `motion_errors` of `motion(frame, previous)` (a (4, 4) T_{t->t-1}).

    Raises DataError when a frame has no pose to score against.
    """
    missing = [str(f.id) for f in sequence if f.pose is None]
    if missing:
        raise DataError(f"{missing[0]}: no camera pose to score the motion against "
                        f"({len(missing)} of {len(sequence)} frames have none)")
    rows = []
    for previous, frame in zip(sequence[:-1], sequence[1:]):
        true = relative_pose(np.asarray(frame.pose), np.asarray(previous.pose))
        rows.append({"frame": str(frame.id), **motion_errors(motion(frame, previous), true)})
    return rows
