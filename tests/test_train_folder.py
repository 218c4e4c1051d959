"""Fine-tuning on your own folder: `chadet-viz train --dataset folder`, its neighbours, gaps, sizes
and optional poses."""
from __future__ import annotations

import numpy as np
import pytest
from typer.testing import CliRunner

from chadet_core.data.depth_io import write_depth_png, write_rgb
from chadet_core.data.folder import FolderReader
from chadet_core.errors import DataError
from chadet_viz.cli import app

runner = CliRunner()


def _write_folder(root, frames, stems=None, ground_truth=False):
    stems = stems or [f"{i:06d}" for i in range(len(frames))]
    for stem, frame in zip(stems, frames):
        write_rgb(root / "image" / f"{stem}.png", frame.rgb)
        write_depth_png(root / "sparse_depth" / f"{stem}.png", frame.sparse_depth)
        if ground_truth:
            write_depth_png(root / "ground_truth" / f"{stem}.png", frame.gt_depth)
    np.savetxt(root / "K.txt", frames[0].K)
    return root


@pytest.fixture(scope="module")
def street(tmp_path_factory):
    from chadet_core.data.synthetic import SyntheticWorld

    frames = SyntheticWorld("street", 11, 64, 224).render_sequence(6)
    return _write_folder(tmp_path_factory.mktemp("robot"), frames), frames


def _steps(recording, entity):
    from rerun.chunk import RrdReader

    rows = []
    for chunk in RrdReader(recording).stream().to_chunks():
        if chunk.entity_path == entity:
            batch = chunk.to_record_batch()
            values = [v[0] for v in batch.column([n for n in batch.schema.names if n.endswith(":scalars")][0]).to_pylist()]
            rows += zip(batch.column("step").to_pylist(), values)
    return sorted(rows)


def test_fine_tuning_on_a_folder_without_poses_or_ground_truth_learns_and_exports(street, tmp_path):
    root, _ = street
    weights, recording = tmp_path / "mine.safetensors", tmp_path / "train.rrd"
    result = runner.invoke(app, ["train", "--dataset", "folder", "--root", str(root), "--like", "kitti", "--steps", "30",
                                 "--batch-size", "2", "--threads", "1", "--out", str(tmp_path / "run"), "--export",
                                 str(weights), "--rerun", str(recording), "--checkpoint-every", "100"])
    assert result.exit_code == 0, result.output
    assert "4 frames with both neighbours, trained as kitti data (street), crop 64x224" in result.output
    losses = _steps(recording, "/train/total")
    assert [step for step, _ in losses] == [10, 20, 30] and losses[-1][1] < losses[0][1], losses
    # Without poses the pose network was trained with it, and is exported beside the weights.
    assert list(tmp_path.glob("mine*posenet*.safetensors"))
    shown = runner.invoke(app, ["folder", str(root), "--ckpt", str(weights), "--stages", "none", "--no-map",
                                "--save", str(tmp_path / "mine.rrd")])
    assert shown.exit_code == 0, shown.output
    assert "6 frames" in shown.output


def test_the_world_comes_from_like_or_from_the_init_weights(street, tmp_path):
    root, _ = street
    base = ["train", "--dataset", "folder", "--root", str(root), "--steps", "1", "--out", str(tmp_path / "run")]
    result = runner.invoke(app, base)
    assert result.exit_code == 2 and "needs --like kitti or --like void" in result.output
    result = runner.invoke(app, [*base, "--like", "moon"])
    assert result.exit_code == 2 and "--like must be one of kitti, void" in result.output
    result = runner.invoke(app, ["train", "--dataset", "synthetic-street", "--like", "kitti", "--out", str(tmp_path)])
    assert result.exit_code == 2 and "--like is for --dataset folder" in result.output
    # Fine-tuning the shipped room weights: the folder is trained as the room data they came from.
    from chadet_core.inference.predictor import shipped_weights

    result = runner.invoke(app, [*base, "--init", str(shipped_weights("room")), "--batch-size", "1", "--threads", "1"])
    assert result.exit_code == 0, result.output
    assert "trained as void data (room), crop 64x224" in result.output
    # ... and its pose network starts from the room's shipped one, as the checkpoint records.
    from chadet_core.inference.poses import shipped_pose_weights
    from chadet_core.inference.weights import load_training_checkpoint

    assert "the pose network starts from posenet_room.safetensors" in result.output
    state = load_training_checkpoint(tmp_path / "run" / "checkpoint.pt")
    assert state["train_config"]["pose_init"] == str(shipped_pose_weights("room"))


def test_a_folder_too_short_for_neighbours_is_one_line(street, tmp_path):
    _, frames = street
    root = _write_folder(tmp_path / "two", frames[:2])
    result = runner.invoke(app, ["train", "--dataset", "folder", "--root", str(root), "--like", "kitti", "--steps", "1",
                                 "--out", str(tmp_path / "run")])
    assert result.exit_code == 2 and "two: no frame has both a previous and a next frame" in result.output


def test_a_gap_in_the_numbered_stems_cuts_the_sequence(street, tmp_path):
    _, frames = street
    root = _write_folder(tmp_path / "gap", frames, stems=["000000", "000001", "000002", "000010", "000011", "000012"])
    reader = FolderReader(root, with_neighbours=True)
    assert reader.frame_names == ["000001", "000011"]
    assert [n.id.frame for n in reader[1].neighbours] == ["000010", "000012"]


def test_neighbours_of_another_size_are_refused(street, tmp_path):
    _, frames = street
    root = _write_folder(tmp_path / "sizes", frames[:3])
    write_rgb(root / "image" / "000002.png", frames[2].rgb[:32])
    write_depth_png(root / "sparse_depth" / "000002.png", frames[2].sparse_depth[:32])
    with pytest.raises(DataError, match="frame 000001 is 64x224 but its neighbour 000002 is 32x224"):
        FolderReader(root, with_neighbours=True)[0]


def test_poses_give_every_frame_and_neighbour_its_camera(street, tmp_path):
    _, frames = street
    root = _write_folder(tmp_path / "posed", frames[:3])
    poses = [np.eye(4)[:3].copy() for _ in range(3)]
    for i, pose in enumerate(poses):
        pose[2, 3] = 0.5 * i
    np.savetxt(root / "poses.txt", [p.reshape(-1) for p in poses])
    frame = FolderReader(root, with_neighbours=True)[0]
    assert frame.pose[2, 3] == 0.5 and [n.pose[2, 3] for n in frame.neighbours] == [0.0, 1.0]
    np.savetxt(root / "poses.txt", [p.reshape(-1) for p in poses[:2]])
    with pytest.raises(DataError, match="poses.txt: expected 3 rows .* found 2 rows of 12"):
        FolderReader(root)
