"""The evaluation protocol: run a model over frames, metrics per image averaged over images,
with parameter count and latency alongside."""
from __future__ import annotations

import statistics
from dataclasses import dataclass, field
from typing import Iterable

import torch

from chadet_core.data.frame import Frame
from chadet_core.inference import Predictor, parameter_count
from chadet_core.metrics import MetricAccumulator


@dataclass
class EvalReport:
    model: str
    dataset: str
    frames: int
    metrics: dict[str, float]
    params: int
    median_latency_ms: float
    skipped: list[str] = field(default_factory=list)
    per_frame: list[dict] = field(default_factory=list)

    def to_dict(self) -> dict:
        return self.__dict__.copy()


def evaluate(model: torch.nn.Module, name: str, frames: Iterable[Frame], dataset: str, device: str = "cpu") -> EvalReport:
    """Metrics of `model` over `frames` under `dataset`'s evaluation range.

    Frames without ground truth in range are listed in `skipped`; none evaluated is an error.
    """
    predictor = Predictor(model, name, device)
    accumulator = MetricAccumulator.for_dataset(dataset)
    latencies, per_frame = [], []
    for frame in frames:
        if frame.gt_depth is None:
            raise ValueError(f"{frame.id}: no ground truth to evaluate against")
        prediction = predictor.predict(frame)
        latencies.append(prediction.latency_s)
        metrics = accumulator.add(prediction.depth, frame.gt_depth, str(frame.id))
        if metrics is not None:
            per_frame.append({"frame": str(frame.id), **metrics})
    return EvalReport(
        model=name,
        dataset=dataset,
        frames=accumulator.count,
        metrics=accumulator.mean(),
        params=parameter_count(model),
        median_latency_ms=1000 * statistics.median(latencies) if latencies else float("nan"),
        skipped=accumulator.skipped,
        per_frame=per_frame,
    )
