"""The GPU path's parts that need no GPU: device checks, clocks that wait for the device, the
choice of autocast, and the benchmark's CUDA cases."""
from __future__ import annotations

import time

import pytest
import torch
from typer.testing import CliRunner

from chadet_core.devices import autocast, check_device, resolve_precision, timed
from chadet_core.errors import UserInputError


def test_a_device_this_machine_lacks_is_one_clear_error(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    with pytest.raises(UserInputError, match=r"--device cuda: no CUDA GPU is visible to this torch"):
        check_device("cuda")
    with pytest.raises(UserInputError, match="not a torch device"):
        check_device("gpu0")
    with pytest.raises(UserInputError, match="only cpu and cuda"):
        check_device("meta")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 1)
    assert check_device("cuda:0") == torch.device("cuda:0")
    with pytest.raises(UserInputError, match="has 1 CUDA GPU"):
        check_device("cuda:1")
    assert check_device("cpu") == torch.device("cpu")


def test_the_clock_waits_for_the_device_before_it_stops(monkeypatch):
    calls = []

    def synchronize(device=None):
        calls.append(device)
        time.sleep(0.05)        # the queued kernels finishing

    monkeypatch.setattr(torch.cuda, "synchronize", synchronize)
    with timed("cuda") as clock:
        pass                     # a launch returns at once
    assert len(calls) == 2 and clock.seconds >= 0.05
    calls.clear()
    with timed("cpu") as clock:
        pass
    assert calls == [] and clock.seconds < 0.05


def test_predictor_latency_is_timed_on_the_device(monkeypatch, make_frames, untrained_chadet):
    from chadet_core.inference import predictor as module

    devices = []
    real = module.timed

    def spy(device):
        devices.append(device)
        return real(device)

    monkeypatch.setattr(module, "timed", spy)
    prediction = module.Predictor(untrained_chadet(), "chadet", "cpu").predict(make_frames(1, 64, 224)[0])
    assert devices == ["cpu"] and prediction.latency_s > 0
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    with pytest.raises(UserInputError, match="no CUDA GPU"):
        module.Predictor(untrained_chadet(), "chadet", "cuda")


def test_auto_precision_is_bf16_only_where_the_device_runs_it_natively(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_bf16_supported", lambda: True)
    assert resolve_precision("auto", "cuda") == "bf16"
    monkeypatch.setattr(torch.cuda, "is_bf16_supported", lambda: False)
    assert resolve_precision("auto", "cuda") == "fp32"
    monkeypatch.setattr(torch.ops.mkldnn, "_is_mkldnn_bf16_supported", lambda: False)
    assert resolve_precision("auto", "cpu") == "fp32"
    assert resolve_precision("fp16", "cuda") == "fp16" and resolve_precision("fp32", "cuda") == "fp32"
    with pytest.raises(UserInputError, match="precision must be one of"):
        resolve_precision("int8", "cpu")


def test_autocast_runs_the_matmuls_in_the_chosen_precision():
    a = torch.randn(4, 4)
    with autocast("bf16", "cpu"):
        assert (a @ a).dtype == torch.bfloat16
    with autocast("fp32", "cpu"):
        assert (a @ a).dtype == torch.float32


def test_the_benchmark_times_cuda_in_each_precision():
    from chadet_core.benchmark import make_cases

    cases = make_cases(["chadet", "nearest"], [(1216, 352)], [1, 8], ["eager", "cuda"], data=False)
    cuda = [(c.batch, c.precision) for c in cases if c.backend == "cuda"]
    assert cuda == [(1, "fp32"), (1, "bf16"), (1, "fp16"), (8, "fp32"), (8, "bf16"), (8, "fp16")]
    assert {c.precision for c in cases if c.backend != "cuda"} == {"fp32"}


def test_commands_refuse_a_missing_gpu_in_one_line(monkeypatch):
    from chadet_viz.cli import app

    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    result = CliRunner().invoke(app, ["eval", "--dataset", "synthetic-room", "--seeds", "1000005", "--frames-per-seed", "1",
                                      "--ckpt", "linear", "--device", "cuda"])
    assert result.exit_code == 2 and "no CUDA GPU" in result.output and "Traceback" not in result.output
