"""Does a network carry over to other image sizes? Held-out synthetic worlds rendered whole at
several resolutions (the same scenes, a camera with fewer or more pixels: K scales with them),
each model evaluated at each size.

    python benchmarks/resolutions.py [--world street] [--ckpt W --ckpt pullpush ...]
        [--sizes 128x416,192x640,375x1242] [--seeds 2] [--frames 4]

Prints MAE / RMSE (mm) per model and size, and each model's RMSE relative to the first
baseline named (default: the shipped weights against pullpush).
"""
from __future__ import annotations

from chadet_core.evaluation.evaluate import evaluate
from chadet_core.inference.predictor import Predictor, load_depth_model, parameter_count
from chadet_viz.commands.common import parse_hw
from held_out import held_out_frames, held_out_parser, parse_held_out

SIZES = {"street": "128x416,192x640,375x1242", "room": "120x160,240x320,480x640"}


def main() -> None:
    parser = held_out_parser(__doc__, sorted(SIZES))
    parser.add_argument("--sizes", help="HEIGHTxWIDTH list, comma-separated (default: a third, half and full)")
    args = parse_held_out(parser)
    dataset = f"synthetic-{args.world}"
    sizes = [parse_hw(text, "--sizes") for text in (args.sizes or SIZES[args.world]).split(",")]
    models = [load_depth_model(spec, args.world, dataset) for spec in args.ckpt or [None, "pullpush"]]
    reference = next((name for _, name in models if "chadet" not in name), None)
    print(f"{dataset}: {args.seeds} held-out worlds x {args.frames} whole frames per size; MAE / RMSE mm")
    for h, w in sizes:
        frames = held_out_frames(args.world, args.seeds, args.frames, h, w)
        results = {name: evaluate(Predictor(model, name), frames, dataset, parameter_count(model)).metrics
                   for model, name in models}
        for name, metrics in results.items():
            versus = "" if reference is None or name == reference else \
                f"  ({100 * (metrics['RMSE'] / results[reference]['RMSE'] - 1):+.1f} % RMSE vs {reference})"
            print(f"{h:4d}x{w:<4d}  {name:36s} {metrics['MAE']:8.1f} / {metrics['RMSE']:8.1f}{versus}")


if __name__ == "__main__":
    main()
