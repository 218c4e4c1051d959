"""CHADET against KBNet (Wong and Soatto 2021, the paper's baseline), side by side in one process:
CPU forward latency at 1216x352, batch 1; KBNet in both memory layouts, CHADET through the app's
default path (the shipped street weights, BatchNorm folded, channels-last, eager), both with the
app's OpenMP setting (OMP_WAIT_POLICY=PASSIVE unless set) and its allocator (`keep_freed_memory`).

    .venv/bin/python benchmarks/peer_speed.py --kbnet PATH/TO/calibrated-backprojection-network \\
        [--rounds 5] [--runs 5] [--threads 2] [--out benchmarks/results/peer_speed.json]

KBNet runs from a checkout the user points at: its `src/` goes on sys.path and its own
`KBNetModel` is built with the KITTI settings of its `bash/kitti/run_kbnet_kitti_validation.sh`.
Nothing is downloaded and none of its code is copied here; the modules only its training needs
(torchvision, and matplotlib through its log_utils) are stubbed when they are not installed.
Rounds alternate the networks, so a drift of this 2-core VM's speed falls on all of them alike.
KBNet has random weights (its latency does not depend on them).
"""
from __future__ import annotations

import argparse
import importlib
import json
import os
import statistics
import sys
import time
import types
from pathlib import Path

# As `chadet-viz` and `chadet-viz bench` run, for both networks (before torch loads OpenMP).
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import torch  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from chadet_core.allocator import keep_freed_memory  # noqa: E402
from chadet_core.inference.predictor import prepare_for_inference, shipped_weights  # noqa: E402
from chadet_core.inference.weights import load_weights  # noqa: E402
from chadet_core.model.inputs import synthetic_inputs  # noqa: E402

#: KBNet's KITTI network (bash/kitti/run_kbnet_kitti_validation.sh in its repository).
KBNET_KITTI = dict(
    input_channels_image=3, input_channels_depth=2,
    min_pool_sizes_sparse_to_dense_pool=[5, 7, 9, 11, 13], max_pool_sizes_sparse_to_dense_pool=[15, 17],
    n_convolution_sparse_to_dense_pool=3, n_filter_sparse_to_dense_pool=8,
    n_filters_encoder_image=[48, 96, 192, 384, 384], n_filters_encoder_depth=[16, 32, 64, 128, 128],
    resolutions_backprojection=[0, 1, 2, 3], n_filters_decoder=[256, 128, 128, 64, 12], deconv_type="up",
    weight_initializer="xavier_normal", activation_func="leaky_relu", min_predict_depth=1.5, max_predict_depth=100.0,
)
_KBNET_PARTS = ("sparse_to_dense_pool", "encoder", "decoder")


def load_kbnet(checkout: Path):
    """KBNet's own model class from `checkout`, and a builder of its KITTI network on the CPU."""
    source = checkout / "src"
    if not (source / "kbnet_model.py").is_file():
        raise SystemExit(f"{checkout}: not a KBNet checkout (expected src/kbnet_model.py)")
    sys.path.insert(0, str(source))
    for name in ("torchvision", "log_utils"):
        try:
            importlib.import_module(name)
        except ImportError:
            sys.modules[name] = types.ModuleType(name)     # imported by its training code only
    kbnet_model = importlib.import_module("kbnet_model")

    def build(channels_last: bool):
        model = kbnet_model.KBNetModel(**KBNET_KITTI, device=torch.device("cpu"))
        model.eval()
        if channels_last:
            for part in _KBNET_PARTS:
                getattr(model, part).to(memory_format=torch.channels_last)
        parameters = sum(p.numel() for part in _KBNET_PARTS for p in getattr(model, part).parameters())
        return model, parameters

    return build


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--kbnet", type=Path, required=True, help="a checkout of alexklwong/calibrated-backprojection-network")
    parser.add_argument("--rounds", type=int, default=5, help="rounds; each times every network --runs times")
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--threads", type=int, default=0, help="torch intra-op threads (0: torch's default)")
    parser.add_argument("--size", default="1216x352", help="WIDTHxHEIGHT")
    parser.add_argument("--out", type=Path, default=REPO / "benchmarks" / "results" / "peer_speed.json")
    args = parser.parse_args()
    keep_freed_memory()         # as `chadet-viz` runs (chadet_viz.cli.entry), for both networks
    if args.threads:
        torch.set_num_threads(args.threads)
    width, height = (int(v) for v in args.size.split("x"))
    build_kbnet = load_kbnet(args.kbnet)
    image, sparse, K = synthetic_inputs(1, height, width)
    validity = (sparse > 0).float()
    last = lambda t: t.contiguous(memory_format=torch.channels_last)   # noqa: E731

    chadet = prepare_for_inference(load_weights(shipped_weights("street")), "cpu")
    kbnet_nchw, kbnet_params = build_kbnet(channels_last=False)
    kbnet_last, _ = build_kbnet(channels_last=True)
    calls = {
        "chadet (shipped, the app's path)": lambda: chadet(last(image), last(sparse), K),
        "kbnet (contiguous)": lambda: kbnet_nchw.forward(image, sparse, validity, K),
        "kbnet (channels-last)": lambda: kbnet_last.forward(last(image), last(sparse), last(validity), K),
    }
    times: dict[str, list[float]] = {name: [] for name in calls}
    with torch.inference_mode():
        for call in calls.values():      # warm-up: oneDNN picks its kernels on the first calls
            call(), call()
        for _ in range(args.rounds):
            for name, call in calls.items():
                for _ in range(args.runs):
                    start = time.perf_counter()
                    call()
                    times[name].append(time.perf_counter() - start)
    medians = {name: 1000 * statistics.median(t) for name, t in times.items()}
    kbnet_best = min(medians["kbnet (contiguous)"], medians["kbnet (channels-last)"])
    result = {
        "size": f"{width}x{height}", "batch": 1, "threads": torch.get_num_threads(), "torch": torch.__version__,
        "cpu": _cpu(), "omp_wait_policy": os.environ.get("OMP_WAIT_POLICY"), "rounds": args.rounds, "runs_per_round": args.runs, "median_ms": medians,
        "params": {"chadet": sum(p.numel() for p in chadet.parameters()), "kbnet": kbnet_params},
        "chadet_over_best_kbnet": medians["chadet (shipped, the app's path)"] / kbnet_best,
        "kbnet_checkout": str(args.kbnet),
    }
    for name, ms in medians.items():
        print(f"{name:>34}: {ms:7.1f} ms")
    print(f"CHADET / KBNet at its best layout: {result['chadet_over_best_kbnet']:.3f}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.out.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(result, indent=2))
    tmp.replace(args.out)
    print(f"results written to {args.out}")


def _cpu() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            return next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        return os.uname().machine


if __name__ == "__main__":
    main()
