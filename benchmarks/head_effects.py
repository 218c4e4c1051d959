"""What each attention head of a trained CHADET changes, on one frame of the demo's world: the
depth change when that head alone is knocked out (the app's `--knockouts` view), where it is,
and whether the head brings the depth closer to the ground truth there.

    python benchmarks/head_effects.py [--frame 10] [--seed 1000042] [--weights W] [--out F.json]

Per head: mean and 99th-percentile |change| (mm) over the frame, the box (rows, columns) of the
1 % most changed pixels, and the mean absolute error (mm) in that box with and without the head.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from chadet_core.data.synthetic import SyntheticWorld
from chadet_core.inference.predictor import Predictor, load_depth_model


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=1_000_042)
    parser.add_argument("--frame", type=int, default=10, help="index in the demo's 20 frames")
    parser.add_argument("--weights", type=Path, help="default: the shipped street weights")
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    if not 0 <= args.frame < 20:
        parser.error("--frame must be in 0..19 (the demo logs 20 frames)")
    frame = SyntheticWorld("street", args.seed, 352, 1216).render_sequence(args.frame + 1)[args.frame]
    model, name = load_depth_model(args.weights, "street", "synthetic-street")
    prediction = Predictor(model, name, knockouts=True).predict(frame)
    gt, valid = frame.gt_depth, frame.gt_depth > 0
    strides = [model.config.strides[k] for k in reversed(range(model.config.num_stages))]
    rows = []
    for (stage, head), change in sorted(prediction.knockouts.items()):
        magnitude = np.abs(change)
        top = magnitude >= np.quantile(magnitude, 0.99)
        r, c = np.nonzero(top)
        box = (slice(int(np.percentile(r, 5)), int(np.percentile(r, 95)) + 1),
               slice(int(np.percentile(c, 5)), int(np.percentile(c, 95)) + 1))
        inside = valid[box]
        with_head = np.abs(prediction.depth[box] - gt[box])[inside].mean()
        without = np.abs(prediction.depth[box] + change[box] - gt[box])[inside].mean()
        rows.append({"stage_stride": strides[stage], "head": head, "mean_change_mm": 1000 * float(magnitude.mean()),
                     "p99_change_mm": 1000 * float(np.quantile(magnitude, 0.99)),
                     "box_rows": [box[0].start, box[0].stop], "box_cols": [box[1].start, box[1].stop],
                     "box_mae_with_head_mm": 1000 * float(with_head), "box_mae_without_head_mm": 1000 * float(without)})
        print(f"stage s{strides[stage]:<2d} head {head}: mean |change| {rows[-1]['mean_change_mm']:7.1f} mm, "
              f"p99 {rows[-1]['p99_change_mm']:8.1f} mm, top-1 % box rows {box[0].start}-{box[0].stop} "
              f"cols {box[1].start}-{box[1].stop}: MAE {1000 * with_head:7.1f} mm with the head, "
              f"{1000 * without:7.1f} mm without")
    if args.out:
        args.out.write_text(json.dumps({"seed": args.seed, "frame": args.frame, "model": name, "heads": rows}, indent=2))


if __name__ == "__main__":
    torch.set_num_threads(1)
    main()
