"""`chadet-viz average`: the weight average of fine-tunes of one network."""
from __future__ import annotations

import torch
from typer.testing import CliRunner

from chadet_core.inference.weights import load_weights, read_weights_metadata, save_weights
from chadet_core.model import Chadet, ChadetConfig
from chadet_viz.cli import app

runner = CliRunner()


def _weights(path, seed: int, step: int, config: ChadetConfig | None = None):
    torch.manual_seed(seed)
    net = Chadet(config)
    for module in net.modules():          # BatchNorm statistics are averaged too: make them differ
        if isinstance(module, torch.nn.BatchNorm2d):
            module.running_mean.normal_()
            module.running_var.uniform_(0.5, 2.0)
    save_weights(path, net, info={"step": step, "seeds": f"{seed}:{seed + 1}"})
    return path


def test_average_is_each_tensors_mean_and_records_its_sources(tmp_path):
    a, b, c = (_weights(tmp_path / f"{n}.safetensors", seed, step) for n, seed, step in
               (("a", 0, 10), ("b", 1, 20), ("c", 2, 30)))
    out = tmp_path / "abc.safetensors"
    result = runner.invoke(app, ["average", str(a), str(b), str(c), "--out", str(out)])
    assert result.exit_code == 0, result.output
    states = [load_weights(p).state_dict() for p in (a, b, c)]
    averaged = load_weights(out).state_dict()
    for key, value in averaged.items():
        if value.is_floating_point():
            torch.testing.assert_close(value, (states[0][key] + states[1][key] + states[2][key]) / 3)
    assert not torch.equal(averaged["output_head.weight"], states[2]["output_head.weight"])
    info = read_weights_metadata(out)["info"]
    assert info["step"] == 30                                        # the last file's info
    assert [s["file"] for s in info["averaged_from"]] == ["a.safetensors", "b.safetensors", "c.safetensors"]
    assert [s["step"] for s in info["averaged_from"]] == [10, 20, 30]


def test_average_refuses_bad_input_in_one_line_with_exit_code_2(tmp_path):
    """Other networks, one file, overwriting, a missing file, a wrong suffix: each is one
    `Error: ...` line on stderr and exit code 2 (bad input, not a bug), and nothing is written."""
    a = _weights(tmp_path / "a.safetensors", 0, 1)
    room = _weights(tmp_path / "room.safetensors", 1, 1, ChadetConfig.for_domain("indoor"))
    existing = tmp_path / "mine.safetensors"
    existing.write_bytes(b"a user's file")
    a_bytes = a.read_bytes()
    cases = [
        (["average", str(a), str(room), "--out", str(tmp_path / "x.safetensors")], "a different network"),
        (["average", str(a), "--out", str(tmp_path / "x.safetensors")], "two or more"),
        (["average", str(a), str(a), "--out", str(existing)], "already exists"),
        (["average", str(a), str(room), "--out", str(a), "--overwrite"], "one of the files being averaged"),
        (["average", str(a), str(tmp_path / "missing.safetensors"), "--out", str(tmp_path / "x.safetensors")],
         "missing.safetensors"),
        (["average", str(a), str(a), "--out", str(tmp_path / "x.pt")], ".safetensors"),
    ]
    for args, message in cases:
        result = runner.invoke(app, args)
        assert result.exit_code == 2, (args, result.output)
        assert result.exception is None or isinstance(result.exception, SystemExit), (args, result.exception)
        lines = result.stderr.splitlines()
        assert len(lines) == 1 and lines[0].startswith("Error: ") and message in lines[0], (args, result.stderr)
        assert "Traceback" not in result.output
    assert existing.read_bytes() == b"a user's file" and a.read_bytes() == a_bytes
    assert not (tmp_path / "x.safetensors").exists() and not (tmp_path / "x.pt").exists()
