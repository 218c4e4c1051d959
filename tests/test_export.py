"""ONNX export: ONNX Runtime agrees with PyTorch at any size, rejects bad input with the
network's own errors, and an existing file is never replaced unless asked."""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from chadet_core.benchmark import BenchCase, _run_case
from chadet_core.data.frame import Frame, FrameId
from chadet_core.inference.onnx import OnnxDepthModel, export_onnx
from chadet_core.inference.weights import load_weights
from chadet_core.model import Chadet
from chadet_core.model.inputs import synthetic_inputs
from chadet_core.training.train import TrainConfig, Trainer

runner = CliRunner()
DATASETS = {"outdoor": "synthetic-street", "indoor": "synthetic-room"}


def _random_frames(max_depth: float, n: int = 2, height: int = 96, width: int = 128) -> list[Frame]:
    """Random frames with dense ground truth in the domain's range and ~5 % sparse points."""
    rng = np.random.default_rng(0)
    K = np.array([[0.8 * width, 0.0, width / 2 - 0.5], [0.0, 0.8 * width, height / 2 + 0.25], [0.0, 0.0, 1.0]])
    frames = []
    for i in range(n):
        dense = rng.uniform(0.05 * max_depth, 0.8 * max_depth, (height, width)).astype(np.float32)
        sparse = np.where(rng.random((height, width)) < 0.05, dense, 0).astype(np.float32)
        frames.append(Frame(rgb=rng.integers(0, 256, (height, width, 3), dtype=np.uint8), sparse_depth=sparse,
                            K=K, id=FrameId("random", "s", f"{i}"), gt_depth=dense))
    return frames


def _trained_network(domain: str, out_dir: Path) -> Chadet:
    """The network a default training run builds for `domain`, as `train` writes it: two steps on
    random frames, exported with its BatchNorm statistics recomputed over two batches (statistics
    far from the initial 0 / 1, so the exporter's BatchNorm handling is exercised)."""
    dataset = DATASETS[domain]
    config = TrainConfig(dataset=dataset, domain=domain, supervision="gt", steps=2, batch_size=2, crop=(64, 96),
                         checkpoint_every=1000, log_every=1000)
    trainer = Trainer(config, _random_frames(config.model_config().max_depth), out_dir)
    trainer.fit()
    trainer.export(out_dir / "chadet_trained.safetensors", {}, recalibrate_batches=2)
    net = load_weights(out_dir / "chadet_trained.safetensors")
    assert net.config.same_network(TrainConfig(dataset=dataset, domain=domain).model_config())
    norms = [m for m in net.modules() if isinstance(m, torch.nn.BatchNorm2d)]
    means = torch.cat([m.running_mean for m in norms])
    variances = torch.cat([m.running_var for m in norms])
    assert norms and means.abs().mean() > 0.05 and (variances - 1).abs().max() > 0.5
    # The trained output head still has its small initialisation, which would leave the output
    # within about 1 % of the quasi-dense prior and hide any decoder mismatch. A random head whose
    # correction has a standard deviation of 1.5 logits spreads the depths over the domain's range
    # like a trained network's, including the far range where depth is most sensitive to the
    # logit (dZ/dz ~ Z^2), and the output depends on the whole decoder. A steeper head would pin
    # most pixels to min_d or max_d, where float32 rounding of a saturated sigmoid alone moves
    # the depth by centimetres.
    net.eval()
    with torch.no_grad():
        net.output_head.reset_parameters()
        corrections = []
        hook = net.output_head.register_forward_hook(lambda _m, _i, out: corrections.append(out))
        image, sparse, K = synthetic_inputs(1, 64, 96, seed=5)
        net(image, sparse * (net.config.max_depth / 100.0), K)
        hook.remove()
        scale = 1.5 / corrections[0].std().item()
        net.output_head.weight.mul_(scale)
        net.output_head.bias.mul_(scale)
    return net


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """`trained(domain) -> (network, onnx path, OnnxDepthModel)`, trained and exported once per
    domain."""
    cache: dict[str, tuple[Chadet, Path, OnnxDepthModel]] = {}

    def get(domain: str):
        if domain not in cache:
            out_dir = tmp_path_factory.mktemp(f"trained_{domain}")
            net = _trained_network(domain, out_dir)
            # Unoptimised: the graph optimiser would double the export time; ONNX Runtime folds
            # the same constants when it loads the file.
            path = export_onnx(net, out_dir / "chadet.onnx", optimize=False)
            cache[domain] = (net, path, OnnxDepthModel(path))
        return cache[domain]

    return get


@pytest.fixture(scope="module")
def network(trained) -> Chadet:
    return trained("outdoor")[0]


@pytest.fixture(scope="module")
def exported(trained) -> Path:
    return trained("outdoor")[1]


@pytest.fixture(scope="module")
def runtime(trained) -> OnnxDepthModel:
    return trained("outdoor")[2]


# The outdoor network is the module's (its export is shared with the tests below); the indoor one
# costs an export of its own, as slow as a training test.
@pytest.mark.parametrize("domain", ["outdoor", pytest.param("indoor", marks=pytest.mark.slow)])
@pytest.mark.parametrize("batch,height,width", [(1, 64, 96), (2, 72, 136)])
def test_onnx_export_of_a_default_training_runs_network_agrees_with_pytorch_to_float32_precision(
        trained, domain, batch, height, width):
    # Neither size is the one traced (75 x 110): height, width and batch are really dynamic,
    # and 72 x 136 is not a multiple of 16, so the in-graph padding and window masks run.
    network, _, runtime = trained(domain)
    image, sparse, K = synthetic_inputs(batch, height, width, seed=3)
    sparse = sparse * (network.config.max_depth / 100.0)        # 2-80 m outdoors, 0.2-8 m indoors
    with torch.inference_mode():
        reference = network(image, sparse, K)
        depth = runtime(image, sparse, K)
    assert depth.shape == (batch, 1, height, width) and depth.dtype == torch.float32
    assert reference.max() - reference.min() > 0.2 * network.config.max_depth  # a trained-like spread
    # Float32 rounding alone moves eq. 8's depth by Z^2 / min_d per unit of the sigmoid, and this
    # random head is steep: two PyTorch layouts of the network (BatchNorm folded and channels-last,
    # against eager) differ by up to 0.05 % of the depth outdoors and 0.25 % indoors (the plane
    # pull-push's least squares in float32). A wrong padding, mask or window in the graph moves
    # the pixels it touches by tens of percent.
    relative = (depth - reference).abs() / reference
    assert relative.max().item() < 1e-2 and relative.mean().item() < 1e-3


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


def test_a_batch_run_in_sub_batches_gives_the_whole_batchs_depth(exported):
    image, sparse, K = synthetic_inputs(3, 48, 64, seed=4)
    whole = OnnxDepthModel(exported, max_batch=8)(image, sparse, K)
    # Other batch sizes take other kernels: float32 rounding (2e-5 of the depth measured), nothing more.
    torch.testing.assert_close(OnnxDepthModel(exported)(image, sparse, K), whole, rtol=1e-4, atol=0)
    torch.testing.assert_close(OnnxDepthModel(exported, max_batch=2)(image, sparse, K), whole, rtol=1e-4, atol=0)
    with pytest.raises(ValueError, match="max_batch must be at least 1"):
        OnnxDepthModel(exported, max_batch=0)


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
def test_fixed_size_export_of_the_shipped_weights_from_the_command_line(tmp_path):
    from chadet_core.inference.predictor import shipped_weights
    from chadet_viz.cli import app

    onnx = tmp_path / "fixed.onnx"
    result = runner.invoke(app, ["export", "--ckpt", str(shipped_weights("street")), "--onnx", str(onnx),
                                 "--height", "64", "--width", "96"])
    assert result.exit_code == 0, result.output
    printed = re.search(r"max \|difference\| ([0-9.]+) mm", result.output)
    assert printed is not None, result.output
    # A trained network: 0.28 mm measured (1 and 2 threads) on the check's KITTI-like frame.
    assert float(printed.group(1)) < 1.0, result.output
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
