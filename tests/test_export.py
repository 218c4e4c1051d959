"""ONNX export: ONNX Runtime agrees with PyTorch at any size, rejects bad input with the
network's own errors, and an existing file is never replaced unless asked."""
from __future__ import annotations

import pytest
import torch
from typer.testing import CliRunner

from chadet_core.benchmark import BenchCase, _run_case
from chadet_core.inference.onnx import OnnxDepthModel, export_onnx
from chadet_core.model import Chadet
from chadet_core.model.inputs import synthetic_inputs

runner = CliRunner()


@pytest.fixture(scope="module")
def network(untrained_chadet) -> Chadet:
    net = untrained_chadet()
    # A steep random output head spreads the depths over roughly 3-75 m like a trained
    # network's, including the far range where depth is most sensitive to the logit
    # (dZ/dz ~ Z^2), so the tolerance is tested where it is hardest to meet; it also makes
    # the output depend on the whole decoder, not only on the quasi-dense prior.
    with torch.no_grad():
        net.output_head.weight.mul_(3.0)
    return net


@pytest.fixture(scope="module")
def exported(network, tmp_path_factory):
    path = tmp_path_factory.mktemp("onnx") / "chadet.onnx"
    # Unoptimised: the graph optimiser would double the export time; ONNX Runtime folds the
    # same constants when it loads the file.
    export_onnx(network, path, optimize=False)
    return path


@pytest.fixture(scope="module")
def runtime(exported) -> OnnxDepthModel:
    return OnnxDepthModel(exported)


@pytest.mark.parametrize("batch,height,width", [(1, 64, 96), (2, 72, 136)])
def test_onnx_runtime_agrees_with_pytorch_within_a_millimetre(network, runtime, batch, height, width):
    # Neither size is the one traced (75 x 110): height, width and batch are really dynamic,
    # and 72 x 136 is not a multiple of 16, so the in-graph padding and window masks run.
    inputs = synthetic_inputs(batch, height, width, seed=3)
    with torch.inference_mode():
        reference = network(*inputs)
        depth = runtime(*inputs)
    assert depth.shape == (batch, 1, height, width) and depth.dtype == torch.float32
    assert reference.max() - reference.min() > 20  # a trained-like spread of depths
    assert (depth - reference).abs().max().item() < 1e-3


@pytest.mark.parametrize(
    "mutate, message",
    [
        (lambda i, s, k: (i[:, :2], s, k), r"image must be \(B, 3, H, W\)"),
        (lambda i, s, k: (i, s[..., :-1], k), "does not match"),
        (lambda i, s, k: (i, s, k[:, :2]), "K must be"),
        (lambda i, s, k: (i, s.long(), k), "floating-point"),
        (lambda i, s, k: (i * 255, s, k), "divide uint8"),
    ],
)
def test_bad_input_raises_the_networks_value_error_before_onnx_runtime(runtime, mutate, message):
    image, sparse, K = synthetic_inputs(1, 32, 48)
    with pytest.raises(ValueError, match=message):
        runtime(*mutate(image, sparse, K))


def test_a_single_K_is_broadcast_and_the_model_loads_by_path(network, exported):
    from chadet_core.inference.predictor import load_depth_model, parameter_count

    model, name = load_depth_model(exported)
    assert isinstance(model, OnnxDepthModel) and name == "chadet-onnx (chadet.onnx)"
    assert parameter_count(model) == sum(p.numel() for p in network.parameters())
    image, sparse, K = synthetic_inputs(2, 48, 64)
    torch.testing.assert_close(model(image, sparse, K[0]), model(image, sparse, K))


def test_export_refuses_to_overwrite(network, exported, tmp_path):
    from chadet_core.inference.weights import save_weights
    from chadet_viz.cli import app

    before = exported.read_bytes()
    with pytest.raises(FileExistsError, match="overwrite"):
        export_onnx(network, exported)
    weights = tmp_path / "w.safetensors"
    save_weights(weights, network)
    result = runner.invoke(app, ["export", "--ckpt", str(weights), "--onnx", str(exported)])
    assert result.exit_code == 2
    assert "already exists" in result.output and "--overwrite" in result.output
    assert exported.read_bytes() == before


def test_a_file_that_is_not_a_chadet_export_is_refused(tmp_path):
    from chadet_core.errors import CheckpointError

    bogus = tmp_path / "other.onnx"
    bogus.write_bytes(b"not a protobuf")
    with pytest.raises(CheckpointError, match="not a loadable ONNX model"):
        OnnxDepthModel(bogus)
    with pytest.raises(CheckpointError, match="not found"):
        OnnxDepthModel(tmp_path / "missing.onnx")


def test_the_benchmark_runs_the_onnx_backend(exported):
    r = _run_case(BenchCase("chadet", 48, 32, batch=2, runs=2, warmup=1, backend="onnx", onnx_path=str(exported)))
    assert r["status"] == "ok" and r["backend"] == "onnx"
    assert 0 < r["median_ms"] <= r["p90_ms"] and r["gflops"] > 0


@pytest.mark.slow
def test_fixed_size_export_from_the_command_line(network, tmp_path):
    from chadet_core.inference.weights import save_weights
    from chadet_viz.cli import app

    weights, onnx = tmp_path / "w.safetensors", tmp_path / "fixed.onnx"
    save_weights(weights, network)
    result = runner.invoke(app, ["export", "--ckpt", str(weights), "--onnx", str(onnx), "--height", "64", "--width", "96"])
    assert result.exit_code == 0, result.output
    assert "max |difference|" in result.output
    model = OnnxDepthModel(onnx)
    assert model.size == (64, 96)
    with pytest.raises(ValueError, match="exported for 64x96"):
        model(*synthetic_inputs(1, 64, 128))


def test_loading_an_onnx_model_does_not_import_the_benchmark():
    """No import circle benchmark <-> export <-> inference: a user who only runs an exported
    model never loads the benchmark (its process pool and `resource` limits)."""
    import subprocess
    import sys

    code = ("import sys, chadet_core.inference.predictor, chadet_core.inference.onnx; "
            "print(sorted(m for m in sys.modules if m in ('chadet_core.benchmark', 'resource')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]", out


@pytest.mark.slow
@pytest.mark.parametrize("variant", ["INVERTED_RESIDUAL_GROUPNORM", "STEM_KEYS_GROUPNORM",
                                     "STEM_KEYS_GROUPNORM_DEPTH_FULL"])
def test_the_groupnorm_variants_export_too(variant, tmp_path):
    # GroupNorm is not folded like BatchNorm, so it reaches the exporter as its own operator; the
    # stem variant also adds the positional encoding to the attention's keys; the last one has
    # the full-resolution level.
    from chadet_core.inference.onnx import max_difference
    from chadet_core.model import ChadetConfig
    from chadet_core.model import config as configs

    torch.manual_seed(0)
    net = Chadet(ChadetConfig.for_domain("indoor", **getattr(configs, variant)))
    with torch.no_grad():
        net.output_head.weight.mul_(3.0)
    path = export_onnx(net, tmp_path / "variant.onnx", optimize=False)
    assert max_difference(net, OnnxDepthModel(path), 72, 136) < 1e-3      # metres
