"""Camera poses of a sequence, for placing each frame's camera and points in one world.

The world is the first frame's camera (x right, y down, z forward), whatever convention the
dataset's poses use. Poses come from the dataset when it has them; otherwise they are chained
from the pose network's frame-to-frame motion when its weights are shipped; otherwise every
camera sits at the origin (and the clouds of different frames overlap).
"""
from __future__ import annotations

from pathlib import Path
from typing import Literal

import numpy as np
import torch

from chadet_core.data.frame import Frame
from chadet_core.inference.predictor import WEIGHTS_DIR, frame_tensors
from chadet_core.inference.weights import load_pose_weights
from chadet_core.model import PoseNet

PoseSource = Literal["dataset", "pose network", "none"]


def shipped_pose_weights(domain: str) -> Path:
    """Where the pose network for `domain` ('street' or 'room') is shipped, if it is."""
    return WEIGHTS_DIR / f"posenet_{domain}.safetensors"


def load_shipped_pose_net(domain: str) -> PoseNet | None:
    """The shipped pose network for `domain`, or None when none is shipped."""
    path = shipped_pose_weights(domain)
    return load_pose_weights(path) if path.is_file() else None


class CameraTrajectory:
    """Camera-to-world poses of consecutive frames, relative to the first frame's camera.

    Args:
        pose_net: chains frame-to-frame motion for frames without a pose; None puts such
            frames at the previous frame's pose (the origin when no frame has a pose).
    """

    def __init__(self, pose_net: PoseNet | None = None, device: str = "cpu") -> None:
        self.pose_net = pose_net.to(device).eval() if pose_net is not None else None
        self.device = device
        self.sources: set[PoseSource] = set()
        #: (3,) camera centre of the latest frame (None before the first): the logger draws the
        #: trajectory a step at a time, so no history is kept.
        self.centre: np.ndarray | None = None
        self._world_from_dataset: np.ndarray | None = None
        self._previous: tuple[Frame, np.ndarray] | None = None

    def update(self, frame: Frame) -> np.ndarray:
        """(4, 4) float64 camera-to-world pose of `frame`, the next frame of the sequence."""
        if frame.pose is not None:
            pose = np.asarray(frame.pose, dtype=np.float64)
            if self._world_from_dataset is None:
                self._world_from_dataset = np.linalg.inv(pose)
            current, source = self._world_from_dataset @ pose, "dataset"
        elif self._previous is None:
            current, source = np.eye(4), "none" if self.pose_net is None else "pose network"
        elif self.pose_net is not None:
            previous_frame, previous_pose = self._previous
            current, source = previous_pose @ self._motion(frame, previous_frame), "pose network"
        else:
            current, source = self._previous[1], "none"
        self.sources.add(source)
        self._previous = (frame, current)
        self.centre = current[:3, 3].copy()
        return current

    @property
    def source(self) -> PoseSource:
        """Where the poses came from ("dataset" only when every frame had its own)."""
        for source in ("none", "pose network"):
            if source in self.sources:
                return source  # type: ignore[return-value]
        return "dataset"

    def _motion(self, frame: Frame, previous: Frame) -> np.ndarray:
        return frame_motion(self.pose_net, frame, previous, self.device)


@torch.inference_mode()
def frame_motion(pose_net: PoseNet, frame: Frame, previous: Frame, device: str = "cpu") -> np.ndarray:
    """(4, 4) float64 T mapping points of `frame`'s camera into `previous`'s (the network's
    T_{t->s}), from the two whole images; `pose_net` in eval mode on `device`."""
    image, previous_image = frame_tensors(frame, device)[0], frame_tensors(previous, device)[0]
    return pose_net(image, previous_image)[0].double().cpu().numpy()
