"""The command line as a user runs it."""
from __future__ import annotations

from typer.testing import CliRunner

from chadet_viz.cli import app

runner = CliRunner()


def test_help_lists_every_command_and_each_has_its_own_help():
    result = runner.invoke(app, ["--help"], env={"COLUMNS": "200"})
    assert result.exit_code == 0
    names = [c.name or c.callback.__name__.replace("_", "-") for c in app.registered_commands]
    assert {"demo", "kitti", "void", "nyuv2", "folder", "eval", "train", "synth", "bench", "info"} <= set(names)
    for name in names:
        assert name in result.output, name
        sub = runner.invoke(app, [name, "--help"])
        assert sub.exit_code == 0 and "Usage" in sub.output, (name, sub.output)


def test_info_reports_parameter_counts_and_versions():
    from chadet_core.model import Chadet

    total = sum(p.numel() for p in Chadet().parameters())
    result = runner.invoke(app, ["info"])
    assert result.exit_code == 0, result.output
    assert f"{total:,}" in result.output
    assert "rgb_encoder" in result.output and "torch" in result.output and "rerun-sdk" in result.output


def test_bad_option_exits_non_zero_without_traceback():
    result = runner.invoke(app, ["info", "--domain", "space"])
    assert result.exit_code == 2
    assert "Traceback" not in result.output


def test_the_footer_option_states_the_apps_frame_limit():
    from chadet_viz.recording import FOOTER_MAX_FRAMES

    result = runner.invoke(app, ["kitti", "--help"], env={"COLUMNS": "400"})
    assert f"most {FOOTER_MAX_FRAMES} frames" in result.output
