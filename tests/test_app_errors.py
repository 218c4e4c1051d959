"""Bad input reaches the user as one line and exit code 2, never a traceback."""
from __future__ import annotations

import pytest
from typer.testing import CliRunner

from chadet_viz.cli import app

pytestmark = pytest.mark.usefixtures("one_torch_thread", "rerun_strict")
runner = CliRunner()


@pytest.fixture(autouse=True)
def fresh_working_directory(tmp_path, monkeypatch):
    """Default outputs (recordings/<dataset>_<seq>.rrd) land in an empty folder, so a recording
    the user made in the checkout never changes which error comes first."""
    monkeypatch.chdir(tmp_path)


def _fails_in_one_line(args: list[str], *expected: str) -> str:
    result = runner.invoke(app, args)
    assert result.exit_code == 2, result.output
    assert "Traceback" not in result.output
    assert result.exception is None or isinstance(result.exception, SystemExit), result.exception
    message = result.stderr.strip()
    assert message.count("\n") == 0 and message.startswith("Error: "), message
    for text in expected:
        assert text in message, message
    return message


@pytest.fixture
def kitti_args(kitti_drive, street_weights, tmp_path):
    def make(*extra: str, seq: str = "0005", root=None) -> list[str]:
        return ["kitti", "--seq", seq, "--root", str(root or kitti_drive), "--crop", "none",
                "--ckpt", str(street_weights), "--save", str(tmp_path / "out.rrd"), *extra]
    return make


def test_missing_root(kitti_args, tmp_path):
    _fails_in_one_line(kitti_args(root=tmp_path / "nowhere"), "nowhere", "not found")


def test_root_from_neither_option_nor_environment(monkeypatch):
    monkeypatch.delenv("CHADET_KITTI_ROOT", raising=False)
    _fails_in_one_line(["kitti", "--seq", "0005"], "--root", "CHADET_KITTI_ROOT")


def test_root_from_the_environment_is_used(monkeypatch, tmp_path):
    monkeypatch.setenv("CHADET_KITTI_ROOT", str(tmp_path / "from-env"))
    _fails_in_one_line(["kitti", "--seq", "0005"], "from-env")


def test_unknown_sequence_lists_the_ones_found(kitti_args):
    _fails_in_one_line(kitti_args(seq="0099"), "0099", "sequences found", "2011_09_26: 0005")


def test_unreadable_checkpoint(kitti_args, tmp_path):
    bad = tmp_path / "broken.safetensors"
    bad.write_bytes(b"not a safetensors file")
    args = kitti_args()
    args[args.index("--ckpt") + 1] = str(bad)
    _fails_in_one_line(args, "broken.safetensors", "not a readable")


def test_unknown_checkpoint_names_the_baselines(kitti_args):
    args = kitti_args()
    args[args.index("--ckpt") + 1] = "bilateral"
    _fails_in_one_line(args, "bilateral", "nearest")


def test_existing_output_is_never_overwritten(kitti_args, tmp_path):
    existing = tmp_path / "out.rrd"
    existing.write_bytes(b"precious")
    _fails_in_one_line(kitti_args(), "already exists", "--overwrite")
    assert existing.read_bytes() == b"precious"


def test_frame_range_outside_the_sequence(kitti_args, tmp_path):
    _fails_in_one_line(kitti_args("--frames", "2:9"), "2:9", "outside the sequence", "0..3")
    _fails_in_one_line(kitti_args("--frames", "7:"), "outside the sequence")
    _fails_in_one_line(kitti_args("--frames", "a:b"), "start:stop:step")
    assert not (tmp_path / "out.rrd").exists()


@pytest.mark.parametrize("option, value, expected", [
    ("--stages", "4", "stages 0..3"),
    ("--heads", "9", "at most 4 heads"),
    ("--stages", "first", "comma list"),
    ("--query-pixel", "500,10", "outside the 224x64 image"),
    ("--query-pixel", "10,5;300,10", "300,10 is outside the 224x64 image"),
    ("--query-pixel", "10;5", "expected auto or U,V pixel coordinates"),
    ("--query-pixel", ";", "at least one U,V pixel"),
    ("--connect", "http://127.0.0.1:1/", "rerun+http://HOST:PORT/proxy"),
])
def test_bad_options(kitti_args, option, value, expected):
    _fails_in_one_line(kitti_args(option, value), expected)


def test_an_unreachable_viewer(kitti_args):
    _fails_in_one_line(kitti_args("--connect", "rerun+http://127.0.0.1:9/proxy"), "no viewer answers")


def test_spawn_and_serve_exclude_each_other(kitti_args):
    _fails_in_one_line(kitti_args("--spawn", "--serve"), "choose one")
