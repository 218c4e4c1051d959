"""Embedded synthetic worlds: what the project trains, tests and demos on without real data.

    world = SyntheticWorld("street", seed=0, height=176, width=608)
    frames = world.render_sequence(8, with_neighbours=True)

Seeds in `HELD_OUT_SEEDS` (>= 1_000_000) are the test split: never train on them.
"""
from chadet_core.data.synthetic.world import (HELD_OUT_SEEDS, MAX_DEPTH, MAX_FRAMES, NATIVE_CAMERAS, TRAIN_SEEDS,
                                              Camera, Split, SyntheticWorld, WorldKind, camera_for_size,
                                              is_held_out, split_of)

__all__ = [
    "HELD_OUT_SEEDS",
    "MAX_DEPTH",
    "MAX_FRAMES",
    "NATIVE_CAMERAS",
    "TRAIN_SEEDS",
    "Camera",
    "Split",
    "SyntheticWorld",
    "WorldKind",
    "camera_for_size",
    "is_held_out",
    "split_of",
]
