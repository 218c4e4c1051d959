"""Frames for training and evaluation by dataset name: the real readers or the synthetic world."""
from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from chadet_core.data.frame import Frame
from chadet_core.data.open import open_reader, sequences_of
from chadet_core.errors import DataError, UserInputError

SYNTHETIC = ("synthetic-street", "synthetic-room")
#: What the evaluation and the app see of the synthetic street: KITTI's bottom-centre crop.
STREET_EVAL_SIZE = (352, 1216)


class ConcatFrames(Sequence):
    """Several readers (or frame lists) indexed as one sequence, without loading anything."""

    def __init__(self, parts: Sequence[Sequence[Frame]]) -> None:
        self.parts = [p for p in parts if len(p)]
        self._starts, total = [], 0
        for part in self.parts:
            self._starts.append(total)
            total += len(part)
        self._total = total

    def __len__(self) -> int:
        return self._total

    def __getitem__(self, index: int) -> Frame:
        if not -self._total <= index < self._total:
            raise IndexError(index)
        index %= self._total
        for start, part in zip(reversed(self._starts), reversed(self.parts)):
            if index >= start:
                return part[index - start]
        raise IndexError(index)


def synthetic_frames(dataset: str, seeds: Sequence[int], frames_per_seed: int, with_neighbours: bool,
                     crop_for_eval: bool = False) -> list[Frame]:
    """Render `frames_per_seed` frames of each seed's world (street: 1242x375, room: 640x480).

    With `crop_for_eval` the street frames get KITTI's bottom-centre 1216x352 crop.
    """
    from chadet_core.data.synthetic import SyntheticWorld

    if dataset not in SYNTHETIC:
        raise UserInputError(f"unknown synthetic dataset {dataset!r}: expected one of {', '.join(SYNTHETIC)}")
    kind = dataset.split("-", 1)[1]
    frames: list[Frame] = []
    for seed in seeds:
        frames += SyntheticWorld(kind, seed).render_sequence(frames_per_seed, with_neighbours=with_neighbours)
    if crop_for_eval and kind == "street":
        frames = [f.crop_bottom_center(*STREET_EVAL_SIZE) for f in frames]
    return frames


def dataset_frames(dataset: str, root: str | Path | None, sequences: Sequence[str | None], with_neighbours: bool,
                   frame_range: str | None = None) -> ConcatFrames:
    """Frames of the given sequences of a real dataset (one reader per sequence); no sequence:
    all of them (`open.sequences_of`: every KITTI drive)."""

    if root is None:
        raise DataError(f"{dataset}: a dataset root is needed (--root)")
    readers = []
    for sequence in sequences or sequences_of(dataset, root):
        reader = open_reader(dataset, root, sequence, with_neighbours=with_neighbours)
        readers.append(reader.select(frame_range) if frame_range else reader)
    return ConcatFrames(readers)
