"""benchmarks/seed_summary.py: pooling `prior_gain.py` runs over seeds, refusing runs that do not pool."""
from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "seed_summary.py"
spec = importlib.util.spec_from_file_location("seed_summary", SCRIPT)
seed_summary = importlib.util.module_from_spec(spec)
sys.modules["seed_summary"] = seed_summary     # its dataclass looks its module up there
spec.loader.exec_module(seed_summary)

PRIOR = {"RMSE": 4000.0, "MAE": 1000.0}


def write_run(path: Path, seed: int, networks: dict[str, float], steps: int = 1500, prior_rmse: float = 4000.0,
              recalibrated: bool = True) -> Path:
    """A `prior_gain.py --out` file: each network's RMSE given, its MAE a quarter of it."""
    results = {"prior": {"RMSE": prior_rmse, "MAE": PRIOR["MAE"]}}
    for name, rmse in networks.items():
        scores = {"RMSE": rmse, "MAE": rmse / 4, "gain_rmse_percent": 100 * (1 - rmse / prior_rmse),
                  "gain_mae_percent": 100 * (1 - rmse / 4 / PRIOR["MAE"])}
        # The scores as trained are worse, so a test can tell which ones were pooled.
        as_trained = {k: v + 100 if k in ("RMSE", "MAE") else v for k, v in scores.items()}
        results[name] = {**as_trained, "recalibrated": scores} if recalibrated else scores
    path.write_text(json.dumps({"world": "street", "size": "320x96", "steps": steps, "batch": 4, "lr": 1e-3,
                                "schedule": "constant", "worlds": 192, "frames_per_world": 2, "held_out_worlds": 4,
                                "seed": seed, "results": results}))
    return path


def test_pools_each_networks_recalibrated_scores_over_its_seeds(tmp_path: Path) -> None:
    paths = [write_run(tmp_path / f"s{seed}.json", seed, {"chadet": 3000.0 + 10 * seed, "unet": 2800.0 + 20 * seed})
             for seed in range(4)]
    _, prior, runs = seed_summary.read_runs(paths)
    summary = seed_summary.summarise(runs, against="unet")
    assert prior == PRIOR
    assert summary["chadet"]["seeds"] == [0, 1, 2, 3]
    assert summary["chadet"]["scores"] == "recalibrated"
    assert summary["chadet"]["RMSE_mean"] == pytest.approx(3015.0)
    assert summary["unet"]["RMSE_sd"] == pytest.approx(20 * (5 / 3) ** 0.5)
    versus = summary["chadet"]["against_unet_rmse"]
    assert versus["gain_difference_points"] == pytest.approx(100 * (2830.0 - 3015.0) / 4000.0)
    # Every chadet seed gains less than every U-Net seed: no split of the 8 separates them more.
    assert versus["permutation_p"] == pytest.approx(2 / 70)
    assert "against_unet_rmse" not in summary["unet"]


def test_the_as_trained_scores_on_request(tmp_path: Path) -> None:
    paths = [write_run(tmp_path / "s0.json", 0, {"chadet": 3000.0})]
    _, _, runs = seed_summary.read_runs(paths, as_trained=True)
    assert [(run.rmse, run.scores) for run in runs] == [(3100.0, "as trained")]


def test_equal_networks_give_no_evidence_of_a_difference() -> None:
    assert seed_summary.permutation_p_value([1.0, 2.0], [2.0, 1.0]) == 1.0
    assert seed_summary.permutation_p_value([1.0, 3.0, 2.0], [2.5, 1.5, 2.0]) > 0.5


@pytest.mark.parametrize("second, message", [
    (dict(steps=750), "another protocol than .*steps 750 against 1500"),
    (dict(prior_rmse=4100.0), "not the same held-out frames"),
    (dict(seed=0), "chadet seed 0 is already in"),
    (dict(recalibrated=False), "some runs have recalibrated scores and some do not"),
])
def test_refuses_runs_that_do_not_pool(tmp_path: Path, second: dict, message: str) -> None:
    first = write_run(tmp_path / "a.json", 0, {"chadet": 3000.0})
    other = write_run(tmp_path / "b.json", second.pop("seed", 1), {"chadet": 3000.0}, **second)
    with pytest.raises(seed_summary.SummaryError, match=message):
        seed_summary.read_runs([first, other])


def test_a_bad_file_is_a_one_line_error_naming_it(tmp_path: Path) -> None:
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    done = subprocess.run([sys.executable, str(SCRIPT), str(bad)], capture_output=True, text=True)
    lines = done.stderr.strip().splitlines()
    assert done.returncode != 0 and len(lines) == 1
    assert lines[0].startswith(f"seed_summary: {bad}: not a `prior_gain.py --out` file (JSONDecodeError")
    unknown = subprocess.run([sys.executable, str(SCRIPT), str(write_run(tmp_path / "s0.json", 0, {"chadet": 1.0})),
                              "--against", "unet"], capture_output=True, text=True)
    assert unknown.returncode != 0 and "--against unet: no run of it" in unknown.stderr


def test_out_never_replaces_a_run_file(tmp_path: Path) -> None:
    run = write_run(tmp_path / "s0.json", 0, {"chadet": 3000.0})
    before = run.read_text()
    done = subprocess.run([sys.executable, str(SCRIPT), str(run), "--out", str(run)], capture_output=True, text=True)
    assert done.returncode != 0 and "is one of the run files" in done.stderr
    assert run.read_text() == before
    summary = tmp_path / "summary.json"
    subprocess.run([sys.executable, str(SCRIPT), str(run), "--out", str(summary)], check=True, capture_output=True)
    assert json.loads(summary.read_text())["networks"]["chadet"]["RMSE_mean"] == 3000.0
