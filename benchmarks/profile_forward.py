"""Where CHADET's forward spends its time: per module (forward hooks) and per operator
(torch.profiler), at one size, on the CPU.

    python benchmarks/profile_forward.py --size 1216x352 --runs 10 [--channels-last] [--out F.json]

Prints a table of milliseconds per module (median over the runs) and the operators with the
most self time; `--out` also writes both as JSON (benchmarks/results/ keeps the ones quoted in
the README). Weights are random: timing does not depend on them.
"""
from __future__ import annotations

import argparse
import json
import statistics
import time
from collections import defaultdict
from pathlib import Path

import torch
from torch.profiler import ProfilerActivity, profile

from chadet_core.benchmark import default_network, describe_machine
from chadet_core.model import Chadet
from chadet_core.model.inputs import synthetic_inputs
from chadet_viz.commands.common import parse_wh


def module_times(net: Chadet, inputs, runs: int) -> dict[str, float]:
    """Median wall milliseconds of each top-level part of the network, and of the whole."""
    parts = {"sparse_to_dense": net.sparse_to_dense, "rgb_encoder": net.rgb_encoder,
             "depth_encoder": net.depth_encoder}
    for j, stage in enumerate(net.stages):
        parts[f"stage{j}.fuse"] = stage.fuse
        parts[f"stage{j}.position"] = stage.position
        parts[f"stage{j}.refine_rgbd"] = stage.refine_rgbd
        parts[f"stage{j}.refine_depth"] = stage.refine_depth
        parts[f"stage{j}.attention"] = stage.attention
        parts[f"upsample{j}"] = net.upsamples[j]
    samples: dict[str, list[float]] = defaultdict(list)
    started: dict[str, float] = {}
    handles = []
    for name, module in parts.items():
        handles.append(module.register_forward_pre_hook(lambda m, a, name=name: started.__setitem__(name, time.perf_counter())))
        handles.append(module.register_forward_hook(
            lambda m, a, o, name=name: samples[name].append(1000 * (time.perf_counter() - started[name]))))
    try:
        with torch.inference_mode():
            net(*inputs)  # warm-up
            samples.clear()
            for _ in range(runs):
                t0 = time.perf_counter()
                net(*inputs)
                samples["total"].append(1000 * (time.perf_counter() - t0))
    finally:
        for handle in handles:
            handle.remove()
    # A stage runs once per forward, so summing per run and taking the median is per forward.
    return {name: statistics.median(values) for name, values in samples.items()}


def operator_table(net: Chadet, inputs, runs: int, top: int) -> list[dict]:
    with torch.inference_mode():
        net(*inputs)
        with profile(activities=[ProfilerActivity.CPU]) as prof:
            for _ in range(runs):
                net(*inputs)
    rows = sorted(prof.key_averages(), key=lambda e: e.self_cpu_time_total, reverse=True)[:top]
    return [{"op": e.key, "calls_per_forward": e.count / runs,
             "self_ms_per_forward": e.self_cpu_time_total / 1000 / runs} for e in rows]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--size", default="1216x352", help="WIDTHxHEIGHT")
    parser.add_argument("--runs", type=int, default=10)
    parser.add_argument("--top", type=int, default=15)
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: the default)")
    parser.add_argument("--channels-last", action="store_true", help="run in channels-last memory format")
    parser.add_argument("--out", type=Path, help="also write the tables as JSON here")
    args = parser.parse_args()
    try:
        width, height = parse_wh(args.size, "--size")
    except ValueError as exc:
        parser.error(str(exc))
    if args.threads:
        torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    net = default_network().eval()
    inputs = synthetic_inputs(1, height, width)
    if args.channels_last:
        net = net.to(memory_format=torch.channels_last)
        inputs = tuple(x.contiguous(memory_format=torch.channels_last) if x.dim() == 4 else x for x in inputs)
    modules = module_times(net, inputs, args.runs)
    operators = operator_table(net, inputs, max(2, args.runs // 3), args.top)
    print(f"CHADET forward {width}x{height}, {torch.get_num_threads()} threads"
          f"{', channels-last' if args.channels_last else ''}: median {modules['total']:.1f} ms")
    print(f"{'module':<28}{'ms':>9}")
    for name, ms in sorted(modules.items(), key=lambda kv: -kv[1]):
        if name != "total":
            print(f"{name:<28}{ms:>9.1f}")
    print(f"\n{'operator':<44}{'calls':>7}{'self ms':>10}")
    for row in operators:
        print(f"{row['op']:<44}{row['calls_per_forward']:>7.0f}{row['self_ms_per_forward']:>10.1f}")
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        report = {"size": [width, height], "threads": torch.get_num_threads(), "channels_last": args.channels_last,
                  "machine": describe_machine(), "modules_ms": modules, "operators": operators}
        args.out.write_text(json.dumps(report, indent=2))
        print(f"\nwrote {args.out}")


if __name__ == "__main__":
    main()
