"""Hard faults injected for real: a file-size limit on a real process (the writer then fails as on
a full disk: EFBIG where a full disk gives ENOSPC), and SIGKILL of a real run. Each test checks
exactly what is left on disk, and that `recover` or `--resume` gets the work back."""
from __future__ import annotations

import os
import resource
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from chadet_core.inference.weights import load_training_checkpoint

BIN = Path(sys.executable).parent
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "CHADET_DEBUG": "0"}
DEMO = ["demo", "--size", "64x224", "--stages", "none"]


def _file_size_limit(limit: int):
    def set_limit() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    return set_limit


def _chadet(*args: str, limit: int | None = None, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([str(BIN / "chadet-viz"), *args], capture_output=True, text=True, env=ENV, timeout=timeout,
                          preexec_fn=None if limit is None else _file_size_limit(limit))


def _verified(path: Path) -> bool:
    return subprocess.run([str(BIN / "rerun"), "rrd", "verify", str(path)], capture_output=True, timeout=120).returncode == 0


def _one_error_line(result: subprocess.CompletedProcess) -> str:
    """The run's only error line; nothing else it printed looks like an error or a traceback."""
    assert result.returncode == 2, (result.stdout, result.stderr)
    errors = [line for line in result.stderr.splitlines() if line.startswith("Error: ")]
    assert len(errors) == 1 and "Traceback" not in result.stderr and "ERROR" not in result.stderr, result.stderr
    return errors[0]


def _names(folder: Path) -> set[str]:
    return {p.name for p in folder.iterdir()}


def _train_args(out: Path, steps: int, recording: Path) -> list[str]:
    return ["train", "--dataset", "synthetic-room", "--seeds", "3", "--frames-per-seed", "3", "--steps", str(steps),
            "--batch-size", "1", "--crop", "64x96", "--known-poses", "--out", str(out), "--checkpoint-every", "10",
            "--schedule", "indoor", "--steps-per-epoch", "1", "--threads", "1", "--rerun", str(recording)]


def _steps_logged(recording: Path, entity: str) -> list[int]:
    from rerun.chunk import RrdReader

    steps = []
    for chunk in RrdReader(recording).stream().to_chunks():
        if chunk.entity_path == entity:
            steps += chunk.to_record_batch().column("step").to_pylist()
    return sorted(steps)


def _wait_for(condition, process: subprocess.Popen, what: str, timeout: float = 180) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        assert process.poll() is None, (what, process.communicate())
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.05)


def test_a_recording_that_cannot_be_written_is_one_line_and_its_frames_are_recoverable(tmp_path, street_weights, read_rrd):
    save = tmp_path / "d.rrd"
    result = _chadet(*DEMO, "--ckpt", str(street_weights), "--save", str(save), limit=1_000_000)
    error = _one_error_line(result)
    assert str(save) in error and "File too large" in error and "chadet-viz recover" in error
    partial = tmp_path / next(iter(_names(tmp_path)))
    assert _names(tmp_path) == {partial.name} and partial.name.startswith("d.rrd.") and partial.name.endswith(".partial")
    assert str(partial) in error and partial.stat().st_size == 1_000_000

    recovered = _chadet("recover", str(partial))
    assert recovered.returncode == 0, recovered.stderr
    assert _names(tmp_path) == {"d.recovered.rrd"} and _verified(tmp_path / "d.recovered.rrd")
    logged = read_rrd(str(tmp_path / "d.recovered.rrd"))
    frames = [f for f, _ in logged["/world/camera/prediction"]]
    assert 0 < len(frames) < 20 and frames == list(range(len(frames)))
    # Counted: every frame with data. The last few may be cut short by the failed write: their
    # entities reach the file in separate chunks, some before it failed.
    counted = {f for rows in logged.values() for f, _ in rows if f is not None}
    assert counted == set(range(len(counted))) and set(frames) <= counted
    assert f"{len(counted)} frames recovered" in recovered.stdout


def test_after_kill_9_the_next_run_names_the_partial_and_recover_keeps_the_frames_done(tmp_path, street_weights, read_rrd):
    save = tmp_path / "d.rrd"
    process = subprocess.Popen([str(BIN / "chadet-viz"), *DEMO, "--ckpt", str(street_weights), "--save", str(save)],
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=ENV)
    partial = tmp_path / f"d.rrd.{process.pid}.partial"
    _wait_for(lambda: partial.exists() and partial.stat().st_size > 300_000, process, "a few frames")
    process.send_signal(signal.SIGKILL)
    process.wait(timeout=30)
    assert _names(tmp_path) == {partial.name}
    assert not _verified(partial)                     # no footer: not a recording as it stands

    # The next run writing there says so, in one line with the command, and writes its own file.
    again = _chadet(*DEMO, "--ckpt", str(street_weights), "--save", str(save), "--frames", "0:2")
    assert again.returncode == 0, again.stderr
    assert f"partial recording of a killed run at {partial}: `chadet-viz recover {partial}`" in again.stderr
    assert _names(tmp_path) == {partial.name, "d.rrd"}

    recovered = _chadet("recover", str(tmp_path))
    assert recovered.returncode == 0, recovered.stderr
    assert _names(tmp_path) == {"d.rrd", "d.recovered.rrd"} and _verified(tmp_path / "d.recovered.rrd")
    logged = read_rrd(str(tmp_path / "d.recovered.rrd"))
    frames = [f for f, _ in logged["/world/camera/prediction"]]
    assert 0 < len(frames) < 20 and frames == list(range(len(frames)))
    counted = {f for rows in logged.values() for f, _ in rows if f is not None}
    assert counted == set(range(len(counted))) and set(frames) <= counted
    assert recovered.stdout.strip() == f"{tmp_path / 'd.recovered.rrd'}: {len(counted)} frames recovered from {partial.name}"
    nothing = _chadet("recover", str(tmp_path))
    assert "no partial recording of a killed run" in _one_error_line(nothing)


def test_recover_leaves_a_running_writers_file_alone(tmp_path):
    from chadet_viz.rrd_files import PartialRecording

    partial = PartialRecording(tmp_path / "live.rrd")
    try:
        result = _chadet("recover", str(partial.path))
        assert "a running process is still writing it" in _one_error_line(result)
        assert "no partial recording" in _one_error_line(_chadet("recover", str(tmp_path)))
    finally:
        partial.release()
    assert partial.path.exists()


def test_two_runs_saving_to_one_name_keep_both_under_names_a_user_sees(tmp_path):
    import rerun.blueprint as rrb

    from chadet_viz.recording import Output, Recording, RecordingError

    save = tmp_path / "run.rrd"
    first, second = (Recording(Output(save=save), rrb.Blueprint(rrb.Spatial2DView())) for _ in range(2))
    first.__enter__().log("a", rr_points())
    with pytest.raises(RecordingError, match=f"{save} appeared while this run wrote it.*kept as {tmp_path / 'run-2.rrd'}"):
        with second as rec:
            rec.log("b", rr_points())
            first.__exit__(None, None, None)          # the other run finishes first
    assert _names(tmp_path) == {"run.rrd", "run-2.rrd"}
    assert _verified(save) and _verified(tmp_path / "run-2.rrd")


def rr_points():
    import rerun as rr

    return rr.Points2D([[0.0, 0.0]])


@pytest.mark.parametrize("what", ["eval", "synth"])
def test_a_file_that_cannot_be_written_is_one_line_and_what_was_there_stays(tmp_path, what):
    if what == "eval":
        target = tmp_path / "e.json"
        target.write_text("my notes")
        args = ["eval", "--dataset", "synthetic-room", "--seeds", "1000005", "--frames-per-seed", "1", "--ckpt", "nearest",
                "--out", str(target), "--overwrite"]
        named = str(target)
    else:
        target = tmp_path / "world"
        args = ["synth", "--world", "room", "--frames", "3", "--out", str(target), "--size", "48x64"]
        named = str(target / "void_release")
    error = _one_error_line(_chadet(*args, limit=1024))
    assert named in error and "File too large" in error
    if what == "eval":
        assert _names(tmp_path) == {"e.json"} and target.read_text() == "my notes"
    else:
        # The frames before the failing file are complete; no temporary file is left.
        assert all(not p.name.startswith(".") for p in target.rglob("*")), sorted(target.rglob("*"))


@pytest.mark.slow
def test_an_onnx_export_that_cannot_be_written_is_one_line(tmp_path):
    target = tmp_path / "m.onnx"
    error = _one_error_line(_chadet("export", "--onnx", str(target), "--height", "64", "--width", "224", limit=100_000))
    assert str(target) in error and "File too large" in error and _names(tmp_path) == set()


def test_a_checkpoint_that_cannot_be_written_keeps_the_last_good_one_and_resume_keeps_one_recording(tmp_path):
    out, recording = tmp_path / "run", tmp_path / "train.rrd"
    checkpoint = out / "checkpoint.pt"
    process = subprocess.Popen([str(BIN / "chadet-viz"), *_train_args(out, 400, recording)], stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True, env=ENV)
    _wait_for(checkpoint.exists, process, "the first checkpoint")
    # The disk fills up: every later write of this process fails.
    resource.prlimit(process.pid, resource.RLIMIT_FSIZE, (100_000, 100_000))
    stdout, stderr = process.communicate(timeout=300)
    error = _one_error_line(subprocess.CompletedProcess(process.args, process.returncode, stdout, stderr))
    assert f"{checkpoint}: File too large" in error
    kept = load_training_checkpoint(checkpoint)
    assert 10 <= kept["step"] < 400 and kept["step"] % 10 == 0
    assert _names(out) == {"checkpoint.pt"}
    assert _names(tmp_path) == {"run", f"train.rrd.{process.pid}.partial"}

    resumed = _chadet(*_train_args(out, kept["step"] + 20, recording), "--resume")
    assert resumed.returncode == 0, resumed.stderr
    assert _names(tmp_path) == {"run", "train.rrd"} and _verified(recording)
    assert _steps_logged(recording, "/train/total") == list(range(10, kept["step"] + 21, 10))


def test_kill_9_of_training_then_resume_keeps_one_recording_from_step_0(tmp_path):
    out, recording = tmp_path / "run", tmp_path / "train.rrd"
    checkpoint = out / "checkpoint.pt"
    process = subprocess.Popen([str(BIN / "chadet-viz"), *_train_args(out, 400, recording)],
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=ENV)
    _wait_for(checkpoint.exists, process, "the first checkpoint")
    time.sleep(1.0)                                    # a few steps past the checkpoint, lost to the kill
    process.send_signal(signal.SIGKILL)
    process.wait(timeout=30)
    step = load_training_checkpoint(checkpoint)["step"]
    assert _names(tmp_path) == {"run", f"train.rrd.{process.pid}.partial"}

    resumed = _chadet(*_train_args(out, step + 20, recording), "--resume")
    assert resumed.returncode == 0, resumed.stderr
    assert f"continues the recording of the earlier attempts (train.rrd.{process.pid}.partial)" in resumed.stdout
    assert _names(tmp_path) == {"run", "train.rrd"} and _verified(recording)
    # One recording; every curve from the first log on, each step once (the steps the kill lost
    # are logged by the resumed run, and the killed run's copies of them are dropped).
    expected = list(range(10, step + 21, 10))
    assert _steps_logged(recording, "/train/total") == expected
    # The held-out frames are predicted after the checkpoint is written: a kill in between loses
    # the checkpoint step's (and only that one's, since the resumed run starts after it).
    validated = _steps_logged(recording, "/validation/frame_0/depth")
    assert validated in (expected, [s for s in expected if s != step]), validated
    from rerun.chunk import RrdReader

    assert len(RrdReader(recording).recordings()) == 1
    # Resumed bit-exactly: a straight run to the same step ends with the same weights.
    straight = tmp_path / "straight"
    assert _chadet(*_train_args(straight, step + 20, tmp_path / "straight.rrd")).returncode == 0
    a, b = load_training_checkpoint(straight / "checkpoint.pt"), load_training_checkpoint(checkpoint)
    assert all(torch.equal(value, b["model"][name]) for name, value in a["model"].items())
