"""`chadet-viz train` and `chadet-viz eval` as a user runs them (tiny synthetic runs)."""
from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from chadet_core.inference.weights import read_weights_metadata
from chadet_viz.cli import app

runner = CliRunner()


def test_train_then_eval_against_a_baseline(tmp_path, read_rrd):
    weights = tmp_path / "w.safetensors"
    recording = tmp_path / "train.rrd"
    args = ["train", "--dataset", "synthetic-room", "--seeds", "3", "--frames-per-seed", "3", "--steps", "2",
            "--batch-size", "1", "--crop", "64x96", "--known-poses", "--out", str(tmp_path / "run"),
            "--checkpoint-every", "1", "--export", str(weights), "--rerun", str(recording), "--threads", "1",
            "--recalibrate-batchnorm", "2"]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    info = read_weights_metadata(weights)["info"]
    assert info["step"] == 2 and info["batchnorm_recalibrated_batches"] == 2
    logged = read_rrd(str(recording))
    assert len(logged["/train/total"]) == 1              # logged every 10 steps and at the end
    assert len(logged["/validation/frame_0/depth"]) == 2   # at each of the two checkpoints
    assert {"/validation/frame_0/depth", "/validation/frame_1/rgb"} <= set(logged)
    # Running again into the same folder must not silently restart the run.
    again = runner.invoke(app, args)
    assert again.exit_code == 2 and "already exists" in again.output
    again = runner.invoke(app, args[:args.index("--export")])
    assert again.exit_code == 2 and "--resume" in again.output

    out = tmp_path / "eval.json"
    result = runner.invoke(app, ["eval", "--dataset", "synthetic-room", "--seeds", "1000005", "--frames-per-seed", "2",
                                 "--ckpt", str(weights), "--ckpt", "nearest", "--out", str(out)])
    assert result.exit_code == 0, result.output
    reports = json.loads(out.read_text())["reports"]
    assert [r["model"] for r in reports] == ["chadet (w.safetensors)", "nearest"]
    assert all(r["frames"] == 2 and r["metrics"]["RMSE"] > 0 for r in reports)
    assert reports[0]["params"] > 1_000_000 and reports[1]["params"] == 0
    # Object boundaries are scored apart: every room frame has some, and for a classical fill they
    # are far harder than the mean. (Not asserted for a network trained 2 steps and recalibrated on
    # 2 one-frame batches: its error is anywhere, and its candidate selection picks the points.)
    assert all(sum("RMSE_boundary" in f for f in r["per_frame"]) == 2 and r["metrics"]["RMSE_boundary"] > 0
               for r in reports)
    assert reports[1]["metrics"]["RMSE_boundary"] > 2 * reports[1]["metrics"]["RMSE"] > 2 * reports[1]["metrics"]["RMSE_interior"]
    assert "boundary RMSE" in result.output and "interior RMSE" in result.output
    # Each decoder stage's own depth is scored too, coarse to fine; a classical fill has none.
    assert [stage["stride"] for stage in reports[0]["stages"]] == [16, 8, 4, 2] and reports[1]["stages"] == []
    assert all(stage["RMSE"] > 0 and stage["RMSE_boundary"] > 0 for stage in reports[0]["stages"])
    assert "decoder stages" in result.output


def test_training_on_held_out_seeds_is_refused(tmp_path):
    result = runner.invoke(app, ["train", "--dataset", "synthetic-street", "--seeds", "1000000", "--out", str(tmp_path)])
    assert result.exit_code == 2 and "held out" in result.output


def test_batchnorm_recalibration_without_an_export_is_refused(tmp_path):
    result = runner.invoke(app, ["train", "--dataset", "synthetic-room", "--seeds", "3", "--recalibrate-batchnorm", "8",
                                 "--out", str(tmp_path)])
    assert result.exit_code == 2 and "--export" in result.output and "Traceback" not in result.output


def test_eval_errors_are_one_line(tmp_path):
    result = runner.invoke(app, ["eval", "--dataset", "kitti", "--root", str(tmp_path / "nowhere"), "--seq", "0005",
                                 "--ckpt", "nearest"])
    assert result.exit_code == 2 and "Traceback" not in result.output and "nowhere" in result.output
    result = runner.invoke(app, ["eval", "--dataset", "moon", "--ckpt", "nearest"])
    assert result.exit_code == 2 and "unknown dataset" in result.output


@pytest.mark.parametrize("poses", ["known", "pose network"])
def test_train_with_rerun_resumes_bit_exactly(tmp_path, poses):
    # A schedule by epoch: the 'short' one stretches to --steps, so a 2-step first run would
    # follow other learning rates than the first half of a 4-step one.
    import torch

    from chadet_core.inference.weights import load_training_checkpoint

    def run(out, steps, *extra):
        known = ["--known-poses"] if poses == "known" else []
        args = ["train", "--dataset", "synthetic-room", "--seeds", "3", "--frames-per-seed", "3", "--steps", str(steps),
                "--batch-size", "1", "--crop", "64x96", *known, "--out", str(out), "--checkpoint-every", "2",
                "--schedule", "indoor", "--steps-per-epoch", "1", "--threads", "1", "--rerun", str(out.with_suffix(f".{steps}.rrd")), *extra]
        result = runner.invoke(app, args)
        assert result.exit_code == 0, result.output

    run(tmp_path / "straight", 4)
    run(tmp_path / "resumed", 2)
    run(tmp_path / "resumed", 4, "--resume")
    a = load_training_checkpoint(tmp_path / "straight" / "checkpoint.pt")
    b = load_training_checkpoint(tmp_path / "resumed" / "checkpoint.pt")
    assert a["step"] == b["step"] == 4
    for name, value in a["model"].items():
        assert torch.equal(value, b["model"][name]), name
    # Trained jointly, the pose network resumes exactly too.
    assert (a["pose_net"] is None) == (b["pose_net"] is None) == (poses == "known")
    for name, value in (a["pose_net"] or {}).items():
        assert torch.equal(value, b["pose_net"][name]), name


def test_eval_out_never_replaces_a_file_without_overwrite(tmp_path):
    out = tmp_path / "results.json"
    out.write_text("my notes")
    args = ["eval", "--dataset", "synthetic-room", "--seeds", "1000005", "--frames-per-seed", "1", "--ckpt", "nearest",
            "--out", str(out)]
    result = runner.invoke(app, args)
    assert result.exit_code == 2 and "already exists" in result.output and out.read_text() == "my notes"
    result = runner.invoke(app, args + ["--overwrite"])
    assert result.exit_code == 0, result.output
    assert json.loads(out.read_text())["reports"][0]["model"] == "nearest"


def test_eval_ablations_report_every_stage_and_the_image(tmp_path, room_weights):
    out = tmp_path / "ablations.json"
    result = runner.invoke(app, ["eval", "--dataset", "synthetic-room", "--seeds", "1000005", "--frames-per-seed", "1",
                                 "--ckpt", str(room_weights), "--ckpt", "pullpush", "--ablations", "--out", str(out)])
    assert result.exit_code == 0, result.output
    names = [r["model"] for r in json.loads(out.read_text())["reports"]]
    assert names == ["chadet (room.safetensors)"] + [f"chadet (room.safetensors) | {label}" for label in (
        "output head zeroed", "grey image", "stage s16 heads dropped", "stage s8 heads dropped",
        "stage s4 heads dropped", "stage s2 heads dropped")] + ["pullpush"]
    assert "RMSE change" in result.output
    # Inference folds BatchNorm in a copy: every variant reports the network's own parameter count.
    reports = json.loads(out.read_text())["reports"]
    assert len({r["params"] for r in reports[:7]}) == 1 and reports[0]["params"] > 1_000_000
    # pullpush, evaluated, is the reference of every variant's paired difference.
    assert all(r["against_reference"]["reference"] == "pullpush" for r in reports[:7])


def test_eval_writes_intervals_over_worlds_and_the_difference_to_pullpush(tmp_path):
    out = tmp_path / "eval.json"
    args = ["eval", "--dataset", "synthetic-room", "--seeds", "1000000:1000002", "--frames-per-seed", "1",
            "--ckpt", "pullpush", "--ckpt", "nearest"]
    result = runner.invoke(app, [*args, "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert "95 % bootstrap intervals over 2 worlds" in result.output and "minus pullpush" in result.output
    pullpush, nearest = json.loads(out.read_text())["reports"]
    assert set(nearest["worlds"].values()) == {"synthetic-room/seed1000000", "synthetic-room/seed1000001"}
    for report in (pullpush, nearest):
        rmse = report["intervals"]["metrics"]["RMSE"]
        assert rmse["worlds"] == 2 and rmse["low"] <= report["metrics"]["RMSE"] <= rmse["high"]
        assert {"RMSE_boundary", "RMSE_interior", "iRMSE"} <= set(report["intervals"]["metrics"])
    assert pullpush["against_reference"] is None
    difference = nearest["against_reference"]["metrics"]["RMSE"]
    assert nearest["against_reference"]["reference"] == "pullpush"
    assert difference["difference"] == pytest.approx(nearest["metrics"]["RMSE"] - pullpush["metrics"]["RMSE"])
    assert difference["low"] <= difference["difference"] <= difference["high"]


def test_eval_reference_must_be_an_evaluated_model(tmp_path):
    result = runner.invoke(app, ["eval", "--dataset", "synthetic-room", "--seeds", "1000000", "--ckpt", "nearest",
                                 "--reference", "linear"])
    assert result.exit_code == 2 and "--reference 'linear'" in result.output and "nearest" in result.output
    assert "Traceback" not in result.output


def test_eval_skips_an_unreadable_frame_and_reports_it_in_the_json(tmp_path):
    from chadet_core.data.depth_io import write_depth_png, write_rgb, write_text
    from chadet_core.data.synthetic import SyntheticWorld

    frames = SyntheticWorld("room", 1_000_003, 48, 64).render_sequence(3)
    folder = tmp_path / "mine"
    for i, frame in enumerate(frames):
        write_rgb(folder / "image" / f"f{i}.png", frame.rgb)
        write_depth_png(folder / "sparse_depth" / f"f{i}.png", frame.sparse_depth)
        write_depth_png(folder / "ground_truth" / f"f{i}.png", frame.gt_depth)
    (folder / "image" / "f1.png").write_bytes(b"\x89PNG truncated")
    write_text(folder / "K.txt", "\n".join(" ".join(map(str, row)) for row in frames[0].K))
    out = tmp_path / "eval.json"
    args = ["eval", "--dataset", "folder", "--root", str(folder), "--eval-dataset", "void", "--ckpt", "nearest",
            "--out", str(out)]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    report = json.loads(out.read_text())["reports"][0]
    assert report["frames"] == 2 and [u["index"] for u in report["unreadable"]] == [1]
    assert "f1.png" in report["unreadable"][0]["reason"] and "skipped 1 frames" in result.output
    result = runner.invoke(app, args + ["--strict", "--overwrite"])
    assert result.exit_code == 2 and "f1.png" in result.output and "Traceback" not in result.output


def test_train_on_a_kitti_drive_with_its_oxts_poses(tmp_path):
    """`--known-poses` on KITTI: the photometric loss warps with the OXTS camera motion, so no
    pose network is trained (none is exported beside the weights)."""
    from chadet_core.data.kitti import write_kitti_drive
    from chadet_core.data.synthetic import SyntheticWorld

    # Full KITTI frames: the reader crops them to 352x1216 as it does real drives.
    drive_dir = write_kitti_drive(tmp_path / "kitti", SyntheticWorld("street", 7, 352, 1216).render_sequence(5),
                                  first_depth_id=1)
    weights = tmp_path / "kitti.safetensors"
    args = ["train", "--dataset", "kitti", "--root", str(tmp_path / "kitti"), "--seq", "0005", "--known-poses",
            "--steps", "2", "--batch-size", "1", "--crop", "64x128", "--threads", "1"]
    result = runner.invoke(app, [*args, "--out", str(tmp_path / "run"), "--export", str(weights)])
    assert result.exit_code == 0, result.output
    assert read_weights_metadata(weights)["info"]["step"] == 2
    assert not list(tmp_path.glob("*posenet*"))
    # Without OXTS packets the same command says that it needs the poses.
    import shutil

    shutil.rmtree(drive_dir / "oxts")
    result = runner.invoke(app, [*args, "--out", str(tmp_path / "r2")])
    assert result.exit_code == 2 and "--known-poses needs camera poses" in result.output


def test_fine_tuning_from_missing_weights_fails_before_rendering(tmp_path):
    result = runner.invoke(app, ["train", "--dataset", "synthetic-room", "--seeds", "3", "--frames-per-seed", "3",
                                 "--steps", "1", "--init", str(tmp_path / "nope.safetensors"), "--out", str(tmp_path / "r")])
    assert result.exit_code == 2 and "nope.safetensors: weights file not found" in result.output
    assert "rendering" not in result.output


def test_a_malformed_scale_or_crop_fails_before_rendering(tmp_path):
    for flag, value in (("--scale", "2:1"), ("--scale", "half"), ("--crop", "0x64")):
        result = runner.invoke(app, ["train", "--dataset", "synthetic-street", flag, value, "--out", str(tmp_path)])
        assert result.exit_code == 2 and flag in result.output and "rendering" not in result.output, result.output
