"""The two review tabs as a reviewer sees them: a short KITTI-layout drive of a held-out street
world through `chadet-viz kitti` (default options, shipped weights), then the real viewer,
headless, screenshots the "boundaries" and the "refinement" tab at the run's worst frame.

    .venv/bin/python benchmarks/review_view.py [--frames 8] [--out benchmarks/results/review]

Writes `<out>_boundaries.png`, `<out>_refinement.png` and `<out>.md` (the run's summary, as the
recording holds it, with the frame shown). Each tab is opened by loading the recording with a
blueprint file (.rbl) whose active tab it is. Needs a Vulkan driver (Debian's
`mesa-vulkan-drivers` and `libvulkan1`; `make test-slow` installs them).
"""
from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from map_view import _free_port

HERE = Path(__file__).parent
SEED = 1_000_004      # a held-out street world
DRIVE = "0002"
TABS = ("boundaries", "refinement")
CROP = (352, 1216)    # `chadet-viz kitti`'s default crop


def review_drive(n_frames: int) -> Path:
    from chadet_core.data.kitti import write_kitti_drive
    from chadet_core.data.synthetic import SyntheticWorld

    root = HERE / ".cache" / f"review_{n_frames}"
    if not (root / "data_depth_velodyne").is_dir():
        frames = SyntheticWorld("street", SEED).render_sequence(n_frames + 2)
        write_kitti_drive(root, frames, drive=DRIVE, first_depth_id=1, overwrite=True)
    return root


def tab_blueprint(tab: str, path: Path) -> None:
    """The layout `chadet-viz kitti` saves with its recording (KITTI's default crop), with `tab`
    active, as a blueprint file for the viewer."""
    from chadet_core.inference.predictor import load_depth_model
    from chadet_viz.blueprint import build_blueprint
    from chadet_viz.logger import DisplayRanges
    from chadet_viz.pipeline import PipelineOptions, make_layout

    model, _ = load_depth_model(None, "street")
    layout = make_layout(model, PipelineOptions(), "street", ground_truth=True, compare=False, posed=True)
    build_blueprint(layout, CROP, DisplayRanges.for_domain("street").depth, active_tab=tab).save("chadet_viz", path)


def _chunks(recording: Path, entity: str):
    from rerun.chunk import RrdReader

    return [chunk.to_record_batch() for chunk in RrdReader(recording).stream().to_chunks() if chunk.entity_path == entity]


def worst_frame(recording: Path) -> int:
    for batch in _chunks(recording, "/review/worst_frames"):
        for frame, text in zip(batch.column("frame").to_pylist(), batch.column("TextLog:text").to_pylist()):
            if text[0].startswith("worst frame #1 "):
                return frame
    raise SystemExit(f"{recording}: no worst frame marked")


def screenshot(recording: Path, blueprint: Path, frame: int, path: Path) -> None:
    """The whole viewer window at `frame`, with `blueprint`'s layout."""
    from rerun.experimental import ViewerClient

    port = _free_port()
    viewer = subprocess.Popen([str(Path(sys.executable).with_name("rerun")), "--headless", "--bind", "127.0.0.1",
                               "--port", str(port), str(recording), str(blueprint)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while True:
            try:
                client = ViewerClient.connect(f"rerun+http://127.0.0.1:{port}/proxy")
                client.set_time("frame", sequence=frame, play_state="paused")
                time.sleep(5.0)       # the viewer streams chunks in and redraws
                client.save_screenshot(str(path))
                break
            except Exception as exc:  # "not ready" while the viewer starts and loads
                if time.monotonic() > deadline or viewer.poll() is not None:
                    raise SystemExit(f"no screenshot: {exc}")
                time.sleep(1.0)
    finally:
        os.killpg(viewer.pid, signal.SIGTERM)
        viewer.wait(timeout=10)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=8)
    parser.add_argument("--out", type=Path, default=HERE / "results" / "review")
    args = parser.parse_args()
    root = review_drive(args.frames)
    app = Path(sys.executable).with_name("chadet-viz")
    with tempfile.TemporaryDirectory(prefix="chadet-review-") as tmp:
        recording = Path(tmp) / "review.rrd"
        command = [str(app), "kitti", "--seq", DRIVE, "--root", str(root), "--save", str(recording)]
        print("running:", " ".join(command), flush=True)
        subprocess.run(command, check=True)
        frame = worst_frame(recording)
        args.out.parent.mkdir(parents=True, exist_ok=True)
        for tab in TABS:
            blueprint = Path(tmp) / f"{tab}.rbl"
            tab_blueprint(tab, blueprint)
            shot = args.out.with_name(f"{args.out.name}_{tab}.png")
            screenshot(recording, blueprint, frame, shot)
            print(f"{tab} at frame {frame}: {shot}", flush=True)
        (summary,) = _chunks(recording, "/summary")
        summary = summary.column("TextDocument:text").to_pylist()[-1][0]
        args.out.with_suffix(".md").write_text(f"Frame shown: {frame} (the worst by boundary RMSE).\n\n{summary}\n")


if __name__ == "__main__":
    main()
