"""The synthetic world as a `Reader`, so the demo runs through the same pipeline as real data."""
from __future__ import annotations

from chadet_core.data.base import Reader
from chadet_core.data.frame import Frame, FrameId
from chadet_core.data.synthetic import SyntheticWorld, WorldKind
from chadet_core.errors import UserInputError


class WorldReader(Reader):
    """`n_frames` frames of a synthetic world, rendered when read (nothing is stored)."""

    def __init__(self, kind: WorldKind, seed: int, n_frames: int, height: int | None = None, width: int | None = None) -> None:
        if n_frames < 1:
            raise UserInputError(f"n_frames must be >= 1, got {n_frames}")
        self.world = SyntheticWorld(kind, seed, height=height, width=width)
        self.dataset = self.world.dataset
        sequence = f"seed{seed}"
        super().__init__(sequence, [FrameId(self.dataset, sequence, f"{i:010d}") for i in range(n_frames)])

    def _load(self, position: int) -> Frame:
        return self.world.frame(position)
