"""The command line as a user runs it."""
from __future__ import annotations

import pytest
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
    from chadet_core.model import Chadet, ChadetConfig

    total = sum(p.numel() for p in Chadet(ChadetConfig.for_domain("outdoor")).parameters())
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


def test_a_bug_is_reported_as_one_with_exit_code_1_and_its_traceback_under_debug(monkeypatch):
    import numpy as np

    from chadet_core.model import Chadet

    def broken(self, *args, **kwargs):
        np.zeros(3).reshape(2, 2)      # a ValueError from inside numpy: a bug, not bad input

    monkeypatch.setattr(Chadet, "__init__", broken)
    result = runner.invoke(app, ["info"])
    assert result.exit_code == 1
    assert "Internal error: ValueError: cannot reshape" in result.output and "--debug" in result.output
    assert "Traceback (most recent call last)" not in result.output
    assert not result.output.startswith("Error:")        # not reported as bad input
    debugged = runner.invoke(app, ["--debug", "info"])
    assert isinstance(debugged.exception, ValueError) and "cannot reshape" in str(debugged.exception)
    monkeypatch.setenv("CHADET_DEBUG", "1")
    assert isinstance(runner.invoke(app, ["info"]).exception, ValueError)


def test_bad_input_and_os_errors_are_one_line_with_exit_code_2_and_keep_their_cause(monkeypatch):
    from chadet_core.errors import UserInputError
    from chadet_core.model import Chadet
    from chadet_viz.commands.common import parse_int_range

    result = runner.invoke(app, ["train", "--dataset", "synthetic-room", "--seeds", "1:x"])
    assert result.exit_code == 2 and "Error: --seeds '1:x' must be N, A:B" in result.output
    assert "Traceback" not in result.output and "Internal error" not in result.output
    result = runner.invoke(app, ["train", "--dataset", "synthetic-room", "--network", "resnet"])
    assert result.exit_code == 2
    assert "--network must be one of chadet, chadet-paper, got 'resnet'" in result.output

    def disk_full(self, *args, **kwargs):
        raise OSError(28, "No space left on device", "/data/out.json")

    monkeypatch.setattr(Chadet, "__init__", disk_full)
    result = runner.invoke(app, ["info"])
    assert result.exit_code == 2 and "Error: /data/out.json: No space left on device" in result.output
    # The cause is kept, for --debug and for library callers (raise ... from exc).
    with pytest.raises(UserInputError) as caught:
        parse_int_range("x:y", "--seeds")
    assert isinstance(caught.value.__cause__, ValueError) and isinstance(caught.value, ValueError)


@pytest.mark.parametrize("command", ["kitti", "void", "nyuv2", "folder", "demo"])
def test_every_run_command_offers_the_shared_options_with_one_set_of_defaults(command):
    """The shared options are repeated in each command's signature (Typer's Annotated form):
    each must offer all of them, under the same flags, with `RunArgs`'s defaults."""
    from dataclasses import fields

    import typer.main

    from chadet_viz.commands.run import RunArgs

    click_command = typer.main.get_command(app).commands[command]
    params = {p.name: p for p in click_command.params}
    reference = typer.main.get_command(app).commands["kitti"]
    for f in fields(RunArgs):
        assert f.name in params, (command, f.name)
        assert params[f.name].default == f.default, (command, f.name)
        assert params[f.name].opts == next(p.opts for p in reference.params if p.name == f.name), (command, f.name)


def test_shared_flags_parse_into_run_args(monkeypatch):
    from chadet_viz.commands import run

    seen = {}
    monkeypatch.setattr(run, "_execute", lambda *a: seen.setdefault("args", a[-1]))
    result = runner.invoke(app, ["demo", "--frames", "0:4", "--overwrite", "--no-map", "--map-points", "10",
                                 "--stages", "none", "--no-rrd-footer"])
    assert result.exit_code == 0, result.output
    assert seen["args"] == run.RunArgs(frames="0:4", overwrite=True, map=False, map_points=10, stages="none",
                                       rrd_footer=False)
