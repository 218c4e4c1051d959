"""Pool `prior_gain.py` runs over seeds: per network, the mean and spread of its held-out RMSE, MAE
and gain over the prior, and whether two networks' gains differ by more than their seeds do.

    for seed in 0 1 2 3; do
        python benchmarks/prior_gain.py --world street --networks chadet,unet --worlds 192 \
            --frames-per-world 2 --held-out-worlds 4 --steps 1500 --recalibrate-batchnorm \
            --seed $seed --out runs/street_s$seed.json
    done
    python benchmarks/seed_summary.py runs/street_s*.json --against unet [--out F.json]

One run of a network can be noisier than the gap between two networks (on the street, two seeds
of one network have differed by 40-90 mm of RMSE; docs/experiments.md). This is the check that a
gain, or a gap, outlasts the seeds' spread.

Scores are each network's PreciseBN-recalibrated ones where the runs have them
(`--recalibrate-batchnorm`), as trained otherwise, or as trained with `--as-trained`. Runs are
pooled only if they share the protocol (world, size, steps, batch, learning rate, schedule, frame
counts) and score the same prior, i.e. were evaluated on the same held-out frames; a network's
seed may appear once. Beside each network's mean gain, `--against` prints the difference to
another network's, its standard error and an exact two-sided permutation p-value: the share of
all ways to split the pooled seeds into two groups of the same sizes whose mean gains differ at
least as much (no normal distribution assumed; with four seeds each there are 70 such splits, so
the smallest p-value possible is 2/70).
"""
from __future__ import annotations

import argparse
import itertools
import json
import math
import statistics
import sys
from dataclasses import dataclass
from pathlib import Path

from chadet_core.atomic import atomic_write

#: What must agree between runs for their scores to be pooled.
PROTOCOL_KEYS = ("world", "size", "steps", "batch", "lr", "schedule", "worlds", "frames_per_world", "held_out_worlds")


class SummaryError(ValueError):
    """A run file that cannot be pooled with the others (the message names it)."""


@dataclass(frozen=True)
class Run:
    """One network's scores in one `prior_gain.py` run (mm; gains in percent over the prior)."""

    network: str
    seed: int
    rmse: float
    mae: float
    gain_rmse: float
    gain_mae: float
    scores: str          # "recalibrated" or "as trained"
    path: Path


def read_runs(paths: list[Path], as_trained: bool = False) -> tuple[dict, dict, list[Run]]:
    """(protocol, prior scores, runs) from `prior_gain.py --out` files; raises `SummaryError`."""
    protocol, prior, runs = None, None, []
    for path in paths:
        try:
            data = json.loads(path.read_text())
            these = {key: data[key] for key in PROTOCOL_KEYS}
            results, seed = data["results"], int(data["seed"])
            scores = {"RMSE": results["prior"]["RMSE"], "MAE": results["prior"]["MAE"]}
        except (OSError, ValueError, KeyError, TypeError) as error:
            raise SummaryError(f"{path}: not a `prior_gain.py --out` file ({type(error).__name__}: {error})") from None
        if protocol is None:
            protocol, prior, first = these, scores, path
        elif these != protocol:
            differ = ", ".join(f"{k} {these[k]!r} against {protocol[k]!r}"
                               for k in PROTOCOL_KEYS if these[k] != protocol[k])
            raise SummaryError(f"{path}: another protocol than {first} ({differ})")
        elif not all(math.isclose(scores[k], prior[k], rel_tol=1e-6) for k in scores):
            raise SummaryError(f"{path}: its prior scores RMSE {scores['RMSE']:.1f} mm, {first}'s "
                               f"{prior['RMSE']:.1f}: not the same held-out frames")
        for network, result in results.items():
            if network == "prior":
                continue
            chosen = result if as_trained or "recalibrated" not in result else result["recalibrated"]
            runs.append(Run(network, seed, chosen["RMSE"], chosen["MAE"], chosen["gain_rmse_percent"],
                            chosen["gain_mae_percent"], "as trained" if chosen is result else "recalibrated", path))
    if protocol is None:
        raise SummaryError("no run files given")
    seen: dict[tuple[str, int], Path] = {}
    for run in runs:
        if (run.network, run.seed) in seen:
            raise SummaryError(f"{run.path}: {run.network} seed {run.seed} is already in {seen[run.network, run.seed]}")
        seen[run.network, run.seed] = run.path
    for network in {run.network for run in runs}:
        if len({run.scores for run in runs if run.network == network}) > 1:
            raise SummaryError(f"{network}: some runs have recalibrated scores and some do not; "
                               "pass --as-trained to pool the scores as trained")
    return protocol, prior, runs


def permutation_p_value(a: list[float], b: list[float]) -> float:
    """Exact two-sided permutation test of mean(a) - mean(b): the share of the splits of a + b into
    groups of len(a) and len(b) whose means differ at least as much as the observed ones."""
    pooled, k = a + b, len(a)
    observed = abs(statistics.fmean(a) - statistics.fmean(b))
    total = sum(pooled)
    extreme = splits = 0
    for chosen in itertools.combinations(range(len(pooled)), k):
        first = sum(pooled[i] for i in chosen)
        splits += 1
        # A tolerance, so that the observed split itself always counts despite float rounding.
        extreme += abs(first / k - (total - first) / len(b)) >= observed - 1e-9
    return extreme / splits


def spread(values: list[float]) -> float:
    """Sample standard deviation; 0 for a single value."""
    return statistics.stdev(values) if len(values) > 1 else 0.0


def summarise(runs: list[Run], against: str | None) -> dict[str, dict]:
    """Per network: seeds, means and standard deviations; with `against`, the gain differences."""
    summary = {}
    for network in sorted({run.network for run in runs}):
        mine = sorted((run for run in runs if run.network == network), key=lambda run: run.seed)
        entry = {"seeds": [run.seed for run in mine], "scores": mine[0].scores,
                 "RMSE": [run.rmse for run in mine], "MAE": [run.mae for run in mine]}
        for name, values in (("RMSE", entry["RMSE"]), ("MAE", entry["MAE"]),
                             ("gain_rmse_percent", [run.gain_rmse for run in mine]),
                             ("gain_mae_percent", [run.gain_mae for run in mine])):
            entry[f"{name}_mean"], entry[f"{name}_sd"] = statistics.fmean(values), spread(values)
        summary[network] = entry
    if against is None:
        return summary
    if against not in summary:
        raise SummaryError(f"--against {against}: no run of it among the files (networks: {', '.join(summary)})")
    reference = [run for run in runs if run.network == against]
    for network, entry in summary.items():
        if network == against:
            continue
        mine = [run for run in runs if run.network == network]
        for metric, gain in (("rmse", lambda run: run.gain_rmse), ("mae", lambda run: run.gain_mae)):
            a, b = [gain(run) for run in mine], [gain(run) for run in reference]
            error = math.sqrt(spread(a) ** 2 / len(a) + spread(b) ** 2 / len(b))
            entry[f"against_{against}_{metric}"] = {
                "gain_difference_points": statistics.fmean(a) - statistics.fmean(b), "standard_error": error,
                "permutation_p": permutation_p_value(a, b)}
    return summary


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", type=Path, nargs="+", help="`prior_gain.py --out` files, one or more seeds each")
    parser.add_argument("--against", help="compare every other network's gains with this one's (e.g. unet)")
    parser.add_argument("--as-trained", action="store_true", help="pool the scores as trained, not recalibrated")
    parser.add_argument("--out", type=Path, help="also write the summary as JSON (replaced atomically; never one of "
                        "the run files)")
    args = parser.parse_args()
    if args.out and args.out.resolve() in {path.resolve() for path in args.runs}:
        sys.exit(f"seed_summary: --out {args.out} is one of the run files; it would be lost")
    try:
        protocol, prior, runs = read_runs(args.runs, args.as_trained)
        summary = summarise(runs, args.against)
    except SummaryError as error:
        sys.exit(f"seed_summary: {error}")
    print(f"{protocol['world']} {protocol['size']}, {protocol['worlds']} worlds x {protocol['frames_per_world']} "
          f"frames, {protocol['held_out_worlds'] * 6} held out, {protocol['steps']} steps of {protocol['batch']}, "
          f"Adam {protocol['lr']} ({protocol['schedule']}); "
          f"prior RMSE {prior['RMSE']:.1f} mm, MAE {prior['MAE']:.1f} mm")
    for network, s in summary.items():
        seeds = ", ".join(f"{seed}: {rmse:.1f}" for seed, rmse in zip(s["seeds"], s["RMSE"]))
        print(f"{network:12s} {len(s['seeds'])} seeds ({s['scores']}), "
              f"RMSE {s['RMSE_mean']:7.1f} +- {s['RMSE_sd']:5.1f} mm, "
              f"MAE {s['MAE_mean']:6.1f} +- {s['MAE_sd']:4.1f} mm, "
              f"gain RMSE {s['gain_rmse_percent_mean']:+.1f} +- {s['gain_rmse_percent_sd']:.1f} %, "
              f"MAE {s['gain_mae_percent_mean']:+.1f} +- {s['gain_mae_percent_sd']:.1f} %  (RMSE by seed: {seeds})")
        for metric in ("rmse", "mae"):
            versus = s.get(f"against_{args.against}_{metric}")
            if versus:
                print(f"{'':12s} {metric.upper()} gain minus {args.against}'s: "
                      f"{versus['gain_difference_points']:+.2f} points "
                      f"(standard error {versus['standard_error']:.2f}), permutation p = {versus['permutation_p']:.3f}")
    if args.out:
        text = json.dumps({"protocol": protocol, "prior": prior, "files": [str(path) for path in args.runs],
                           "networks": summary}, indent=2)
        atomic_write(args.out, lambda tmp: Path(tmp).write_text(text), overwrite=True)


if __name__ == "__main__":
    main()
