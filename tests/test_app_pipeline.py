"""The pipeline's parts: frame ranges, camera poses, Ctrl-C, failed runs, opt-in outputs."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from rich.console import Console

from chadet_core.data.base import Reader
from chadet_core.data.frame import Frame
from chadet_core.inference.poses import CameraTrajectory
from chadet_core.model import Chadet, ChadetConfig, PoseNet
from chadet_viz.commands.run import parse_selection
from chadet_viz.pipeline import LoadedModel, PipelineOptions, run_pipeline, select_frames
from chadet_viz.recording import Output, RecordingError

pytestmark = pytest.mark.usefixtures("one_torch_thread", "rerun_strict")
QUIET = Console(stderr=True, quiet=True)


class ListReader(Reader):
    """Frames from a list; `interrupt_at` raises KeyboardInterrupt there, as Ctrl-C would."""

    dataset = "synthetic"

    def __init__(self, frames: list[Frame], interrupt_at: int | None = None, fail_at: int | None = None) -> None:
        self.frames, self.interrupt_at, self.fail_at = frames, interrupt_at, fail_at
        super().__init__("s", [f.id for f in frames])

    def _load(self, position: int) -> Frame:
        if position == self.interrupt_at:
            raise KeyboardInterrupt
        if position == self.fail_at:
            raise ValueError(f"frame {position} is corrupt")
        return self.frames[position]


@pytest.fixture(scope="module")
def chadet():
    torch.manual_seed(0)
    return LoadedModel(Chadet(ChadetConfig.for_domain("outdoor")), "chadet (test)", "random init")


def _run(reader: Reader, chadet: LoadedModel, path: Path, **options) -> object:
    return run_pipeline(reader, [chadet], "kitti", "street", Output(save=path), PipelineOptions(**options), console=QUIET)


def test_frame_ranges_keep_the_sequence_positions_on_the_timeline(make_frames):
    reader = ListReader(make_frames(10))
    view, positions = select_frames(reader, "2:9:3")
    assert list(positions) == [2, 5, 8] and [f.id.frame for f in view] == ["2", "5", "8"]
    view, positions = select_frames(reader, None)
    assert list(positions) == list(range(10)) and len(view) == 10
    assert list(select_frames(reader, "4")[1]) == [4]


def test_stage_and_head_selection_text():
    assert parse_selection("all", "--stages") is None
    assert parse_selection("none", "--stages") == ()
    assert parse_selection("2, 0,2", "--heads") == (0, 2)


def test_ctrl_c_keeps_the_frames_done_in_a_complete_file(make_frames, chadet, tmp_path, read_rrd):
    path = tmp_path / "run.rrd"
    summary = _run(ListReader(make_frames(5), interrupt_at=2), chadet, path, stages=())
    assert summary.interrupted and summary.frames == 2
    verify = subprocess.run([str(Path(sys.executable).with_name("rerun")), "rrd", "verify", str(path)],
                            capture_output=True, text=True, timeout=60)
    assert verify.returncode == 0, verify.stderr
    rec = read_rrd(path)
    assert [f for f, _ in rec["/world/camera/prediction"]] == [0, 1]
    assert "interrupted" in rec["/info"][-1][1]["TextDocument:text"][0]
    assert [p.name for p in tmp_path.iterdir()] == ["run.rrd"]      # no temporary file left


def test_ctrl_c_while_the_recording_is_set_up_keeps_a_complete_empty_file(make_frames, chadet, tmp_path, read_rrd,
                                                                         monkeypatch):
    # The blueprint reaches the file before any frame: Ctrl-C then is still an interruption.
    from chadet_viz.logger import RecordingLogger

    def interrupted_setup(self, model_names):
        raise KeyboardInterrupt

    monkeypatch.setattr(RecordingLogger, "log_setup", interrupted_setup)
    path = tmp_path / "run.rrd"
    summary = _run(ListReader(make_frames(3)), chadet, path, stages=())
    assert summary.interrupted and summary.frames == 0
    assert "/world/camera/prediction" not in read_rrd(path)
    assert [p.name for p in tmp_path.iterdir()] == ["run.rrd"]


def test_a_failed_run_leaves_no_file(make_frames, chadet, tmp_path):
    with pytest.raises(ValueError, match="corrupt"):
        _run(ListReader(make_frames(4), fail_at=1), chadet, tmp_path / "run.rrd", stages=())
    assert list(tmp_path.iterdir()) == []


def test_overwrite_replaces_only_when_asked(make_frames, chadet, tmp_path):
    path = tmp_path / "run.rrd"
    path.write_bytes(b"old")
    with pytest.raises(RecordingError, match="already exists"):
        _run(ListReader(make_frames(1)), chadet, path, stages=())
    run_pipeline(ListReader(make_frames(1)), [chadet], "kitti", "street", Output(save=path, overwrite=True),
                 PipelineOptions(stages=()), console=QUIET)
    assert path.read_bytes()[:3] != b"old"


def test_knockouts_and_ply_export_are_opt_in_outputs(make_frames, chadet, tmp_path, read_rrd):
    path = tmp_path / "run.rrd"
    _run(ListReader(make_frames(1)), chadet, path, stages=(0, 3), heads=(1,), knockouts=True,
         ply_dir=tmp_path / "ply", max_points=300)
    rec = read_rrd(path)
    heads = sorted(e for e in rec if e.startswith("/attention"))
    assert heads == [f"/attention/stage_{k}/head_1/{kind}" for k in (0, 3)
                     for kind in ("entropy", "knockout", "max_weight", "output", "query")]
    assert sorted(p.name for p in (tmp_path / "ply").iterdir()) == ["000000.ply"]
    names = {row["ViewBlueprint:display_name"][0] for rows in read_rrd.blueprint(path).values()
             for _, row in rows if "ViewBlueprint:display_name" in row}
    assert "head 1: knock-out change (m, ±1)" in names and not [n for n in names if n.startswith("head 0:")]


def test_trajectory_from_dataset_poses_starts_at_the_origin(make_frames):
    frames = make_frames(3, pose=True)
    for f in frames:
        f.pose[:3, 3] += [5.0, -2.0, 100.0]        # the dataset's own world
    trajectory = CameraTrajectory()
    centres = []
    for f in frames:
        centres.append(trajectory.update(f)[:3, 3])
        np.testing.assert_array_equal(trajectory.centre, centres[-1])
    np.testing.assert_allclose(np.array(centres)[:, 2], [0.0, 0.1, 0.2], atol=1e-9)
    np.testing.assert_allclose(centres[0], 0.0, atol=1e-12)
    assert trajectory.source == "dataset"


def test_trajectory_chains_the_pose_network_without_poses(make_frames):
    torch.manual_seed(0)
    frames = make_frames(3, height=64, width=128)
    moving = PoseNet()              # a fresh one outputs the identity: give it a motion to chain
    torch.nn.init.normal_(moving.to_pose.weight, std=0.01)
    trajectory = CameraTrajectory(moving)
    poses = [trajectory.update(f) for f in frames]
    np.testing.assert_allclose(poses[0], np.eye(4))
    with torch.inference_mode():
        image = [torch.from_numpy(f.rgb).permute(2, 0, 1)[None].float() / 255 for f in frames]
        step = trajectory.pose_net(image[1], image[0])[0].double().numpy()
    np.testing.assert_allclose(poses[1], step, atol=1e-6)
    assert not np.allclose(poses[2], poses[1]) and trajectory.source == "pose network"


def test_trajectory_without_any_pose_stays_at_the_origin(make_frames):
    trajectory = CameraTrajectory()
    assert all(np.array_equal(trajectory.update(f), np.eye(4)) for f in make_frames(2))
    assert trajectory.source == "none"
