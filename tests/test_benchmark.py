import pytest
import torch

from chadet_core.benchmark import BenchCase, _run_case, count_flops, default_network, describe_machine
from chadet_core.model.inputs import synthetic_inputs
from chadet_viz.commands.bench import parse_size


def test_a_small_case_reports_consistent_numbers():
    r = _run_case(BenchCase("chadet", 96, 64, batch=2, runs=3, warmup=1))
    assert r["params"] == sum(p.numel() for p in default_network().parameters())
    assert 0 < r["median_ms"] <= r["p90_ms"]
    assert r["frames_per_s"] == pytest.approx(2000 / r["median_ms"])
    assert r["peak_rss_mb"] >= r["rss_before_forward_mb"] > 0
    assert r["gflops"] > 0


def test_flops_grow_with_the_image():
    model = default_network().eval()
    small = count_flops(model, synthetic_inputs(1, 64, 64))
    large = count_flops(model, synthetic_inputs(1, 128, 128))
    assert 3.5 < large / small < 4.5


def test_machine_description_and_size_parsing():
    import os

    machine = describe_machine()
    assert machine["cores"] == os.cpu_count() and machine["torch_threads"] == __import__("torch").get_num_threads()
    assert machine["cpu"] and machine["cpu"] != "unknown"
    assert parse_size("1216x352") == (1216, 352)
    with pytest.raises(ValueError, match="WIDTHxHEIGHT"):
        parse_size("1216-352")


def test_the_matrix_runs_chadet_on_every_backend_and_baselines_eager():
    from chadet_core.benchmark import make_cases

    cases = make_cases(["chadet", "nearest"], [(1216, 352), (640, 480)], [1, 8], ["eager", "compile", "onnx"], runs=20)
    chadet = {(c.backend, c.width, c.batch) for c in cases if c.model == "chadet"}
    assert len(chadet) == 3 * 2 * 2
    assert {c.backend for c in cases if c.model != "chadet"} == {"eager"}
    data = [c for c in cases if c.model in ("kitti-read", "sparse-to-dense", "point-cloud")]
    assert (data[0].model, data[0].width, data[0].height) == ("kitti-read", 1242, 375)
    assert len(data) == 1 + 2 * 2 + 2 and all(c.runs == 20 for c in cases)
    assert {c.model for c in make_cases(["nearest"], [(64, 32)], [1], ["eager"], data=False)} == {"nearest"}
    with pytest.raises(ValueError, match="unknown backend"):
        make_cases(["chadet"], [(64, 32)], [1], ["tensorrt"])
    with pytest.raises(ValueError, match="unknown benchmark model"):
        make_cases(["kbnet"], [(64, 32)], [1], ["eager"])


@pytest.mark.parametrize("model", ["nearest", "sparse-to-dense"])
def test_baselines_and_data_stages_report_without_flops(model):
    r = _run_case(BenchCase(model, 48, 32, batch=2, runs=2, warmup=1))
    assert r["status"] == "ok" and r["gflops"] is None
    # 9 candidate maps (sparse, 7 pools, pull-push) and their masks: 1x1 convs 18 -> 16 -> 16,
    # 9 softmax logits and 8 features: 304 + 272 + 153 + 136 weights.
    expected = sum(p.numel() for p in default_network().sparse_to_dense.parameters())
    assert r["params"] == (0 if model == "nearest" else expected) and expected == 865
    assert 0 < r["median_ms"] <= r["p90_ms"]


def test_a_point_cloud_case_is_timed_without_parameters():
    # The budget itself is tested in test_pointcloud.py; here the stage only has to run and report.
    r = _run_case(BenchCase("point-cloud", 320, 96, runs=2, warmup=1))
    assert r["status"] == "ok" and 0 < r["median_ms"] <= r["p90_ms"] and r["params"] == 0 and r["gflops"] is None


def test_logging_one_frame_into_rerun_is_timed_through_the_apps_preparer(rerun_strict):
    from chadet_viz.bench_stages import RERUN_LOG

    r = _run_case(BenchCase("rerun-log", 128, 64, runs=2, warmup=1, preparer=RERUN_LOG))
    assert r["status"] == "ok" and 0 < r["median_ms"] <= r["p90_ms"]


def test_the_bench_command_adds_the_rerun_logging_stage(tmp_path, monkeypatch):
    from typer.testing import CliRunner

    import chadet_core.benchmark as benchmark
    from chadet_viz.cli import app

    ran = []
    monkeypatch.setattr(benchmark, "run_case_isolated", lambda case: ran.append(case) or benchmark.unavailable(case, "skipped"))
    result = CliRunner().invoke(app, ["bench", "--models", "nearest", "--sizes", "64x32", "--batch", "1",
                                      "--out", str(tmp_path)])
    assert result.exit_code == 0, result.output
    assert [c.model for c in ran] == ["nearest", "kitti-read", "sparse-to-dense", "point-cloud", "rerun-log"]
    assert ran[-1].preparer == "chadet_viz.bench_stages:prepare_rerun_log"


def test_a_kitti_frame_is_read_from_a_raw_size_drive():
    r = _run_case(BenchCase("kitti-read", 1242, 375, runs=3, warmup=1))
    assert r["status"] == "ok" and r["median_ms"] > 0


def test_a_backend_that_cannot_run_is_reported_not_raised(monkeypatch):
    from chadet_core.benchmark import _child

    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)  # the same on GPU machines

    class Queue(list):
        put = list.append

    queue = Queue()
    _child(BenchCase("chadet", 48, 32, runs=1, warmup=0, backend="cuda"), queue)
    assert queue[0]["status"] == "unavailable: RuntimeError: no CUDA device"
    queue.clear()
    _child(BenchCase("chadet", 48, 32, runs=1, warmup=0, backend="onnx"), queue)
    assert queue[0]["status"].startswith("unavailable: UserInputError: the onnx backend needs an exported model")


def test_bench_command_writes_a_table_and_json(tmp_path, monkeypatch):
    import json

    from typer.testing import CliRunner

    from chadet_viz.cli import app

    monkeypatch.setenv("OMP_WAIT_POLICY", "PASSIVE")  # the command's default, without leaking it

    result = CliRunner().invoke(app, ["bench", "--models", "nearest", "--backends", "eager", "--sizes", "64x32",
                                      "--batch", "1", "--runs", "2", "--warmup", "0", "--no-data", "--out", str(tmp_path)])
    assert result.exit_code == 0, result.output
    (path,) = tmp_path.glob("bench-*.json")
    saved = json.loads(path.read_text())
    assert saved["machine"]["torch"] == torch.__version__ and saved["machine"]["omp_wait_policy"] == "PASSIVE"
    (row,) = saved["results"]
    assert (row["model"], row["backend"], row["status"], row["width"], row["height"]) == ("nearest", "eager", "ok", 64, 32)
    assert row["peak_rss_mb"] > 0 and "nearest" in result.output
