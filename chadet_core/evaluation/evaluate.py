"""The evaluation protocol: a predictor run over frames, metrics per image averaged over images
(and over object boundaries and the interior apart, and per ground-truth depth band), bootstrap
intervals over worlds, with parameter count and latency alongside.

The caller builds the predictor (`chadet_core.inference.predictor.Predictor`): evaluation scores
what a model made of the frames and runs none itself.
"""
from __future__ import annotations

import copy
import dataclasses
import statistics
from dataclasses import dataclass, field
from typing import Protocol, Sequence

import numpy as np
import torch

from chadet_core.data.frame import Frame
from chadet_core.errors import ChadetError, UserInputError
from chadet_core.evaluation.bands import band_metrics, depth_bands, mean_band_metrics
from chadet_core.evaluation.intervals import paired_intervals, world_intervals, world_of
from chadet_core.evaluation.metrics import (REGION_METRIC_NAMES, MetricAccumulator, compute_metrics, mean_over_frames,
                                            region_metrics)
from chadet_core.model import Chadet, HeadAblation


class DepthPrediction(Protocol):
    """What evaluation reads of a prediction: depth (H, W) metres, model time in seconds."""

    depth: np.ndarray
    latency_s: float


class DepthPredictor(Protocol):
    """A named model run on one frame at a time (`chadet_core.inference.predictor.Predictor`)."""

    name: str

    def predict(self, frame: Frame) -> DepthPrediction: ...


@dataclass
class EvalReport:
    """`metrics`: per image then averaged over images, MAE, RMSE (mm), iMAE, iRMSE (1/km) over
    every frame and `MAE_boundary`, `RMSE_boundary`, `MAE_interior`, `RMSE_interior` (mm, see
    `region_metrics`) over the frames that have pixels of the region. `worlds`: each evaluated
    frame's world (`world_of`); `intervals`: `world_intervals` of the frames; `against_reference`:
    `paired_intervals` against the reference model, with its name under "reference" (None
    without one, and for the reference itself). `stages`: for a predictor that returns its
    decoder stages' depth maps (`Predictor(stage_depths=True)`), each stage's MAE and RMSE and
    their boundary / interior split on the same pixels, averaged over the frames like `metrics`,
    coarsest first, each with its `stride`; empty otherwise. `bands`: error by distance, MAE and
    RMSE (mm) per band of ground-truth depth (`depth_bands` of the dataset: 10 m outdoors, 1 m
    indoors), each averaged over the frames with pixels in the band (`mean_band_metrics`: keys
    band [lo, hi] m, frames, pixels, MAE, RMSE; no MAE / RMSE where no frame has a pixel).
    `per_frame`: one dict per evaluated frame, its name under "frame", its metrics and region
    metrics, and under "bands" its `band_metrics` (band, pixels, MAE, RMSE)."""

    model: str
    dataset: str
    frames: int
    metrics: dict[str, float]
    params: int
    median_latency_ms: float
    skipped: list[str] = field(default_factory=list)
    per_frame: list[dict] = field(default_factory=list)
    unreadable: list[dict] = field(default_factory=list)
    worlds: dict[str, str] = field(default_factory=dict)
    intervals: dict = field(default_factory=dict)
    against_reference: dict | None = None
    stages: list[dict] = field(default_factory=list)
    bands: list[dict] = field(default_factory=list)

    def to_dict(self) -> dict:
        return self.__dict__.copy()


def evaluate(predictor: DepthPredictor, frames: Sequence[Frame], dataset: str, params: int,
             strict: bool = False) -> EvalReport:
    """Metrics of `predictor`'s model over `frames` under `dataset`'s evaluation range.

    Args:
        predictor: runs the model (`DepthPredictor`); its `name` names the report.
        params: the model's learned parameter count, for the report.
    Frames without ground truth in range are listed in `skipped`; frames that cannot be read
    (a ChadetError from the reader) in `unreadable` with the reason, or, with `strict`, the
    error is raised. None evaluated is an error.
    """
    if not callable(getattr(predictor, "predict", None)):
        raise UserInputError(f"evaluate takes a predictor (an object with .name and .predict(frame), e.g. "
                             f"chadet_core.inference.predictor.Predictor), got {type(predictor).__name__}")
    accumulator = MetricAccumulator.for_dataset(dataset)
    edges = depth_bands(dataset)
    latencies, per_frame, unreadable, worlds = [], [], [], {}
    per_stage: dict[int, list[dict[str, float]]] = {}
    for index in range(len(frames)):
        try:
            frame = frames[index]
        except ChadetError as exc:
            if strict:
                raise
            unreadable.append({"index": index, "reason": str(exc)})
            continue
        if frame.gt_depth is None:
            raise UserInputError(f"{frame.id}: no ground truth to evaluate against")
        prediction = predictor.predict(frame)
        latencies.append(prediction.latency_s)
        metrics = accumulator.add(prediction.depth, frame.gt_depth, str(frame.id))
        if metrics is not None:
            regions = region_metrics(prediction.depth, frame.gt_depth, accumulator.min_depth, accumulator.max_depth,
                                     str(frame.id))
            bands = band_metrics(prediction.depth, frame.gt_depth, accumulator.min_depth, accumulator.max_depth, edges,
                                 str(frame.id))
            per_frame.append({"frame": str(frame.id), **metrics, **regions, "bands": bands})
            worlds[str(frame.id)] = world_of(frame.id)
            for stride, stage_depth in getattr(prediction, "stage_depths", ()):
                per_stage.setdefault(stride, []).append(_stage_scores(stage_depth, frame, accumulator))
    return EvalReport(
        model=predictor.name,
        dataset=dataset,
        frames=accumulator.count,
        metrics=accumulator.mean() | mean_over_frames(per_frame, REGION_METRIC_NAMES),
        params=params,
        median_latency_ms=1000 * statistics.median(latencies) if latencies else float("nan"),
        skipped=accumulator.skipped,
        per_frame=per_frame,
        unreadable=unreadable,
        worlds=worlds,
        intervals=world_intervals(per_frame, worlds),
        stages=[{"stride": stride, **mean_over_frames(scores, STAGE_METRIC_NAMES)} for stride, scores in per_stage.items()],
        bands=mean_band_metrics([f["bands"] for f in per_frame]),
    )


#: What each decoder stage is scored on.
STAGE_METRIC_NAMES = ("MAE", "RMSE", *REGION_METRIC_NAMES)


def _stage_scores(depth: np.ndarray, frame: Frame, accumulator: MetricAccumulator) -> dict[str, float]:
    """MAE / RMSE (mm) of one stage's depth map of `frame` and their boundary / interior split."""
    name = f"{frame.id} (stage)"
    overall = compute_metrics(depth, frame.gt_depth, accumulator.min_depth, accumulator.max_depth, name)
    regions = region_metrics(depth, frame.gt_depth, accumulator.min_depth, accumulator.max_depth, name)
    return {"MAE": overall["MAE"], "RMSE": overall["RMSE"], **regions}


def compare_with_reference(reports: Sequence[EvalReport], reference: EvalReport) -> None:
    """Set each report's `against_reference` to its paired intervals against `reference`
    (None for the reference itself), pairing the frames by world."""
    for report in reports:
        if report is reference:
            report.against_reference = None
            continue
        paired = paired_intervals(report.per_frame, reference.per_frame, report.worlds | reference.worlds)
        report.against_reference = {"reference": reference.model, **paired}


class _WithAblation(torch.nn.Module):
    """A CHADET whose forward always applies one `HeadAblation`."""

    def __init__(self, model: Chadet, ablation: HeadAblation) -> None:
        super().__init__()
        self.model, self.ablation = model, ablation

    def forward(self, image: torch.Tensor, sparse: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
        return self.model(image, sparse, K, self.ablation)


def ablation_variants(model: Chadet, frames: Sequence[Frame]) -> list[tuple[str, torch.nn.Module, Sequence[Frame]]]:
    """What must matter in a trained CHADET, as (label, model, frames) to evaluate:
    - `output head zeroed`: the output head's weights and bias set to 0, so the network outputs
      its prior (the quasi-dense map, or eq. 8 of a constant without the residual);
    - `grey image`: every RGB image replaced by flat grey (128);
    - `stage sN heads dropped`: every attention head of the stride-N decoder stage knocked out
      (`HeadAblation`), one variant per stage, coarsest first.
    """
    cfg = model.config
    zeroed = copy.deepcopy(model)
    with torch.no_grad():
        zeroed.output_head.weight.zero_()
        zeroed.output_head.bias.zero_()
    grey = [dataclasses.replace(f, rgb=np.full_like(f.rgb, 128)) for f in frames]
    variants = [("output head zeroed", zeroed, frames), ("grey image", model, grey)]
    for j, k in enumerate(reversed(range(cfg.num_stages))):
        dropped = frozenset((j, head) for head in range(cfg.heads[k]))
        variants.append((f"stage s{cfg.strides[k]} heads dropped", _WithAblation(model, HeadAblation(dropped)), frames))
    return variants
