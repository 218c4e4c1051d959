"""95 % bootstrap intervals of the evaluation metrics, pooled over worlds.

Frames of one world (a synthetic seed's scene, a KITTI drive) share their objects, lighting and
layout, so their errors are not independent: an interval over frames would be far too narrow
with 10 frames per world. The unit that is resampled is the world.
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from chadet_core.data.frame import FrameId
from chadet_core.errors import UserInputError
from chadet_core.evaluation.metrics import METRIC_NAMES, REGION_METRIC_NAMES

#: The metrics given intervals: the four, and MAE / RMSE at boundaries and in the interior.
INTERVAL_METRICS = (*METRIC_NAMES, *REGION_METRIC_NAMES)
#: Datasets whose frame sequence is one world: a synthetic seed's, a KITTI drive, a VOID sequence.
SEQUENCE_WORLDS = ("synthetic-street", "synthetic-room", "kitti", "kitti-val-selection", "void")
BOOTSTRAP_RESAMPLES = 2000
#: Fixed, so that one evaluation prints the same intervals every time.
BOOTSTRAP_SEED = 0


def world_of(frame_id: FrameId) -> str:
    """The world (the group of frames resampled together) of a frame: its sequence where the
    dataset's sequences are worlds (`SEQUENCE_WORLDS`), its scene for NYUv2 frames named
    `scene/index`, and otherwise the frame itself (a labelled split or a folder of one's own says
    nothing about which frames share a scene)."""
    if frame_id.dataset in SEQUENCE_WORLDS:
        return f"{frame_id.dataset}/{frame_id.sequence}"
    if frame_id.dataset == "nyuv2" and "/" in frame_id.frame:
        return f"{frame_id.dataset}/{frame_id.sequence}/{frame_id.frame.split('/', 1)[0]}"
    return str(frame_id)


def per_world_means(per_frame: Sequence[Mapping[str, float | str]], worlds: Mapping[str, str],
                    names: Sequence[str] = INTERVAL_METRICS) -> dict[str, dict[str, float]]:
    """{metric: {world: the metric averaged over the world's frames that have it}}.

    Args:
        per_frame: one dict per evaluated frame, its name under "frame" and its metrics (units as
            `compute_metrics` / `region_metrics`); a region metric may be missing.
        worlds: frame name -> world name (`world_of`), for every frame of `per_frame`.
        names: the metrics to average; one no frame has is left out.
    """
    missing = [str(f.get("frame")) for f in per_frame if f.get("frame") not in worlds]
    if missing:
        raise UserInputError(f"frames {missing[:3]} have no world: expected every per-frame entry's 'frame' "
                             f"to be a key of the frame -> world mapping")
    grouped: dict[str, dict[str, list[float]]] = {}
    for frame in per_frame:
        world = worlds[str(frame["frame"])]
        for name in names:
            if name in frame:
                grouped.setdefault(name, {}).setdefault(world, []).append(float(frame[name]))
    return {name: {world: float(np.mean(values)) for world, values in by_world.items()}
            for name, by_world in grouped.items()}


def _resample_indices(count: int, resamples: int, seed: int) -> np.ndarray:
    """(resamples, count) int: which of `count` worlds each bootstrap resample draws."""
    if resamples < 1:
        raise UserInputError(f"need at least 1 bootstrap resample, got {resamples}")
    return np.random.default_rng(seed).integers(0, count, (resamples, count))


def _percentiles(statistic: np.ndarray, level: float) -> tuple[float, float]:
    """(low, high) of the central `level` share of the resampled statistic."""
    tail = 100 * (1 - level) / 2
    low, high = np.percentile(statistic, [tail, 100 - tail])
    return float(low), float(high)


def _check_level(level: float) -> None:
    if not 0 < level < 1:
        raise UserInputError(f"interval level must be between 0 and 1 (e.g. 0.95), got {level}")


def world_intervals(per_frame: Sequence[Mapping[str, float | str]], worlds: Mapping[str, str],
                    names: Sequence[str] = INTERVAL_METRICS, resamples: int = BOOTSTRAP_RESAMPLES,
                    seed: int = BOOTSTRAP_SEED, level: float = 0.95) -> dict:
    """Each metric's mean over worlds and its percentile bootstrap interval.

    The protocol: each metric per image (`compute_metrics`, `region_metrics`), then averaged
    over each world's frames (`per_world_means`), then averaged over the worlds, every world
    weighing the same. The interval resamples the worlds with replacement `resamples` times (one
    set of draws, from numpy's generator seeded with `seed`, for every metric) and takes the
    central `level` share of the resampled means. With one world it is that world's value.

    Args:
        per_frame, worlds, names: as `per_world_means`.
    Returns:
        {"level", "resamples", "seed", "metrics": {metric: {"mean", "low", "high", "worlds" (how
        many have the metric), "per_world": {world: mean}}}}; units those of the metric.
    """
    _check_level(level)
    metrics = {}
    for name, by_world in per_world_means(per_frame, worlds, names).items():
        values = np.array(list(by_world.values()))
        resampled = values[_resample_indices(len(values), resamples, seed)].mean(axis=1)
        low, high = _percentiles(resampled, level)
        metrics[name] = {"mean": float(values.mean()), "low": low, "high": high, "worlds": len(values),
                         "per_world": by_world}
    return {"level": level, "resamples": resamples, "seed": seed, "metrics": metrics}


def paired_intervals(per_frame: Sequence[Mapping[str, float | str]],
                     reference_per_frame: Sequence[Mapping[str, float | str]], worlds: Mapping[str, str],
                     names: Sequence[str] = INTERVAL_METRICS, resamples: int = BOOTSTRAP_RESAMPLES,
                     seed: int = BOOTSTRAP_SEED, level: float = 0.95) -> dict:
    """A model against a reference on the same worlds: the difference (model minus reference)
    of each metric, with its percentile bootstrap interval, in the metric's unit and in percent
    of the reference.

    The protocol is `world_intervals`' on the per-world differences: per image, then per world
    (each model's mean over the world's frames), then over the worlds present for both models.
    Each resample draws the same worlds for the model and the reference (the difference is
    paired, so what one world makes hard for both cancels); the percentage of a resample is
    100 * mean difference / mean reference value over its worlds, so a difference whose interval
    excludes 0 has a percentage whose interval does too.

    Args:
        per_frame, reference_per_frame: the model's and the reference's per-frame metrics.
        worlds: frame name -> world name, for the frames of both.
        names, resamples, seed, level: as `world_intervals`.
    Returns:
        {"level", "resamples", "seed", "metrics": {metric: {"difference", "low", "high",
        "percent", "percent_low", "percent_high", "worlds", "per_world": {world: difference}}}}.
    """
    _check_level(level)
    model = per_world_means(per_frame, worlds, names)
    reference = per_world_means(reference_per_frame, worlds, names)
    metrics = {}
    for name in names:
        shared = sorted(set(model.get(name, {})) & set(reference.get(name, {})))
        if not shared:
            continue
        ours = np.array([model[name][w] for w in shared])
        theirs = np.array([reference[name][w] for w in shared])
        draws = _resample_indices(len(shared), resamples, seed)
        difference = ours[draws].mean(axis=1) - theirs[draws].mean(axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):
            percent = 100 * difference / theirs[draws].mean(axis=1)
            mean_percent = float(100 * (ours.mean() - theirs.mean()) / theirs.mean())
        low, high = _percentiles(difference, level)
        percent_low, percent_high = _percentiles(percent, level)
        metrics[name] = {"difference": float(ours.mean() - theirs.mean()), "low": low, "high": high,
                         "percent": mean_percent, "percent_low": percent_low, "percent_high": percent_high,
                         "worlds": len(shared), "per_world": dict(zip(shared, (ours - theirs).tolist()))}
    return {"level": level, "resamples": resamples, "seed": seed, "metrics": metrics}
