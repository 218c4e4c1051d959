"""The 3D view of a KITTI drive as a reviewer sees it: a 100-frame drive with OXTS poses through
`chadet-viz kitti` (the map on), then the real viewer, headless, screenshots the 3D view at the
last frame.

    .venv/bin/python benchmarks/map_view.py [--frames 100] [--out benchmarks/results/map_view.png]

Writes a KITTI-layout drive of a held-out synthetic street world into benchmarks/.cache/ (its
OXTS packets come from the world's camera poses), records it into a temporary folder, opens the
recording in `rerun --headless` and saves the screenshot of the 3D view at the last frame, and a
second one at the first frame (`*_first.png`) for comparison. Needs a Vulkan driver (Debian's
`mesa-vulkan-drivers` and `libvulkan1`; `make test-slow` installs them).
"""
from __future__ import annotations

import argparse
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).parent
SEED = 1_000_006      # a held-out street world
DRIVE = "0005"


def map_drive(n_frames: int) -> Path:
    from chadet_core.data.kitti import write_kitti_drive
    from chadet_core.data.synthetic import SyntheticWorld

    root = HERE / ".cache" / f"map_{n_frames}"
    if not (root / "2011_09_26" / f"2011_09_26_drive_{DRIVE}_sync" / "oxts").is_dir():
        # KITTI keeps no depth for the first and last frame ids (first_depth_id = 1).
        frames = SyntheticWorld("street", SEED).render_sequence(n_frames + 2)
        write_kitti_drive(root, frames, drive=DRIVE, first_depth_id=1, overwrite=True)
    return root


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def view_id(recording: Path, name: str) -> str:
    from rerun.chunk import RrdReader

    reader = RrdReader(recording)
    for chunk in reader.stream(store=reader.blueprints()[0]).to_chunks():
        batch = chunk.to_record_batch()
        if "ViewBlueprint:display_name" in batch.schema.names:
            if [name] in batch.column("ViewBlueprint:display_name").to_pylist():
                return chunk.entity_path.rsplit("/", 1)[-1]
    raise SystemExit(f"{recording}: no view named {name!r}")


def screenshot(recording: Path, frames: dict[int, Path], view: str) -> None:
    """Screenshot `view` at each frame; waits until the viewer has loaded the recording."""
    from rerun.experimental import ViewerClient

    port = _free_port()
    viewer = subprocess.Popen([str(Path(sys.executable).with_name("rerun")), "--headless", "--bind", "127.0.0.1",
                               "--port", str(port), str(recording)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while True:
            try:
                client = ViewerClient.connect(f"rerun+http://127.0.0.1:{port}/proxy")
                break
            except ConnectionError:
                if time.monotonic() > deadline or viewer.poll() is not None:
                    raise SystemExit("the viewer never answered")
                time.sleep(1.0)
        for frame, path in frames.items():
            while True:
                try:
                    client.set_time("frame", sequence=frame, play_state="paused")
                    time.sleep(3.0)       # the viewer streams chunks in and redraws
                    client.save_screenshot(str(path), view_id=view)
                    break
                except Exception as exc:  # "not ready" while the recording loads
                    if time.monotonic() > deadline:
                        raise SystemExit(f"no screenshot of frame {frame}: {exc}")
                    time.sleep(1.0)
            print(f"frame {frame}: {path}")
    finally:
        import os
        import signal

        os.killpg(viewer.pid, signal.SIGTERM)
        viewer.wait(timeout=10)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=100)
    parser.add_argument("--out", type=Path, default=HERE / "results" / "map_view.png")
    args = parser.parse_args()
    if args.frames < 2:
        parser.error("--frames must be >= 2")
    root = map_drive(args.frames)
    app = Path(sys.executable).with_name("chadet-viz")
    with tempfile.TemporaryDirectory(prefix="chadet-map-") as tmp:
        recording = Path(tmp) / "map.rrd"
        command = [str(app), "kitti", "--seq", DRIVE, "--root", str(root), "--save", str(recording), "--map",
                   "--stages", "none", "--rrd-footer"]
        print("running:", " ".join(command), flush=True)
        tick = time.perf_counter()
        subprocess.run(command, check=True)
        print(f"recorded {args.frames} frames in {time.perf_counter() - tick:.0f} s", flush=True)
        args.out.parent.mkdir(parents=True, exist_ok=True)
        first = args.out.with_name(args.out.stem + "_first" + args.out.suffix)
        screenshot(recording, {0: first, args.frames - 1: args.out}, view_id(recording, "3D"))


if __name__ == "__main__":
    main()
