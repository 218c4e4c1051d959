"""The evaluation protocol: run a model over frames, metrics per image averaged over images,
with parameter count and latency alongside."""
from __future__ import annotations

import copy
import dataclasses
import statistics
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
import torch

from chadet_core.data.frame import Frame
from chadet_core.errors import ChadetError, UserInputError
from chadet_core.evaluation.metrics import MetricAccumulator, depth_edge_mask
from chadet_core.inference.predictor import Predictor, parameter_count
from chadet_core.model import Chadet, HeadAblation


@dataclass
class EvalReport:
    """`metrics`: the four metrics, per image then averaged. `boundary_metrics`: the same over each
    frame's object boundaries only (`depth_edge_mask`), averaged over the `boundary_frames` frames
    that have any; empty when none has."""

    model: str
    dataset: str
    frames: int
    metrics: dict[str, float]
    params: int
    median_latency_ms: float
    skipped: list[str] = field(default_factory=list)
    per_frame: list[dict] = field(default_factory=list)
    unreadable: list[dict] = field(default_factory=list)
    boundary_metrics: dict[str, float] = field(default_factory=dict)
    boundary_frames: int = 0

    def to_dict(self) -> dict:
        return self.__dict__.copy()


def evaluate(model: torch.nn.Module, name: str, frames: Sequence[Frame], dataset: str, device: str = "cpu",
             strict: bool = False) -> EvalReport:
    """Metrics of `model` over `frames` under `dataset`'s evaluation range.

    Frames without ground truth in range are listed in `skipped`; frames that cannot be read
    (a ChadetError from the reader) in `unreadable` with the reason, or, with `strict`, the
    error is raised. None evaluated is an error.
    """
    predictor = Predictor(model, name, device)
    accumulator = MetricAccumulator.for_dataset(dataset)
    boundaries = MetricAccumulator.for_dataset(dataset)
    latencies, per_frame, unreadable = [], [], []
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
        boundaries.add(prediction.depth, np.where(depth_edge_mask(frame.gt_depth), frame.gt_depth, 0.0), str(frame.id))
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
        unreadable=unreadable,
        boundary_metrics=boundaries.mean() if boundaries.count else {},
        boundary_frames=boundaries.count,
    )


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
      its prior (the quasi-dense map, or eq. 8 of a constant without the residual), through its
      candidate selection where it has one;
    - `grey image`: every RGB image replaced by flat grey (128);
    - `candidate selection off` (a network with `candidate_selection` only): the output head's
      depth as it is, no point's depth chosen in its place;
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
    if model.selection is not None:
        unselected = copy.deepcopy(model)
        unselected.selection = None
        variants.append(("candidate selection off", unselected, frames))
    for j, k in enumerate(reversed(range(cfg.num_stages))):
        dropped = frozenset((j, head) for head in range(cfg.heads[k]))
        variants.append((f"stage s{cfg.strides[k]} heads dropped", _WithAblation(model, HeadAblation(dropped)), frames))
    return variants
