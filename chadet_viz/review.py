"""What a reviewer reads of each frame and of the run: boundary and interior errors per model and
per decoder stage, each head's contribution, error by distance, the worst boundary region and
the worst frames. Computed from the predictions (`review_frame`), logged by the logger, summed
up by `RunReview` for the run's summary."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from chadet_core.data.frame import Frame
from chadet_core.evaluation.bands import band_metrics, depth_bands, mean_band_metrics
from chadet_core.evaluation.boundaries import Boundaries, frame_boundaries, worst_boundary_pixels, worst_region
from chadet_core.evaluation.metrics import MetricAccumulator, mean_over_frames
from chadet_core.inference.predictor import Prediction

#: What each decoder stage's own depth map is scored on, per frame.
STAGE_METRICS = ("RMSE", "MAE", "RMSE_boundary", "MAE_boundary", "RMSE_interior", "MAE_interior")
#: Query pixels `--query-pixel auto` picks a frame, and how far apart (pixels, Chebyshev).
AUTO_QUERIES = 4
QUERY_SEPARATION = 48
#: Side of the worst-region zoom, as a share of the image's shorter side.
ZOOM_SHARE = 0.4
WORST_FRAMES = 10


@dataclass(frozen=True)
class HeadEffect:
    """A change of one decoder head (or of the chain cut) on one frame.

    Attributes:
        change: mean |depth change| (mm) on "boundary" and "interior" pixels.
        fixed: with ground truth, how much the head lowers the RMSE (mm) there: RMSE without it
            minus RMSE with it (negative: it made that region worse); empty without.
    """

    stage: int
    head: int
    change: dict[str, float]
    fixed: dict[str, float] = field(default_factory=dict)


@dataclass
class FrameReview:
    """One frame's numbers, for the logger and the run's summary.

    Attributes:
        boundaries: where the frame's object boundaries are and where they came from.
        metrics: per model (primary first) its metrics (`compute_metrics` and `region_metrics`),
            None without ground truth in range.
        bands: per model its `band_metrics` (empty without ground truth).
        stages: the primary model's decoder stages, coarsest first, each {"stride", *STAGE_METRICS}
            (CHADET with ground truth only).
        direct: each head's direct contribution to its stage's depth (`Prediction.contributions`).
        knockouts: each head's knock-out change of the output (`--knockouts`).
        chain_cut: the chain cut's change of the output (`--knockouts`), stage and head -1.
        zoom: (x0, y0, x1, y1) the region of the primary model's largest squared boundary error.
    """

    index: int
    boundaries: Boundaries
    metrics: list[dict[str, float] | None]
    bands: list[list[dict]]
    stages: list[dict] = field(default_factory=list)
    direct: list[HeadEffect] = field(default_factory=list)
    knockouts: list[HeadEffect] = field(default_factory=list)
    chain_cut: HeadEffect | None = None
    zoom: tuple[int, int, int, int] | None = None


def choose_query_pixels(eval_range: tuple[float, float], count: int = AUTO_QUERIES):
    """`--query-pixel auto`: a `QueryChooser` that picks the frame's `count` worst boundary pixels,
    by |error| against ground truth, or without it where the finest decoder stage moved the
    coarsest one's depth most (where the refinement did the most). The image centre when the
    frame has no boundary."""

    def choose(frame: Frame, prediction: Prediction) -> list[tuple[int, int]]:
        boundaries = frame_boundaries(frame.gt_depth, prediction.depth, *eval_range)
        if frame.gt_depth is not None:
            score = np.abs(prediction.depth - frame.gt_depth)
        elif prediction.stage_depths:
            score = np.abs(prediction.stage_depths[-1][1] - prediction.stage_depths[0][1])
        else:
            score = np.zeros(frame.size, np.float32)
        pixels = worst_boundary_pixels(score, boundaries, count, QUERY_SEPARATION)
        h, w = frame.size
        return pixels or [(w // 2, h // 2)]

    return choose


class _ScoredPixels:
    """A frame's scored pixels, gathered once: each map of the frame is then scored on a flat
    copy of those pixels only (a dozen maps a frame: boolean-indexing each full map per region
    cost more than the rest of the logging)."""

    def __init__(self, boundaries: Boundaries, gt: np.ndarray | None) -> None:
        # Boundary pixels first: each region is then a slice (a view), not a copy.
        boundary, counted = boundaries.boundary.ravel(), boundaries.counted.ravel()
        self.index = np.concatenate([np.flatnonzero(boundary), np.flatnonzero(counted & ~boundary)])
        self.split = int(np.count_nonzero(boundary))
        self.gt = None if gt is None else gt.ravel()[self.index].astype(np.float64)

    def take(self, values: np.ndarray) -> np.ndarray:
        return values.ravel()[self.index].astype(np.float64)

    def regions(self, values: np.ndarray) -> dict[str, np.ndarray]:
        """Flat `values` (as `take` gives) split into "boundary" and "interior", empty ones left out."""
        parts = {"boundary": values[:self.split], "interior": values[self.split:]}
        return {region: part for region, part in parts.items() if part.size}

    def region_scores(self, depth: np.ndarray, overall: bool = False) -> dict[str, float]:
        """`region_metrics` of a (H, W) depth map on these pixels, and with `overall` its MAE and
        RMSE over all of them (`compute_metrics`'); the map's checks are the caller's."""
        error = (self.take(depth) - self.gt) * 1000.0
        scores = {"MAE": float(np.abs(error).mean()), "RMSE": float(np.sqrt(np.square(error).mean()))} if overall else {}
        for region, error in self.regions(error).items():
            scores[f"MAE_{region}"] = float(np.abs(error).mean())
            scores[f"RMSE_{region}"] = float(np.sqrt(np.square(error).mean()))
        return scores

    def effect(self, stage: int, head: int, change: np.ndarray, base_error: np.ndarray | None) -> HeadEffect:
        """The effect of a (H, W) depth change (m) of a map whose error on these pixels is
        `base_error` (flat, m; None without ground truth): removing the head adds `change`."""
        delta = self.take(change)
        moved = {region: 1000.0 * float(np.abs(part).mean()) for region, part in self.regions(delta).items()}
        fixed = {}
        if base_error is not None:
            with_head, without = self.regions(np.square(base_error)), self.regions(np.square(base_error + delta))
            fixed = {region: 1000.0 * float(np.sqrt(without[region].mean()) - np.sqrt(with_head[region].mean()))
                     for region in with_head}
        return HeadEffect(stage, head, moved, fixed)


def review_frame(index: int, frame: Frame, predictions: list[Prediction], accumulators: list[MetricAccumulator],
                 dataset: str) -> FrameReview:
    """The numbers of one frame: each prediction's metrics (added to its accumulator, the run's
    means), and for an inspected CHADET its stages' and heads' effects.

    Args:
        dataset: the evaluation range's and the depth bands' dataset.
    """
    primary = predictions[0]
    gt = frame.gt_depth
    lo, hi = accumulators[0].min_depth, accumulators[0].max_depth
    boundaries = frame_boundaries(gt, primary.depth, lo, hi)
    pixels = _ScoredPixels(boundaries, gt)
    name = str(frame.id)
    metrics: list[dict[str, float] | None] = []
    bands: list[list[dict]] = []
    for prediction, accumulator in zip(predictions, accumulators):
        # `add` checks the map (shape, finite positive depth) as the evaluator does.
        scores = accumulator.add(prediction.depth, gt, name) if gt is not None else None
        if scores is not None:
            scores |= pixels.region_scores(prediction.depth)
            bands.append(band_metrics(prediction.depth, gt, lo, hi, depth_bands(dataset), name))
        else:
            bands.append([])
        metrics.append(scores)
    review = FrameReview(index, boundaries, metrics, bands)
    scored = metrics[0] is not None
    stage_errors: list[np.ndarray | None] = [None] * len(primary.stage_depths)
    if scored:
        # Stage maps are eq. 8 of logits: finite and inside the depth range, nothing to check.
        for k, (stride, depth) in enumerate(primary.stage_depths):
            review.stages.append({"stride": stride, **pixels.region_scores(depth, overall=True)})
            stage_errors[k] = pixels.take(depth) - pixels.gt
        review.zoom = worst_region(np.square(primary.depth - gt), boundaries, max(16, int(ZOOM_SHARE * min(frame.size))))
    review.direct = [pixels.effect(stage, head, change, stage_errors[stage])
                     for (stage, head), change in sorted(primary.contributions.items())]
    output_error = pixels.take(primary.depth) - pixels.gt if scored else None
    review.knockouts = [pixels.effect(stage, head, change, output_error)
                        for (stage, head), change in sorted(primary.knockouts.items())]
    if primary.chain_cut is not None:
        review.chain_cut = pixels.effect(-1, -1, primary.chain_cut, output_error)
    return review


@dataclass
class RunReview:
    """The frames' reviews, summed up at the end of a run (the recording's summary)."""

    model_names: list[str]
    dataset: str
    frames: list[FrameReview] = field(default_factory=list)

    def add(self, review: FrameReview) -> None:
        self.frames.append(review)

    def worst_frames(self, count: int = WORST_FRAMES) -> list[tuple[int, float]]:
        """(frame index, primary model's boundary RMSE in mm) of the `count` frames of highest
        boundary RMSE, worst first."""
        scored = [(r.index, r.metrics[0]["RMSE_boundary"]) for r in self.frames
                  if r.metrics[0] is not None and "RMSE_boundary" in r.metrics[0]]
        return sorted(scored, key=lambda item: -item[1])[:count]

    def model_means(self) -> list[dict[str, float]]:
        """Per model, its metrics averaged over the scored frames (empty without any)."""
        names = ("MAE", "RMSE", "MAE_boundary", "RMSE_boundary", "MAE_interior", "RMSE_interior")
        return [mean_over_frames([r.metrics[m] for r in self.frames if r.metrics[m] is not None], names)
                for m in range(len(self.model_names))]

    def stage_means(self) -> list[dict]:
        """The primary model's stages, each metric averaged over the scored frames, coarsest first."""
        per_stage: dict[int, list[dict]] = {}
        for review in self.frames:
            for k, stage in enumerate(review.stages):
                per_stage.setdefault(k, []).append(stage)
        return [{"stride": scores[0]["stride"], **mean_over_frames(scores, STAGE_METRICS)}
                for _, scores in sorted(per_stage.items())]

    def band_means(self) -> list[list[dict]]:
        """Per model, `mean_band_metrics` over the scored frames."""
        return [mean_band_metrics([r.bands[m] for r in self.frames if r.bands[m]])
                if any(r.bands[m] for r in self.frames) else [] for m in range(len(self.model_names))]

    def head_means(self, kind: str) -> list[dict]:
        """Per head of `kind` ("direct" or "knockouts"), over the frames: mean change and mean
        RMSE fixed on boundary and interior, and the frame where it fixed the boundary most."""
        per_head: dict[tuple[int, int], list[tuple[int, HeadEffect]]] = {}
        for review in self.frames:
            for effect in getattr(review, kind):
                per_head.setdefault((effect.stage, effect.head), []).append((review.index, effect))
        rows = []
        for (stage, head), effects in sorted(per_head.items()):
            rows.append({"stage": stage, "head": head, **_effect_means([e for _, e in effects])})
            fixes = [(e.fixed["boundary"], index) for index, e in effects if "boundary" in e.fixed]
            if fixes:
                rows[-1]["best_frame"] = max(fixes)[1]
                rows[-1]["best_fix"] = max(fixes)[0]
        return rows

    def chain_cut_means(self) -> dict[str, float]:
        effects = [r.chain_cut for r in self.frames if r.chain_cut is not None]
        return _effect_means(effects) if effects else {}


def _effect_means(effects: list[HeadEffect]) -> dict[str, float]:
    means = {}
    for region in ("boundary", "interior"):
        changes = [e.change[region] for e in effects if region in e.change]
        fixes = [e.fixed[region] for e in effects if region in e.fixed]
        if changes:
            means[f"change_{region}"] = float(np.mean(changes))
        if fixes:
            means[f"fixed_{region}"] = float(np.mean(fixes))
    return means


def _cell(row: dict, key: str, digits: int = 0) -> str:
    return f"{row[key]:.{digits}f}" if key in row else "-"


def summary_markdown(run: RunReview) -> str:
    """The run's summary: per model, per decoder stage and per head, boundary against interior;
    error by distance; the worst frames. Every number is in mm."""
    lines = ["## Run summary", ""]
    if not run.frames:
        return "\n".join(lines + ["No frame was logged."])
    source = run.frames[0].boundaries.source
    lines.append(f"{len(run.frames)} frames. Object boundaries come from the {source}'s depth jumps "
                 "(within a pixel of a jump of more than 10 %); the interior is every other scored pixel.")
    models = run.model_means()
    if any(models):
        lines += ["", "### Models (mean over frames, mm)", "",
                  "| model | RMSE boundary | RMSE interior | MAE boundary | MAE interior | RMSE | MAE |",
                  "|---|---|---|---|---|---|---|"]
        for name, means in zip(run.model_names, models):
            lines.append(f"| {name} | " + " | ".join(_cell(means, k) for k in (
                "RMSE_boundary", "RMSE_interior", "MAE_boundary", "MAE_interior", "RMSE", "MAE")) + " |")
    stages = run.stage_means()
    if stages:
        lines += ["", f"### Decoder stages of {run.model_names[0]}, coarse to fine (each stage's own depth map, mm)", "",
                  "| stage | stride | RMSE boundary | RMSE interior | MAE boundary | MAE interior | RMSE |",
                  "|---|---|---|---|---|---|---|"]
        for k, stage in enumerate(stages):
            lines.append(f"| {k} | {stage['stride']} | " + " | ".join(_cell(stage, m) for m in (
                "RMSE_boundary", "RMSE_interior", "MAE_boundary", "MAE_interior", "RMSE")) + " |")
    for kind, title in (("direct", "Heads: direct contribution to their stage's depth"),
                        ("knockouts", "Heads: knock-out (the output without the head)")):
        rows = run.head_means(kind)
        if not rows:
            continue
        lines += ["", f"### {title} (mean over frames, mm)", "",
                  "Change: mean |depth change| without the head. Fixed: RMSE without the head minus with it "
                  "(positive: the head lowered the error there). Best frame: where it fixed the boundary most.", "",
                  "| stage | head | change boundary | change interior | fixed boundary | fixed interior | best frame (fixed) |",
                  "|---|---|---|---|---|---|---|"]
        for row in rows:
            best = f"{row['best_frame']} ({row['best_fix']:.0f})" if "best_frame" in row else "-"
            lines.append(f"| {row['stage']} | {row['head']} | " + " | ".join(_cell(row, k, 1) for k in (
                "change_boundary", "change_interior", "fixed_boundary", "fixed_interior")) + f" | {best} |")
    chain = run.chain_cut_means()
    if chain:
        lines += ["", "### Chain cut (no head feeds the next; mean over frames, mm)", "",
                  "| change boundary | change interior | fixed boundary | fixed interior |", "|---|---|---|---|",
                  "| " + " | ".join(_cell(chain, k, 1) for k in (
                      "change_boundary", "change_interior", "fixed_boundary", "fixed_interior")) + " |"]
    bands = run.band_means()
    if any(bands):
        lines += ["", "### Error by distance (ground-truth depth band; mean over the frames with pixels in it, mm)", "",
                  "| band (m) | " + " | ".join(f"{n} RMSE | {n} MAE" for n in run.model_names) + " |",
                  "|---" * (1 + 2 * len(run.model_names)) + "|"]
        for i, band in enumerate(bands[0]):
            lo, hi = band["band"]
            cells = [f"{_cell(b[i], 'RMSE')} | {_cell(b[i], 'MAE')}" if b else "- | -" for b in bands]
            lines.append(f"| {lo:g}-{hi:g} | " + " | ".join(cells) + " |")
    worst = run.worst_frames()
    if worst:
        lines += ["", f"### Worst frames by boundary RMSE ({run.model_names[0]})", "",
                  "Marked on the timeline (`review/worst_frames`).", "", "| rank | frame | RMSE boundary (mm) |", "|---|---|---|"]
        lines += [f"| {rank} | {index} | {value:.0f} |" for rank, (index, value) in enumerate(worst, 1)]
    return "\n".join(lines)
