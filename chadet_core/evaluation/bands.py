"""Error by distance: MAE and RMSE (mm) per band of ground-truth depth, per image then averaged
over the images that have pixels in the band (the protocol of the other metrics).

Bands are 10 m wide in the street world (KITTI, the synthetic street: 0-10, 10-20, ... up to the
evaluation range's maximum, 100 m) and 1 m wide in the room world (VOID, NYUv2, the synthetic
room: 0-1, ... 4-5 m). Only the evaluated pixels (`eval_mask`: valid ground truth inside the
dataset's evaluation range) are scored, so the room's first band holds the depths from the range's
minimum, 0.2 m, to 1 m.
"""
from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch

from chadet_core.datasets import DATASETS, DOMAIN_OF_WORLD, dataset_spec
from chadet_core.errors import UserInputError
from chadet_core.evaluation.metrics import _as_depth_image, compute_metrics, eval_mask

#: Band width in metres of each world.
BAND_WIDTH_M: dict[str, float] = {"street": 10.0, "room": 1.0}


def depth_bands(domain_or_dataset: str) -> tuple[float, ...]:
    """Band edges in metres, increasing from 0: `BAND_WIDTH_M` of the world (10 m outdoors, 1 m
    indoors) up to the evaluation range's maximum, rounded up to a whole band (KITTI and the
    synthetic street: 0, 10, ..., 100; VOID, NYUv2 and the synthetic room: 0, 1, ..., 5).

    Args:
        domain_or_dataset: a dataset name (`chadet_core.datasets.DATASETS`: its `world` and
            `eval_range` decide), a world (`street`, `room`) or a network domain (`outdoor`,
            `indoor`), which take the widest evaluation range of their datasets.
    Raises:
        UserInputError: any other name.
    """
    worlds_of_domain = {domain: world for world, domain in DOMAIN_OF_WORLD.items()}
    if domain_or_dataset in DATASETS:
        spec = dataset_spec(domain_or_dataset)
        world, top = spec.world, spec.eval_range[1]
    elif domain_or_dataset in BAND_WIDTH_M or domain_or_dataset in worlds_of_domain:
        world = worlds_of_domain.get(domain_or_dataset, domain_or_dataset)
        top = max(spec.eval_range[1] for spec in DATASETS.values() if spec.world == world)
    else:
        raise UserInputError(f"no depth bands for {domain_or_dataset!r}: expected a dataset "
                             f"({', '.join(DATASETS)}), a world (street, room) or a domain (outdoor, indoor)")
    width = BAND_WIDTH_M[world]
    count = max(1, math.ceil(top / width - 1e-9))
    return tuple(float(i * width) for i in range(count + 1))


def _check_edges(edges: Sequence[float]) -> np.ndarray:
    """(B + 1,) float64 of band edges: at least two, finite, >= 0 and strictly increasing."""
    try:
        array = np.asarray(edges, dtype=np.float64)
    except (TypeError, ValueError):
        raise UserInputError(f"band edges must be numbers in metres, got {edges!r}") from None
    if array.ndim != 1 or array.size < 2:
        raise UserInputError(f"band edges need at least two values (one band), got {list(np.atleast_1d(array))}")
    if not np.isfinite(array).all() or (array < 0).any():
        raise UserInputError(f"band edges must be finite depths >= 0 m, got {array.tolist()}")
    if (np.diff(array) <= 0).any():
        raise UserInputError(f"band edges must be strictly increasing, got {array.tolist()}")
    return array


def band_metrics(
    pred: np.ndarray | torch.Tensor,
    gt: np.ndarray | torch.Tensor,
    min_depth: float,
    max_depth: float,
    edges: Sequence[float],
    frame: str = "frame",
) -> list[dict]:
    """MAE and RMSE (mm) of one frame per band of its ground-truth depth.

    Band i holds the evaluated pixels (`eval_mask(gt, min_depth, max_depth)`) with
    edges[i] <= gt < edges[i + 1]; the last band is closed, edges[-2] <= gt <= edges[-1]. Pixels
    outside [edges[0], edges[-1]] are in no band.

    Args:
        pred: (H, W) predicted depth, metres (leading singleton dimensions allowed; numpy or torch).
        gt: (H, W) ground truth, metres, 0 = invalid.
        min_depth, max_depth: evaluation range, metres, inclusive.
        edges: (B + 1,) band edges, metres, strictly increasing (`depth_bands`).
        frame: name used in error messages.
    Returns:
        B dicts, in the order of the edges: {"band": [lo, hi] (m), "pixels": int, "MAE": mm,
        "RMSE": mm}; a band without a pixel has "pixels": 0 and no MAE / RMSE.
    Raises:
        UserInputError: bad edges; shapes differ, or the prediction is not finite and positive on
            the evaluated pixels (as `compute_metrics`).
        EmptyMaskError: no ground-truth pixel in range (as `compute_metrics`).
    """
    bounds = _check_edges(edges)
    compute_metrics(pred, gt, min_depth, max_depth, frame)    # the same checks of shapes and values
    pred_m, gt_m = _as_depth_image(pred, frame), _as_depth_image(gt, frame)
    mask = eval_mask(gt_m, min_depth, max_depth)
    bands = []
    for i, (lo, hi) in enumerate(zip(bounds[:-1], bounds[1:])):
        last = i == len(bounds) - 2
        selected = mask & (gt_m >= lo) & ((gt_m <= hi) if last else (gt_m < hi))
        entry: dict = {"band": [float(lo), float(hi)], "pixels": int(selected.sum())}
        if entry["pixels"]:
            error_mm = (pred_m[selected] - gt_m[selected]) * 1000.0
            entry["MAE"] = float(np.abs(error_mm).mean())
            entry["RMSE"] = float(np.sqrt((error_mm**2).mean()))
        bands.append(entry)
    return bands


def mean_band_metrics(per_frame: Sequence[Sequence[dict]]) -> list[dict]:
    """Each band's MAE and RMSE (mm) averaged over the frames with pixels in it.

    Args:
        per_frame: one `band_metrics` list per frame, all on the same edges.
    Returns:
        One dict per band: {"band": [lo, hi] (m), "frames": how many frames had pixels in it,
        "pixels": their total, "MAE": mm, "RMSE": mm}; a band no frame has a pixel in has
        "frames": 0, "pixels": 0 and no MAE / RMSE. No frame gives [].
    Raises:
        UserInputError: the frames' bands differ.
    """
    if not per_frame:
        return []
    bands = [list(map(float, entry["band"])) for entry in per_frame[0]]
    for index, frame in enumerate(per_frame):
        if [list(map(float, entry["band"])) for entry in frame] != bands:
            raise UserInputError(f"frame {index} is scored on other depth bands than frame 0: "
                                 f"{[entry['band'] for entry in frame]} vs {bands}")
    means = []
    for i, band in enumerate(bands):
        scored = [frame[i] for frame in per_frame if frame[i]["pixels"] > 0]
        entry: dict = {"band": band, "frames": len(scored), "pixels": int(sum(s["pixels"] for s in scored))}
        if scored:
            entry["MAE"] = float(np.mean([s["MAE"] for s in scored]))
            entry["RMSE"] = float(np.mean([s["RMSE"] for s in scored]))
        means.append(entry)
    return means


def band_label(band: Sequence[float]) -> str:
    """"0-10 m" for the band [0, 10]."""
    return f"{band[0]:g}-{band[1]:g} m"
