"""Any depth-completion network beside CHADET: an entry point `package.module:factory` or a local
torch.hub folder, scored by `eval` and shown by the app exactly as CHADET is; a model that breaks
the contract is refused in one line naming it."""
from __future__ import annotations

import json
import textwrap
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from chadet_core.data.depth_io import write_depth_png, write_rgb
from chadet_viz.cli import app

runner = CliRunner()
EXAMPLE = Path(__file__).parents[1] / "examples" / "own_model"


@pytest.fixture
def example_on_path(monkeypatch):
    monkeypatch.syspath_prepend(str(EXAMPLE))


def test_eval_scores_an_entry_point_and_a_hub_folder_as_it_scores_chadet(tmp_path, example_on_path):
    out = tmp_path / "eval.json"
    result = runner.invoke(app, ["eval", "--dataset", "synthetic-street", "--seeds", "1000000", "--frames-per-seed", "2",
                                 "--ckpt", "normalized_convolution:build", "--ckpt", f"{EXAMPLE}:normalized_convolution",
                                 "--ckpt", "nearest", "--out", str(out)])
    assert result.exit_code == 0, result.output
    entry, hub, nearest = json.loads(out.read_text())["reports"]
    assert entry["model"] == "normalized_convolution:build" and hub["model"] == "own_model:normalized_convolution"
    for report in (entry, hub):
        assert report["frames"] == 2 and report["params"] == 0 and report["stages"] == []
        assert report["metrics"]["RMSE_boundary"] > report["metrics"]["RMSE"] > report["metrics"]["RMSE_interior"] > 0
    # One network, two ways in: the same numbers.
    assert entry["metrics"] == hub["metrics"]
    # A mean of the points in a window is not the nearest point: a real, different model.
    assert entry["metrics"]["RMSE"] != nearest["metrics"]["RMSE"]


def test_folder_compare_shows_an_entry_point_beside_chadet(tmp_path, example_on_path, make_frames, street_weights, read_rrd):
    frames = make_frames(2, height=64, width=224)
    for i, frame in enumerate(frames):
        write_rgb(tmp_path / "data" / "image" / f"{i}.png", frame.rgb)
        write_depth_png(tmp_path / "data" / "sparse_depth" / f"{i}.png", frame.sparse_depth)
        write_depth_png(tmp_path / "data" / "ground_truth" / f"{i}.png", frame.gt_depth)
    np.savetxt(tmp_path / "data" / "K.txt", frames[0].K)
    out = tmp_path / "run.rrd"
    result = runner.invoke(app, ["folder", str(tmp_path / "data"), "--ckpt", str(street_weights), "--compare",
                                 "normalized_convolution:build", "--stages", "none", "--no-map", "--save", str(out)])
    assert result.exit_code == 0, result.output
    rec = read_rrd(str(out))
    for entity in ("/world/camera/compare", "/compare/difference", "/metrics/rmse/compare", "/metrics/rmse_boundary/compare"):
        assert [f for f, _ in rec[entity] if f is not None] == [0, 1], entity
    assert "normalized_convolution:build" in result.output
    # The difference map is the first model's depth minus the entry point's, on its range.
    difference = rec["/compare/difference"][0][1]
    assert any("Tensor" in column for column in difference)

    # Neither model CHADET: an ONNX file of another network against the entry point.
    onnx_path = _foreign_onnx(tmp_path / "theirs.onnx", {"inputs": {"image": "rgb", "sparse": "lidar"}, "depth_scale": 0.001})
    out = tmp_path / "foreign.rrd"
    result = runner.invoke(app, ["folder", str(tmp_path / "data"), "--ckpt", str(onnx_path), "--compare",
                                 "normalized_convolution:build", "--no-map", "--save", str(out)])
    assert result.exit_code == 0, result.output
    rec = read_rrd(str(out))
    for entity in ("/world/camera/prediction", "/compare/difference", "/metrics/rmse", "/metrics/rmse/compare"):
        assert [f for f, _ in rec[entity] if f is not None] == [0, 1], entity
    assert not [e for e in rec if e.startswith(("/attention", "/stages", "/refinement/"))]
    assert "onnx (theirs.onnx)" in result.output and "normalized_convolution:build" in result.output


@pytest.mark.parametrize("factory, message", [
    ("wrong_shape", r"returned depth of shape \(1, 2, 64, 224\) for a 1x3x64x224 image, expected \(1, 1, 64, 224\)"),
    ("nan", "returned NaN or infinite depth"),
    ("negative", "returned negative depth"),
    ("not_a_module", "returned int, expected a torch.nn.Module"),
    ("broken", "forward failed on a 1x3x64x224 frame .RuntimeError: my bug"),
    ("missing", "has no callable missing"),
])
def test_a_model_that_breaks_the_contract_is_one_line_naming_it(tmp_path, monkeypatch, factory, message):
    (tmp_path / "my_models.py").write_text(textwrap.dedent('''
        import torch
        from torch import nn

        class Returning(nn.Module):
            def __init__(self, make):
                super().__init__()
                self.make = make
            def forward(self, image, sparse, K):
                return self.make(sparse)

        def _broken(sparse):
            raise RuntimeError("my bug")

        wrong_shape = lambda: Returning(lambda s: torch.cat([s, s], 1))
        nan = lambda: Returning(lambda s: s * float("nan"))
        negative = lambda: Returning(lambda s: -1.0 - s)
        not_a_module = lambda: 3
        broken = lambda: Returning(_broken)
    '''))
    monkeypatch.syspath_prepend(str(tmp_path))
    result = runner.invoke(app, ["eval", "--dataset", "synthetic-street", "--seeds", "1000000", "--frames-per-seed", "1",
                                 "--ckpt", f"my_models:{factory}"])
    assert result.exit_code == 2 and "Traceback" not in result.output, result.output
    line = result.output.strip().splitlines()[-1]
    assert line.startswith(f"Error: my_models:{factory}: "), line
    assert __import__("re").search(message, line), line


def _foreign_onnx(path: Path, sidecar: dict | None) -> Path:
    """A network that is not CHADET, as ONNX: depth in millimetres from its own input names,
    (max of the LiDAR points in 3x3 + 10 m) x 1000, the image unused but required."""
    import onnx
    from onnx import TensorProto, helper

    batch_hw = ["batch", "height", "width"]
    inputs = [helper.make_tensor_value_info("rgb", TensorProto.FLOAT, [batch_hw[0], 3, *batch_hw[1:]]),
              helper.make_tensor_value_info("lidar", TensorProto.FLOAT, [batch_hw[0], 1, *batch_hw[1:]])]
    output = helper.make_tensor_value_info("depth_mm", TensorProto.FLOAT, [batch_hw[0], 1, *batch_hw[1:]])
    ten = helper.make_tensor("ten", TensorProto.FLOAT, [], [10.0])
    thousand = helper.make_tensor("thousand", TensorProto.FLOAT, [], [1000.0])
    zero = helper.make_tensor("zero", TensorProto.FLOAT, [], [0.0])
    nodes = [helper.make_node("MaxPool", ["lidar"], ["pooled"], kernel_shape=[3, 3], pads=[1, 1, 1, 1]),
             helper.make_node("ReduceMean", ["rgb"], ["grey"], axes=[1], keepdims=1),
             helper.make_node("Mul", ["grey", "zero"], ["nothing"]),
             helper.make_node("Add", ["pooled", "ten"], ["metres"]),
             helper.make_node("Add", ["metres", "nothing"], ["metres_too"]),
             helper.make_node("Mul", ["metres_too", "thousand"], ["depth_mm"])]
    graph = helper.make_graph(nodes, "foreign", inputs, [output], initializer=[ten, thousand, zero])
    onnx.save(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)]), str(path))
    if sidecar is not None:
        (path.parent / (path.name + ".json")).write_text(json.dumps(sidecar))
    return path


def test_eval_scores_an_onnx_file_of_another_network_by_its_sidecar(tmp_path):
    import torch

    from chadet_core.inference.predictor import load_depth_model
    from chadet_core.model.inputs import synthetic_inputs

    path = _foreign_onnx(tmp_path / "theirs.onnx", {"inputs": {"image": "rgb", "sparse": "lidar"}, "depth_scale": 0.001})
    model, name = load_depth_model(path)
    image, sparse, K = synthetic_inputs(2, 32, 48)
    expected = torch.nn.functional.max_pool2d(sparse, 3, 1, 1) + 10.0
    torch.testing.assert_close(model(image, sparse, K), expected)
    out = tmp_path / "eval.json"
    result = runner.invoke(app, ["eval", "--dataset", "synthetic-street", "--seeds", "1000000", "--frames-per-seed", "1",
                                 "--ckpt", str(path), "--out", str(out)])
    assert result.exit_code == 0, result.output
    report = json.loads(out.read_text())["reports"][0]
    assert report["model"] == name == "onnx (theirs.onnx)" and report["params"] == 3 and report["metrics"]["RMSE"] > 0


@pytest.mark.parametrize("sidecar, message", [
    # No sidecar: taken for a CHADET export, which it is not; the message names the sidecar.
    (None, r"not a CHADET ONNX export .* theirs.onnx.json"),
    ({"inputs": {"image": "rgb"}}, "nothing feeds lidar"),
    ({"inputs": {"image": "rgb", "sparse": "points"}}, "no input named points"),
    ({"inputs": {"image": "rgb", "sparse": "lidar"}, "depth_scale": -0.001}, "returned negative depth"),
    ({"inputs": {"image": "rgb", "sparse": "lidar"}, "scale": 2}, "unknown key.* scale"),
])
def test_a_foreign_onnx_file_without_a_fitting_sidecar_is_one_line(tmp_path, sidecar, message):
    path = _foreign_onnx(tmp_path / "theirs.onnx", sidecar)
    result = runner.invoke(app, ["eval", "--dataset", "synthetic-street", "--seeds", "1000000", "--frames-per-seed", "1",
                                 "--ckpt", str(path)])
    assert result.exit_code == 2 and "Traceback" not in result.output, result.output
    assert __import__("re").search(message, result.output.strip().splitlines()[-1]), result.output
