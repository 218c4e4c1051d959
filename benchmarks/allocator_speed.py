"""What `chadet_core.allocator.keep_freed_memory` (applied by the `chadet-viz` command) is worth:
the 1216x352 forward of the shipped street network and one training step (batch 4, 224x768,
forward, backward and Adam), with glibc's default settings and with the tuned ones.

    python benchmarks/allocator_speed.py [--rounds 3] [--threads 2] [--out F.json]

The setting is process-wide, so each measurement runs in its own interpreter; the two settings
alternate, round after round, so that a machine's drift hits both alike. Prints the median time
of each setting over all rounds and the peak resident memory.
"""
from __future__ import annotations

import argparse
import json
import resource
import statistics
import subprocess
import sys
import time
from functools import partial
from pathlib import Path

SETTINGS = ("glibc-default", "keep-freed-memory")


def measure(setting: str, threads: int, repeats: int) -> dict:
    """One interpreter's measurement: median forward and training-step times in ms."""
    from chadet_core.allocator import keep_freed_memory

    applied = keep_freed_memory() if setting == "keep-freed-memory" else False
    import torch

    from chadet_core.inference.predictor import prepare_for_inference, shipped_weights
    from chadet_core.inference.weights import load_weights

    torch.set_num_threads(threads)
    g = torch.Generator().manual_seed(0)

    def inputs(batch: int, h: int, w: int) -> tuple[torch.Tensor, ...]:
        sparse = torch.zeros(batch, 1, h, w)
        points = torch.rand(batch, 1, h, w, generator=g) < 0.05
        sparse[points] = 5 + 40 * torch.rand(int(points.sum()), generator=g)
        K = torch.tensor([[721.5, 0, w / 2], [0, 721.5, h / 2], [0, 0, 1.0]]).expand(batch, 3, 3)
        return torch.rand(batch, 3, h, w, generator=g), sparse, K

    def median_ms(step, n: int) -> float:
        step()
        times = []
        for _ in range(n):
            started = time.perf_counter()
            step()
            times.append(time.perf_counter() - started)
        return 1000 * statistics.median(times)

    image, sparse, K = inputs(1, 352, 1216)
    inference = prepare_for_inference(load_weights(shipped_weights("street")))
    with torch.no_grad():
        forward_ms = median_ms(partial(inference, image, sparse, K), repeats)
    del inference
    model = load_weights(shipped_weights("street")).train()
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-4)
    batch = inputs(4, 224, 768)

    def train_step() -> None:
        depth = model(*batch)
        loss = (depth - 10.0).abs().mean()
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()

    step_ms = median_ms(train_step, max(2, repeats // 2))
    return {"setting": setting, "applied": applied, "forward_ms": forward_ms, "train_step_ms": step_ms,
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=15, help="forwards per interpreter (half as many steps)")
    parser.add_argument("--out", type=Path)
    parser.add_argument("--child", choices=SETTINGS, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if min(args.rounds, args.threads, args.repeats) < 1:
        parser.error("--rounds, --threads and --repeats must be >= 1")
    if args.child:
        print(json.dumps(measure(args.child, args.threads, args.repeats)))
        return
    runs = []
    for round_ in range(args.rounds):
        for setting in SETTINGS if round_ % 2 == 0 else SETTINGS[::-1]:
            command = [sys.executable, __file__, "--child", setting, "--threads", str(args.threads),
                       "--repeats", str(args.repeats)]
            done = subprocess.run(command, capture_output=True, text=True)
            if done.returncode:
                raise SystemExit(f"the {setting} measurement failed:\n{done.stderr}")
            runs.append(json.loads(done.stdout.strip().splitlines()[-1]))
            r = runs[-1]
            print(f"round {round_} {setting:18s} forward {r['forward_ms']:6.1f} ms  train step "
                  f"{r['train_step_ms']:7.1f} ms  peak RSS {r['peak_rss_mb']:6.0f} MB", flush=True)
    summary = {}
    for setting in SETTINGS:
        mine = [r for r in runs if r["setting"] == setting]
        summary[setting] = {key: statistics.median(r[key] for r in mine)
                            for key in ("forward_ms", "train_step_ms", "peak_rss_mb")}
    base, tuned = summary[SETTINGS[0]], summary[SETTINGS[1]]
    print(f"median of {args.rounds} rounds, {args.threads} threads: forward {base['forward_ms']:.1f} -> "
          f"{tuned['forward_ms']:.1f} ms, train step {base['train_step_ms']:.1f} -> {tuned['train_step_ms']:.1f} ms, "
          f"peak RSS {base['peak_rss_mb']:.0f} -> {tuned['peak_rss_mb']:.0f} MB")
    if args.out:
        from chadet_core.atomic import atomic_write
        from chadet_core.benchmark import describe_machine

        text = json.dumps({"threads": args.threads, "rounds": args.rounds, "machine": describe_machine(),
                           "summary": summary, "runs": runs}, indent=2)
        atomic_write(args.out, lambda tmp: Path(tmp).write_text(text), overwrite=True)


if __name__ == "__main__":
    main()
