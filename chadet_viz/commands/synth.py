"""`chadet-viz synth`: write a synthetic world to disk in the KITTI (street) or VOID (room) layout."""
from __future__ import annotations

from enum import Enum
from pathlib import Path
from typing import Optional

import typer
from rich.console import Console
from rich.progress import track

from chadet_core.errors import UserInputError
from chadet_viz.commands.common import parse_hw
from chadet_viz.errors import user_errors

#: KITTI writes depth for ids 5 .. n-6 only (like the real release), so a drive needs 11 frames.
KITTI_FIRST_DEPTH_ID = 5
KITTI_DRIVE = "0005"


class World(str, Enum):
    street = "street"
    room = "room"


def _check_out_dir(out: Path, overwrite: bool) -> None:
    if out.exists() and not out.is_dir():
        raise UserInputError(f"{out}: exists and is not a folder")
    if out.is_dir() and any(out.iterdir()) and not overwrite:
        raise UserInputError(f"{out}: folder is not empty; choose a new folder or pass --overwrite "
                         "(which replaces only the drive / sequence this command writes)")


@user_errors
def synth(
    world: World = typer.Option(..., "--world", help="street (KITTI layout: 64-beam LiDAR) or room "
                                                    "(VOID layout: visual-odometry points)."),
    frames: int = typer.Option(..., "--frames", min=1, help="Frames to render (street: at least 11, since "
                                                           "KITTI has depth for ids 5..n-6 only)."),
    out: Path = typer.Option(..., "--out", help="Output folder (new or empty unless --overwrite)."),
    seed: int = typer.Option(0, "--seed", min=0, help="World seed; seeds >= 1000000 are the held-out test split "
                                                      "(written as KITTI 'val' / VOID 'test')."),
    size: Optional[str] = typer.Option(None, "--size", help="Render size HEIGHTxWIDTH (default native: "
                                                            "375x1242 street, 480x640 room)."),
    noise: float = typer.Option(0.0, "--noise", min=0.0, help="Std of Gaussian noise on the sparse depth, metres."),
    points: int = typer.Option(1500, "--points", min=1, help="Room: visual-odometry points per frame "
                                                            "(VOID's densities are 150, 500, 1500)."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Write into a non-empty folder, replacing "
                                                             "a drive / sequence of the same name."),
) -> None:
    """Render a synthetic world and write it where the real readers load it unchanged."""
    from chadet_core.data.synthetic import SyntheticWorld

    if world is World.street and frames < 2 * KITTI_FIRST_DEPTH_ID + 1:
        raise UserInputError(f"--frames {frames}: a KITTI drive needs at least {2 * KITTI_FIRST_DEPTH_ID + 1} "
                         f"(depth is written for ids {KITTI_FIRST_DEPTH_ID}..n-{KITTI_FIRST_DEPTH_ID + 1})")
    height, width = parse_hw(size, "--size") if size else (None, None)
    _check_out_dir(out, overwrite)
    sim = SyntheticWorld(world.value, seed, height=height, width=width, lidar_noise=noise, vo_points=points)
    rendered = list(track(sim.frames(frames), total=frames, description=f"Rendering {sim.dataset} seed {seed}"))

    console = Console()
    with console.status(f"Writing {frames} frames to {out}"):
        if world is World.street:
            from chadet_core.data.kitti import write_kitti_drive

            split = "val" if sim.split == "test" else "train"
            written = write_kitti_drive(out, rendered, drive=KITTI_DRIVE, split=split,
                                        first_depth_id=KITTI_FIRST_DEPTH_ID, overwrite=overwrite)
            hint = f"chadet-viz kitti --root {out} --seq {KITTI_DRIVE}"
        else:
            from chadet_core.data.void import write_void_sequence

            written = write_void_sequence(out, f"seed{seed}", rendered, density=points, split=sim.split,
                                          overwrite=overwrite)
            hint = f"chadet-viz void --root {out} --density {points} --seq seed{seed}"
    console.print(f"Wrote {frames} frames of {sim!r} to {written}\nView them with: {hint}")
