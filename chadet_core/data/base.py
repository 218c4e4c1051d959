"""What every dataset reader offers: indexed frames, their names, a frame range, optional neighbours.

A reader lists its frames (cheap file-system work) when it is built, so a wrong path or a missing
file fails at once with a `DataError`, and decodes pixels only in `reader[i]`.
"""
from __future__ import annotations

import copy
import os
import re
from abc import ABC, abstractmethod
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

import numpy as np

from chadet_core.data.depth_io import read_matrix_txt
from chadet_core.data.frame import Frame, FrameId
from chadet_core.errors import DataError


class Reader(ABC):
    """Frames of one sequence (or one split) of a dataset, in temporal order where there is one.

    Subclasses set their own state, then call `Reader.__init__` with the frame ids in order, and
    implement `_load(position)`. Readers whose frames form a video (`temporal = True`) also
    implement `_load_neighbour`, and override `_has_neighbour` when "the next entry of the same
    sequence" is not the frame at t+1.

    With `with_neighbours=True` every frame carries `neighbours = [frame t-1, frame t+1]` (what
    the photometric loss needs) and frames lacking either neighbour are left out, so batches
    always hold two. Neighbours carry RGB, K and pose only: sparse depth is zeros, no ground truth.
    """

    dataset: str = ""
    temporal: bool = False

    def __init__(self, sequence: str, frame_ids: Sequence[FrameId], *, with_neighbours: bool = False) -> None:
        self.sequence = sequence
        self.with_neighbours = with_neighbours
        self._ids = list(frame_ids)
        positions = range(len(self._ids))
        if with_neighbours:
            if not self.temporal:
                raise DataError(f"{self.name}: frames have no temporal neighbours (with_neighbours is not supported)")
            positions = [p for p in positions if self._has_neighbour(p, -1) and self._has_neighbour(p, +1)]
            if not positions:
                raise DataError(f"{self.name}: no frame has both a previous and a next frame")
        self._positions = list(positions)

    @property
    def name(self) -> str:
        """`<dataset>/<sequence>`, for messages."""
        return f"{self.dataset}/{self.sequence}"

    @property
    def frame_ids(self) -> list[FrameId]:
        return [self._ids[p] for p in self._positions]

    @property
    def frame_names(self) -> list[str]:
        """Unique names: the file stem, prefixed with `<sequence>/` when the reader spans several."""
        ids = self.frame_ids
        if len({i.sequence for i in self._ids}) > 1:
            return [f"{i.sequence}/{i.frame}" for i in ids]
        return [i.frame for i in ids]

    def __len__(self) -> int:
        return len(self._positions)

    def __getitem__(self, index: int) -> Frame:
        n = len(self)
        if not -n <= index < n:
            raise IndexError(f"{self.name}: frame {index} is outside 0..{n - 1}")
        position = self._positions[index]
        frame = self._load(position)
        if self.with_neighbours:
            frame.neighbours = [self._load_neighbour(position, -1), self._load_neighbour(position, +1)]
            for neighbour in frame.neighbours:
                if neighbour.size != frame.size:
                    # The photometric loss warps one image into the other: they must match.
                    raise DataError(f"{self.name}: frame {frame.id.frame} is {frame.size[0]}x{frame.size[1]} but its "
                                    f"neighbour {neighbour.id.frame} is {neighbour.size[0]}x{neighbour.size[1]}; "
                                    f"a sequence's frames must share one size")
        return frame

    def __iter__(self) -> Iterator[Frame]:
        for i in range(len(self)):
            yield self[i]

    def select(self, frames: str | slice) -> "Reader":
        """A view of frames `start:stop:step` (a slice or text like "10:50:2", "10:", "7").

        Unlike Python slicing, a range reaching outside the sequence is an error, not silently
        shortened: asking for frames that do not exist is almost always a wrong sequence.
        """
        window = parse_frame_range(frames) if isinstance(frames, str) else frames
        n = len(self)
        start = 0 if window.start is None else window.start
        stop = n if window.stop is None else window.stop
        step = 1 if window.step is None else window.step
        if step < 1:
            raise DataError(f"{self.name}: frame step must be >= 1, got {step}")
        if not 0 <= start < n:
            raise DataError(f"{self.name}: first frame {start} is outside the sequence (frames 0..{n - 1})")
        if not start < stop <= n:
            raise DataError(f"{self.name}: frame range {start}:{stop} is outside the sequence (frames 0..{n - 1})")
        view = copy.copy(self)
        view._positions = self._positions[start:stop:step]
        return view

    @abstractmethod
    def _load(self, position: int) -> Frame:
        """The frame `self._ids[position]`, without neighbours."""

    def _has_neighbour(self, position: int, offset: int) -> bool:
        """Whether frame t+offset exists; by default the adjacent entry of the same sequence."""
        other = position + offset
        return 0 <= other < len(self._ids) and self._ids[other].sequence == self._ids[position].sequence

    def _load_neighbour(self, position: int, offset: int) -> Frame:
        """Frame t+offset as an RGB-only `Frame` (see `rgb_only`); temporal readers implement it."""
        raise NotImplementedError(f"{type(self).__name__} sets temporal = True but cannot load neighbours")


def rgb_only(rgb: np.ndarray, K: np.ndarray, frame_id: FrameId, pose: np.ndarray | None = None) -> Frame:
    """A neighbour frame: image, intrinsics and pose; sparse depth all zeros, no ground truth."""
    return Frame(rgb=rgb, sparse_depth=np.zeros(rgb.shape[:2], np.float32), K=K, id=frame_id, pose=pose)


def parse_frame_range(text: str) -> slice:
    """`"start:stop:step"` (each part optional) or a single index `"7"` (= `7:8`) as a slice."""
    parts = text.strip().split(":")
    if len(parts) > 3 or not all(re.fullmatch(r"\d*", p.strip()) for p in parts):
        raise DataError(f"frame range {text!r}: expected start:stop:step with non-negative integers, e.g. 10:50:2")
    values = [int(p) if p.strip() else None for p in parts]
    if len(values) == 1:
        if values[0] is None:
            raise DataError("frame range is empty: expected start:stop:step, e.g. 10:50:2")
        return slice(values[0], values[0] + 1)
    return slice(*values)


def frame_sort_key(stem: str) -> tuple:
    """Order file stems as time: numerically when they are numbers (VOID timestamps like
    1552097915.23 vs .2299 would sort wrongly as text), else naturally ("f2" before "f10")."""
    try:
        return (0, float(stem), stem)
    except ValueError:
        return (1, tuple(int(t) if t.isdigit() else t for t in re.split(r"(\d+)", stem)), stem)


def require_dir(path: Path, what: str) -> Path:
    if not path.is_dir():
        raise DataError(f"{path}: {what} folder not found")
    return path


def files_with_suffix(folder: Path, suffixes: Sequence[str], what: str) -> list[Path]:
    """Files in `folder` (not recursive) whose suffix is one of `suffixes`, ordered as time."""
    require_dir(folder, what)
    files = [p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in suffixes and not p.name.startswith(".")]
    if not files:
        raise DataError(f"{folder}: no {what} files ({'/'.join(suffixes)}) found")
    return sorted(files, key=lambda p: frame_sort_key(p.stem))


def find_dirs(root: Path, match: Callable[[Path], bool], max_depth: int) -> list[Path]:
    """Folders under `root` (itself included) for which `match` holds, breadth first, at most
    `max_depth` levels down; matches are not searched inside, so big dataset folders stay cheap.

    Searching, rather than assuming a fixed depth, is what lets a dataset sit at the root, under
    `raw/`, under `kitti_raw_data/` or wherever the user unpacked it.
    """
    found: list[Path] = []
    queue: deque[tuple[Path, int]] = deque([(root, 0)])
    while queue:
        folder, depth = queue.popleft()
        if match(folder):
            found.append(folder)
            continue
        if depth == max_depth:
            continue
        try:
            entries = sorted(os.scandir(folder), key=lambda e: e.name)
        except OSError:
            continue
        for entry in entries:
            if not entry.name.startswith(".") and entry.is_dir():
                queue.append((Path(entry.path), depth + 1))
    return found


def check_same_size(rgb: np.ndarray, rgb_path: Path, depth: np.ndarray, depth_path: Path) -> None:
    if rgb.shape[:2] != depth.shape[:2]:
        raise DataError(
            f"{depth_path}: depth is {depth.shape[0]}x{depth.shape[1]} but its image {rgb_path} is "
            f"{rgb.shape[0]}x{rgb.shape[1]} (they must be the same size)"
        )


def read_intrinsics(path: Path, what: str = "intrinsics") -> np.ndarray:
    """(3, 3) pinhole K from text (3x3 or 9 numbers), checked to be [fx 0 cx; 0 fy cy; 0 0 1]."""
    K = read_matrix_txt(path, (3, 3), f"{what} (3x3 or 9 numbers)")
    if K[0, 0] <= 0 or K[1, 1] <= 0 or K[1, 0] != 0 or not np.allclose(K[2], [0, 0, 1]):
        raise DataError(f"{path}: {what} is not a pinhole K [fx 0 cx; 0 fy cy; 0 0 1]")
    return K
