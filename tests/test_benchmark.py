import pytest

from chadet_core.benchmark import BenchCase, _run_case, count_flops, describe_machine, synthetic_inputs
from chadet_viz.commands.bench import parse_size


def test_a_small_case_reports_consistent_numbers():
    from chadet_core.model import Chadet

    r = _run_case(BenchCase("chadet", 96, 64, batch=2, runs=3, warmup=1))
    assert r["params"] == sum(p.numel() for p in Chadet().parameters())
    assert 0 < r["median_ms"] <= r["p90_ms"]
    assert r["frames_per_s"] == pytest.approx(2000 / r["median_ms"])
    assert r["peak_rss_mb"] >= r["rss_before_forward_mb"] > 0
    assert r["gflops"] > 0


def test_flops_grow_with_the_image():
    from chadet_core.model import Chadet

    model = Chadet().eval()
    small = count_flops(model, synthetic_inputs(1, 64, 64))
    large = count_flops(model, synthetic_inputs(1, 128, 128))
    assert 3.5 < large / small < 4.5


def test_machine_description_and_size_parsing():
    assert describe_machine()["cores"] >= 1
    assert parse_size("1216x352") == (1216, 352)
    with pytest.raises(ValueError, match="WIDTHxHEIGHT"):
        parse_size("1216-352")
