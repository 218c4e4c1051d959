"""Where a model's error comes from on held-out synthetic frames: by ground-truth depth band,
above versus below the sparse input's top row (outdoors: the LiDAR's top beam; above it the
network has no point and must read depth from the image alone), and at object boundaries
(`depth_edge_mask`: within a pixel of a depth jump of more than 10 %) versus elsewhere.

    python benchmarks/error_bands.py [--world street] [--ckpt W --ckpt pullpush ...] [--seeds 2] [--frames 4]

Prints, per model: RMSE; the share of the squared error and of the pixels above the top row; RMSE
at boundaries and elsewhere, below and above that row, and at the input points more than 10 % off
the ground truth (`error_regions`); the share of the pixels, RMSE and MAE (mm) per depth band
(`chadet_core.evaluation.bands`: 10 m bands outdoors, 1 m indoors, per frame then averaged over
the frames with pixels in the band, as `chadet-viz eval` reports them).
Defaults: the shipped weights against pullpush and morphological.
"""
from __future__ import annotations

import numpy as np

from chadet_core.datasets import dataset_spec
from chadet_core.evaluation.bands import band_metrics, depth_bands, mean_band_metrics
from chadet_core.evaluation.metrics import error_regions, eval_mask
from chadet_core.inference.predictor import Predictor, load_depth_model
from held_out import held_out_frames, held_out_parser, parse_held_out

SIZES = {"street": (375, 1242), "room": (480, 640)}


def accumulate(predictor: Predictor, frames, eval_range, bands) -> dict:
    """Squared error pooled over the frames' pixels (all, above the top sparse row, per region),
    and each frame's `band_metrics`."""
    sums = {"sq": 0.0, "n": 0, "above_sq": 0.0, "above_n": 0, "regions": {}, "bands": []}
    for frame in frames:
        gt, depth = frame.gt_depth, predictor.predict(frame).depth
        valid = eval_mask(gt, *eval_range)
        regions = error_regions(gt, frame.sparse_depth, valid)
        above = regions["above_boundary"] | regions["above_elsewhere"]
        error = depth - gt
        sums["bands"].append(band_metrics(depth, gt, *eval_range, bands, str(frame.id)))
        sums["sq"] += np.square(error[valid]).sum()
        sums["n"] += valid.sum()
        sums["above_sq"] += np.square(error[above]).sum()
        sums["above_n"] += above.sum()
        for region, selected in regions.items():
            sq, n = sums["regions"].get(region, (0.0, 0))
            sums["regions"][region] = (sq + np.square(error[selected]).sum(), n + selected.sum())
    return sums


def main() -> None:
    args = parse_held_out(held_out_parser(__doc__, sorted(SIZES)))
    dataset = f"synthetic-{args.world}"
    eval_range, bands = dataset_spec(dataset).eval_range, depth_bands(dataset)
    h, w = SIZES[args.world]
    frames = held_out_frames(args.world, args.seeds, args.frames, h, w)
    print(f"{dataset}: {len(frames)} held-out frames at {h}x{w}; bands (m): "
          + ", ".join(f"{a:g}-{b:g}" for a, b in zip(bands[:-1], bands[1:])))
    for spec in args.ckpt or [None, "pullpush", "morphological"]:
        model, name = load_depth_model(spec, args.world, dataset)
        sums = accumulate(Predictor(model, name), frames, eval_range, bands)
        total_sq, total_n = sums["sq"], sums["n"]
        above_error, above_pixels = 100 * sums["above_sq"] / total_sq, 100 * sums["above_n"] / total_n
        print(f"{name}: RMSE {1000 * np.sqrt(total_sq / total_n):.0f} mm; above the top sparse row: "
              f"{above_error:.0f} % of the squared error, {above_pixels:.0f} % of the pixels")
        for region, (sq, n) in sums["regions"].items():
            label = region.replace("_", " ")
            print(f"  {label:20s} {100 * n / total_n:5.1f} % of the pixels, {100 * sq / total_sq:5.1f} % of the "
                  f"squared error, RMSE {1000 * np.sqrt(sq / max(n, 1)):.0f} mm")
        per_band = mean_band_metrics(sums["bands"])
        print("  band m      " + " ".join(f"{'{:g}-{:g}'.format(*b['band']):>7s}" for b in per_band))
        print("  pixels %    " + " ".join(f"{100 * b['pixels'] / total_n:7.1f}" for b in per_band))
        print("  RMSE mm     " + " ".join(f"{b['RMSE']:7.0f}" if b["frames"] else "      -" for b in per_band))
        print("  MAE mm      " + " ".join(f"{b['MAE']:7.0f}" if b["frames"] else "      -" for b in per_band))


if __name__ == "__main__":
    main()
