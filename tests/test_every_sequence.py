"""Without --seq, eval, train and the app go over every sequence of a dataset: every KITTI drive
(a KITTI reader reads one); the other datasets' readers already read their whole split."""
from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from chadet_core.data.kitti import kitti_drives, write_kitti_drive
from chadet_core.data.open import sequences_of
from chadet_core.errors import DataError
from chadet_viz.cli import app

runner = CliRunner()
DRIVES = ["2011_09_26_drive_0005_sync", "2011_09_28_drive_0002_sync"]


@pytest.fixture
def two_drives(tmp_path, kitti_frames):
    root = tmp_path / "kitti"
    write_kitti_drive(root, kitti_frames, drive="0005", first_depth_id=1)
    write_kitti_drive(root, kitti_frames[:5], date="2011_09_28", drive="0002", first_depth_id=1)
    return root


def test_every_drive_with_images_and_depth_is_a_sequence(two_drives, tmp_path, kitti_frames):
    assert kitti_drives(two_drives) == DRIVES and sequences_of("kitti", two_drives) == DRIVES
    assert sequences_of("void", tmp_path) == [None]
    # Raw images without sparse depth (or the reverse) are no sequence to run.
    import shutil

    shutil.rmtree(two_drives / "data_depth_velodyne" / "val" / DRIVES[1])
    assert kitti_drives(two_drives) == DRIVES[:1]
    (tmp_path / "empty").mkdir()
    with pytest.raises(DataError, match="no KITTI drives found"):
        kitti_drives(tmp_path / "empty")


def test_eval_without_seq_scores_every_drive(tmp_path):
    from chadet_core.data.synthetic import SyntheticWorld

    # Full KITTI frames: eval crops them to 352x1216 as it does real drives.
    frames = SyntheticWorld("street", 7, 352, 1216).render_sequence(5)
    root = tmp_path / "kitti"
    write_kitti_drive(root, frames, drive="0005", first_depth_id=1)
    write_kitti_drive(root, frames[:4], date="2011_09_28", drive="0002", first_depth_id=1)
    out = tmp_path / "eval.json"
    result = runner.invoke(app, ["eval", "--dataset", "kitti", "--root", str(root), "--ckpt", "nearest",
                                 "--out", str(out)])
    assert result.exit_code == 0, result.output
    report = json.loads(out.read_text())["reports"][0]
    assert report["frames"] == 3 + 2            # ids 1..3 and 1..2 have depth and ground truth
    assert sorted(set(report["worlds"].values())) == [f"kitti/{d}" for d in DRIVES]
    assert "over 2 worlds" in result.output


def test_the_app_without_seq_writes_one_recording_per_drive(two_drives, tmp_path, monkeypatch, street_weights, read_rrd):
    monkeypatch.chdir(tmp_path)
    args = ["kitti", "--root", str(two_drives), "--crop", "none", "--ckpt", str(street_weights), "--stages", "none"]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    written = sorted(p.name for p in (tmp_path / "recordings").iterdir())
    assert written == [f"kitti_{d}.rrd" for d in DRIVES]
    assert len(read_rrd(str(tmp_path / "recordings" / written[1]))["/world/camera/prediction"]) == 3
    # A second run stops before any work, naming the first recording in its way.
    again = runner.invoke(app, args)
    assert again.exit_code == 2 and f"kitti_{DRIVES[0]}.rrd already exists" in again.output
    # One --save for two drives is refused in one line.
    saved = runner.invoke(app, [*args, "--save", str(tmp_path / "one.rrd")])
    assert saved.exit_code == 2 and "2 drives under" in saved.output and "--save is for one" in saved.output
    assert not (tmp_path / "one.rrd").exists()
