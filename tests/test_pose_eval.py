"""Scoring frame-to-frame camera motion against known poses (the pose networks' card numbers)."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from chadet_core.data import Frame, FrameId
from chadet_core.errors import DataError
from chadet_core.evaluation.poses import motion_errors, rotation_angle_deg, score_motion


def _pose(yaw_deg: float = 0.0, t=(0.0, 0.0, 0.0)) -> np.ndarray:
    a = np.radians(yaw_deg)
    pose = np.eye(4)
    pose[:3, :3] = [[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]]
    pose[:3, 3] = t
    return pose


def _sequence(poses: list[np.ndarray]) -> list[Frame]:
    blank = Frame(np.zeros((4, 6, 3), np.uint8), np.zeros((4, 6), np.float32), np.eye(3), FrameId("t", "s", "0"))
    return [replace(blank, id=FrameId("t", "s", str(i)), pose=p) for i, p in enumerate(poses)]


def test_motion_errors_measure_the_residual_translation_and_rotation():
    true = _pose(2.0, (0.0, 0.0, 1.0))
    errors = motion_errors(_pose(5.0, (0.3, 0.0, 1.4)), true)
    assert errors["translation_m"] == pytest.approx(0.5)
    assert errors["rotation_deg"] == pytest.approx(3.0)
    assert errors["motion_m"] == pytest.approx(1.0) and errors["turn_deg"] == pytest.approx(2.0)
    assert motion_errors(true, true)["translation_m"] == 0 and motion_errors(true, true)["rotation_deg"] < 1e-5
    assert rotation_angle_deg(_pose(-170.0)[:3, :3]) == pytest.approx(170.0)


def test_score_motion_compares_each_pair_with_the_pose_change():
    # A camera driving 1 m forward per frame while turning 1 degree: the true T_{t->t-1}.
    poses = [_pose(i * 1.0, (0.0, 0.0, float(i))) for i in range(4)]
    sequence = _sequence(poses)
    exact = score_motion(sequence, lambda frame, previous: np.linalg.inv(previous.pose) @ frame.pose)
    assert [r["frame"] for r in exact] == ["t/s/1", "t/s/2", "t/s/3"]
    assert max(r["translation_m"] for r in exact) < 1e-9 and max(r["rotation_deg"] for r in exact) < 1e-5
    still = score_motion(sequence, lambda frame, previous: np.eye(4))
    assert [r["translation_m"] for r in still] == pytest.approx([1.0] * 3, abs=1e-9)
    assert [r["rotation_deg"] for r in still] == pytest.approx([1.0] * 3, abs=1e-6)


def test_a_frame_without_a_pose_is_refused_by_name():
    sequence = _sequence([_pose(), None, _pose()])
    with pytest.raises(DataError, match=r"t/s/1: no camera pose .*1 of 3"):
        score_motion(sequence, lambda frame, previous: np.eye(4))
