"""Bootstrap intervals over worlds on hand-made per-frame metrics, the evaluator on an analytic
frame through a stand-in predictor, and the one-way package graph around evaluation."""
from __future__ import annotations

import ast
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from chadet_core.data.frame import Frame, FrameId
from chadet_core.errors import UserInputError
from chadet_core.evaluation.evaluate import compare_with_reference, evaluate
from chadet_core.evaluation.intervals import paired_intervals, per_world_means, world_intervals, world_of


def frames_of(values: dict[str, list[float]], name: str = "RMSE") -> tuple[list[dict], dict[str, str]]:
    """Per-frame dicts with one metric, and their frame -> world mapping, from {world: values}."""
    per_frame, worlds = [], {}
    for world, numbers in values.items():
        for i, value in enumerate(numbers):
            frame = f"{world}/{i}"
            per_frame.append({"frame": frame, name: value})
            worlds[frame] = world
    return per_frame, worlds


#: Three worlds of unequal size: the mean over worlds (20) is not the mean over frames (18.75).
WORLDS = {"a": [8.0, 12.0, 10.0, 10.0, 10.0], "b": [20.0], "c": [25.0, 35.0]}


def test_the_mean_is_over_worlds_each_the_mean_of_its_frames() -> None:
    per_frame, worlds = frames_of(WORLDS)
    assert per_world_means(per_frame, worlds) == {"RMSE": {"a": 10.0, "b": 20.0, "c": 30.0}}
    cell = world_intervals(per_frame, worlds)["metrics"]["RMSE"]
    assert cell["mean"] == pytest.approx(20.0) and cell["worlds"] == 3
    assert 10.0 <= cell["low"] < 20.0 < cell["high"] <= 30.0


def test_intervals_repeat_exactly_for_a_seed_and_widen_with_the_level() -> None:
    values = np.random.default_rng(3).uniform(1000, 5000, (12, 2))
    per_frame, worlds = frames_of({f"w{i}": list(v) for i, v in enumerate(values)})
    first, again = world_intervals(per_frame, worlds), world_intervals(per_frame, worlds)
    assert first == again and first["seed"] == 0 and first["resamples"] == 2000
    other = world_intervals(per_frame, worlds, seed=1)["metrics"]["RMSE"]
    assert (other["low"], other["high"]) != (first["metrics"]["RMSE"]["low"], first["metrics"]["RMSE"]["high"])
    narrow = world_intervals(per_frame, worlds, level=0.5)["metrics"]["RMSE"]
    assert first["metrics"]["RMSE"]["low"] <= narrow["low"] and narrow["high"] <= first["metrics"]["RMSE"]["high"]


def test_one_world_has_an_interval_of_its_own_value() -> None:
    per_frame, worlds = frames_of({"only": [3.0, 5.0]})
    cell = world_intervals(per_frame, worlds)["metrics"]["RMSE"]
    assert cell["mean"] == cell["low"] == cell["high"] == 4.0


def test_a_model_better_on_every_world_has_a_difference_interval_below_zero() -> None:
    reference, worlds = frames_of({"a": [100.0], "b": [200.0], "c": [400.0], "d": [50.0]})
    model, _ = frames_of({"a": [90.0], "b": [170.0], "c": [390.0], "d": [45.0]})
    paired = paired_intervals(model, reference, worlds)["metrics"]["RMSE"]
    assert paired["difference"] == pytest.approx(-55.0 / 4) and paired["worlds"] == 4
    assert paired["per_world"] == pytest.approx({"a": -10.0, "b": -30.0, "c": -10.0, "d": -5.0})
    assert -30.0 <= paired["low"] <= paired["difference"] <= paired["high"] < 0
    assert paired["percent"] == pytest.approx(100 * -55.0 / 750.0)
    assert paired["percent_low"] <= paired["percent"] <= paired["percent_high"] < 0
    # The worlds' spread is shared by both models: unpaired, the two intervals would overlap.
    own = world_intervals(model, worlds)["metrics"]["RMSE"]
    theirs = world_intervals(reference, worlds)["metrics"]["RMSE"]
    assert own["high"] > theirs["low"]


def test_a_mixed_difference_has_an_interval_across_zero() -> None:
    reference, worlds = frames_of({"a": [100.0], "b": [100.0], "c": [100.0], "d": [100.0]})
    model, _ = frames_of({"a": [90.0], "b": [110.0], "c": [95.0], "d": [105.0]})
    paired = paired_intervals(model, reference, worlds)["metrics"]["RMSE"]
    assert paired["low"] < 0 < paired["high"]


def test_region_metrics_missing_on_some_worlds_pair_on_the_shared_ones() -> None:
    model = [{"frame": "a/0", "RMSE_boundary": 5.0}, {"frame": "b/0"}]
    reference = [{"frame": "a/0", "RMSE_boundary": 7.0}, {"frame": "b/0"}]
    worlds = {"a/0": "a", "b/0": "b"}
    paired = paired_intervals(model, reference, worlds)["metrics"]
    assert set(paired) == {"RMSE_boundary"} and paired["RMSE_boundary"]["worlds"] == 1
    assert paired["RMSE_boundary"]["difference"] == -2.0


def test_bad_input_names_what_was_expected() -> None:
    per_frame, worlds = frames_of(WORLDS)
    with pytest.raises(UserInputError, match="frame -> world mapping"):
        world_intervals(per_frame, {})
    with pytest.raises(UserInputError, match="between 0 and 1"):
        world_intervals(per_frame, worlds, level=95)
    with pytest.raises(UserInputError, match="at least 1 bootstrap resample"):
        paired_intervals(per_frame, per_frame, worlds, resamples=0)


def test_worlds_are_synthetic_seeds_drives_and_scenes_or_else_the_frames() -> None:
    assert world_of(FrameId("synthetic-room", "seed1000005", "0000000002")) == "synthetic-room/seed1000005"
    assert world_of(FrameId("kitti", "2011_09_26_drive_0002_sync", "0000000005")) == "kitti/2011_09_26_drive_0002_sync"
    assert world_of(FrameId("nyuv2", "test", "bathroom_0001/00001")) == "nyuv2/test/bathroom_0001"
    assert world_of(FrameId("nyuv2", "test", "00007")) == "nyuv2/test/00007"
    assert world_of(FrameId("folder", "mine", "f1")) == "folder/mine/f1"


def _step_edge_frame(seed: int, index: int, flat: bool = False) -> Frame:
    """A 6x8 frame of world `seed`: 10 m left, 30 m from column 4 on (boundary: columns 2-5), or
    10 m everywhere when `flat`."""
    gt = np.full((6, 8), 10.0, np.float32)
    if not flat:
        gt[:, 4:] = 30.0
    return Frame(rgb=np.zeros((6, 8, 3), np.uint8), sparse_depth=gt.copy(), K=np.eye(3),
                 id=FrameId("synthetic-street", f"seed{seed}", f"{index:010d}"), gt_depth=gt)


class OffsetPredictor:
    """Stands in for `Predictor`: the ground truth `boundary` m off at the boundary columns 2-5
    and `interior` m off elsewhere."""

    def __init__(self, name: str, boundary: float, interior: float) -> None:
        self.name, self.boundary, self.interior = name, boundary, interior

    def predict(self, frame: Frame) -> SimpleNamespace:
        error = np.full(frame.size, self.interior)
        if (frame.gt_depth != frame.gt_depth[0, 0]).any():
            error[:, 2:6] = self.boundary
        return SimpleNamespace(depth=frame.gt_depth + error, latency_s=0.001)


def test_evaluate_reports_boundary_and_interior_metrics_and_intervals_over_worlds() -> None:
    # Two worlds of two frames; the second frame of world 2 is flat (no boundary to score).
    frames = [_step_edge_frame(1, 0), _step_edge_frame(1, 1), _step_edge_frame(2, 0), _step_edge_frame(2, 1, flat=True)]
    report = evaluate(OffsetPredictor("offset", 2.0, 0.5), frames, "synthetic-street", params=0)
    assert report.model == "offset" and report.frames == 4
    assert [("RMSE_boundary" in f) for f in report.per_frame] == [True, True, True, False]
    assert report.metrics["RMSE_boundary"] == pytest.approx(2000.0)      # over the 3 frames with one
    assert report.metrics["MAE_interior"] == pytest.approx(500.0)
    assert report.metrics["RMSE"] == pytest.approx((3 * np.sqrt((2.0**2 + 0.5**2) / 2) + 0.5) / 4 * 1000)
    assert set(report.worlds.values()) == {"synthetic-street/seed1", "synthetic-street/seed2"}
    assert report.intervals["metrics"]["RMSE_boundary"]["worlds"] == 2
    better = evaluate(OffsetPredictor("better", 1.0, 0.5), frames, "synthetic-street", params=0)
    compare_with_reference([report, better], report)
    assert report.against_reference is None and better.against_reference["reference"] == "offset"
    assert better.against_reference["metrics"]["RMSE_boundary"]["difference"] == pytest.approx(-1000.0)
    assert better.against_reference["metrics"]["MAE_interior"]["difference"] == pytest.approx(0.0)


class StagedPredictor(OffsetPredictor):
    """An `OffsetPredictor` that also returns two decoder stages' depth maps: the coarse one
    `coarse` m off everywhere, the fine one exact except `boundary` m off at the boundary."""

    def __init__(self, coarse: float, boundary: float) -> None:
        super().__init__("staged", boundary, 0.0)
        self.coarse = coarse

    def predict(self, frame: Frame) -> SimpleNamespace:
        prediction = super().predict(frame)
        prediction.stage_depths = [(4, frame.gt_depth + self.coarse), (2, prediction.depth)]
        return prediction


def test_evaluate_scores_each_decoder_stage_coarse_to_fine_on_the_same_pixels() -> None:
    frames = [_step_edge_frame(1, 0), _step_edge_frame(2, 0), _step_edge_frame(2, 1, flat=True)]
    report = evaluate(StagedPredictor(coarse=3.0, boundary=1.0), frames, "synthetic-street", params=0)
    assert [stage["stride"] for stage in report.stages] == [4, 2]
    coarse, fine = report.stages
    assert coarse["RMSE"] == pytest.approx(3000.0) and coarse["MAE_interior"] == pytest.approx(3000.0)
    assert coarse["RMSE_boundary"] == pytest.approx(3000.0)
    assert fine["RMSE_boundary"] == pytest.approx(1000.0) and fine["MAE_interior"] == pytest.approx(0.0)
    assert fine["RMSE"] == pytest.approx(report.metrics["RMSE"])          # the finest map here is the output
    assert evaluate(OffsetPredictor("plain", 1.0, 0.0), frames, "synthetic-street", params=0).stages == []


def test_predictor_stage_depths_are_the_inspected_stage_depths(untrained_chadet) -> None:
    import torch

    from chadet_core.inference.predictor import Predictor

    torch.manual_seed(0)
    model = untrained_chadet()
    rng = np.random.default_rng(0)
    gt = rng.uniform(5, 40, (40, 56)).astype(np.float32)          # not a multiple of 16: padded
    frame = Frame(rgb=rng.integers(0, 256, (40, 56, 3), dtype=np.uint8),
                  sparse_depth=np.where(rng.random((40, 56)) < 0.1, gt, 0).astype(np.float32),
                  K=np.array([[40.0, 0, 28], [0, 40.0, 20], [0, 0, 1]]), id=FrameId("t", "s", "0"), gt_depth=gt)
    staged = Predictor(model, "m", stage_depths=True).predict(frame)
    inspected = Predictor(model, "m", inspect=True).predict(frame)
    assert [stride for stride, _ in staged.stage_depths] == [16, 8, 4, 2]
    for (_, depth), summary in zip(staged.stage_depths, inspected.stages):
        assert depth.shape == frame.size
        np.testing.assert_allclose(depth, summary.depth, rtol=1e-4)
    np.testing.assert_allclose(staged.depth, Predictor(model, "m").predict(frame).depth, rtol=1e-5)
    assert Predictor(model, "m").predict(frame).stage_depths == []


def test_evaluate_refuses_a_model_that_is_not_a_predictor() -> None:
    import torch

    with pytest.raises(UserInputError, match=r"\.predict\(frame\)"):
        evaluate(torch.nn.Identity(), [], "synthetic-street", params=0)


ROOT = Path(__file__).parents[1]


def _imports(path: Path) -> set[str]:
    """Every module `path` imports, at any depth of the file, relative imports resolved."""
    package = ".".join(path.relative_to(ROOT).with_suffix("").parts[:-1])
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = package.rsplit(".", node.level - 1)[0] if node.level else ""
            module = ".".join(part for part in (base, node.module) if part)
            found |= {module} | {f"{module}.{alias.name}" for alias in node.names}
    return found


@pytest.mark.parametrize("package, other", [("inference", "evaluation"), ("evaluation", "inference")])
def test_inference_and_evaluation_do_not_import_each_other(package: str, other: str) -> None:
    files = sorted((ROOT / "chadet_core" / package).rglob("*.py"))
    assert files
    forbidden = f"chadet_core.{other}"
    offending = {str(p.relative_to(ROOT)): sorted(m for m in _imports(p) if m == forbidden or m.startswith(forbidden + "."))
                 for p in files}
    assert not {k: v for k, v in offending.items() if v}
