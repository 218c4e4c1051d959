"""Should the classical baselines use scipy? Times this project's nearest fill (OpenCV's 5x5
chamfer labels) and linear interpolation (OpenCV Delaunay + vectorised rasterisation) against
`scipy.ndimage.distance_transform_edt` (exact nearest) and `scipy.interpolate.griddata`
(linear, nearest outside the hull), on a KITTI-like LiDAR map and a VOID-like sparse one.

    .venv/bin/pip install scipy      # not a dependency of the project
    .venv/bin/python benchmarks/scipy_baselines.py [--repeats 5]

Prints the median time of each and how far their outputs differ, and writes
benchmarks/results/scipy_baselines.json.
"""
from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import numpy as np

from chadet_core.atomic import atomic_write
from chadet_core.baselines import fill_nearest, interpolate_linear

RESULTS = Path(__file__).parent / "results" / "scipy_baselines.json"
#: (name, height, width, points): KITTI's 1216x352 crop with ~5 % LiDAR pixels, VOID's 1500 points.
CASES = (("kitti-like 352x1216, 5 %", 352, 1216, int(0.05 * 352 * 1216)), ("void-like 480x640, 1500", 480, 640, 1500))


def sparse_map(height: int, width: int, points: int, seed: int = 0) -> np.ndarray:
    """A smooth depth field (a tilted plane with ripples) sampled at random pixels."""
    rng = np.random.default_rng(seed)
    v, u = np.mgrid[0:height, 0:width]
    dense = (10.0 + 0.02 * u + 0.05 * v + np.sin(u / 40.0) + np.cos(v / 30.0)).astype(np.float32)
    sparse = np.zeros_like(dense)
    flat = rng.choice(height * width, points, replace=False)
    sparse.flat[flat] = dense.flat[flat]
    return sparse


def scipy_nearest(sparse: np.ndarray) -> np.ndarray:
    from scipy.ndimage import distance_transform_edt

    _, (rows, cols) = distance_transform_edt(sparse <= 0, return_indices=True)
    return sparse[rows, cols]


def scipy_linear(sparse: np.ndarray) -> np.ndarray:
    from scipy.interpolate import griddata

    v, u = np.nonzero(sparse > 0)
    grid_v, grid_u = np.mgrid[0:sparse.shape[0], 0:sparse.shape[1]]
    out = griddata((v, u), sparse[v, u], (grid_v, grid_u), method="linear")
    outside = np.isnan(out)
    out[outside] = scipy_nearest(sparse)[outside]
    return out.astype(np.float32)


def median_seconds(fn, sparse: np.ndarray, repeats: int) -> float:
    fn(sparse)                                   # warm-up (imports, caches)
    times = []
    for _ in range(repeats):
        tick = time.perf_counter()
        fn(sparse)
        times.append(time.perf_counter() - tick)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    report = []
    for name, height, width, points in CASES:
        sparse = sparse_map(height, width, points)
        row = {"case": name}
        for kind, ours, theirs in (("nearest", fill_nearest, scipy_nearest), ("linear", interpolate_linear, scipy_linear)):
            ours_s, theirs_s = median_seconds(ours, sparse, args.repeats), median_seconds(theirs, sparse, args.repeats)
            differ = np.abs(ours(sparse) - theirs(sparse))
            row[kind] = {"ours_ms": 1000 * ours_s, "scipy_ms": 1000 * theirs_s,
                         "pixels_differing": float((differ > 1e-3).mean()), "max_difference_m": float(differ.max())}
            print(f"{name:28s} {kind:8s} ours {1000 * ours_s:7.1f} ms   scipy {1000 * theirs_s:7.1f} ms   "
                  f"{100 * row[kind]['pixels_differing']:.2f} % of pixels differ (max {differ.max():.3f} m)")
        report.append(row)
    text = json.dumps(report, indent=2)
    atomic_write(RESULTS, lambda tmp: Path(tmp).write_text(text), overwrite=True)
    print(f"results written to {RESULTS}")


if __name__ == "__main__":
    main()
