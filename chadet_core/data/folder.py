"""The user's own data: one folder per sequence, files matched by stem.

    <root>/image/<stem>.png|jpg|jpeg          RGB
    <root>/sparse_depth/<stem>.png|npy        uint16 PNG (metres x 256) or float .npy (metres), 0 = none
    <root>/ground_truth/<stem>.png|npy        optional, same formats; frames without one get None
    <root>/K.txt                              3x3 (or 9 numbers), for every frame ...
    <root>/intrinsics/<stem>.txt              ... unless the frame has its own
    <root>/poses.txt                          optional: a camera-to-world 3x4 matrix per image,
                                              12 numbers a row (KITTI odometry's format), in
                                              stem order

Frames are ordered by stem as time (numbers numerically, e.g. `frame2` before `frame10`), which
is also the order t-1 / t+1 neighbours follow. Where every stem ends in a number, a step to the
next frame of more than twice the median step is a gap: the frames on either side are not each
other's neighbours. A frame and its neighbours must have one size.
"""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from chadet_core.data.base import Reader, check_same_size, files_with_suffix, read_intrinsics, require_dir, rgb_only
from chadet_core.data.depth_io import read_depth, read_rgb
from chadet_core.data.frame import Frame, FrameId
from chadet_core.errors import DataError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
DEPTH_SUFFIXES = (".png", ".npy")


def _by_stem(files: list[Path]) -> dict[str, Path]:
    by_stem: dict[str, Path] = {}
    for path in files:
        if path.stem in by_stem:
            raise DataError(
                f"{path}: two files for frame {path.stem!r} ({by_stem[path.stem].name}, {path.name}); keep one"
            )
        by_stem[path.stem] = path
    return by_stem


def _list_names(names: list[str]) -> str:
    return ", ".join(names[:5]) + (f" and {len(names) - 5} more" if len(names) > 5 else "")


class FolderReader(Reader):
    """Frames of a folder in the layout above.

    Args:
        root: the folder holding `image/` and `sparse_depth/`.
        with_neighbours: attach the previous / next image (in stem order) to each frame.

    Frames: rgb (H, W, 3) uint8, sparse_depth and gt_depth (H, W) float32 metres, pose None.
    """

    dataset = "folder"
    temporal = True

    def __init__(self, root: str | Path, *, with_neighbours: bool = False) -> None:
        self.root = require_dir(Path(root), "dataset")
        self._images = _by_stem(files_with_suffix(self.root / "image", IMAGE_SUFFIXES, "image"))
        self._sparse = _by_stem(files_with_suffix(self.root / "sparse_depth", DEPTH_SUFFIXES, "sparse depth"))
        without = [stem for stem in self._images if stem not in self._sparse]
        if without:
            raise DataError(
                f"{self.root / 'sparse_depth'}: no sparse depth (.png or .npy) for images {_list_names(without)}"
            )
        gt_dir = self.root / "ground_truth"
        self._gt = _by_stem(files_with_suffix(gt_dir, DEPTH_SUFFIXES, "ground truth")) if gt_dir.is_dir() else {}
        self._K = {stem: self._intrinsics(stem) for stem in self._images}
        stems = list(self._images)
        self._poses = self._read_poses(stems)
        self._gaps = _gaps(stems)
        super().__init__(self.root.name, [FrameId(self.dataset, self.root.name, s) for s in stems],
                         with_neighbours=with_neighbours)

    def _intrinsics(self, stem: str) -> np.ndarray:
        own, shared = self.root / "intrinsics" / f"{stem}.txt", self.root / "K.txt"
        if own.is_file():
            return read_intrinsics(own)
        if shared.is_file():
            return read_intrinsics(shared)
        raise DataError(f"{self.root}: no intrinsics for frame {stem!r} (expected {shared} or {own})")

    def _read_poses(self, stems: list[str]) -> dict[str, np.ndarray]:
        path = self.root / "poses.txt"
        if not path.is_file():
            return {}
        try:
            rows = np.loadtxt(path, ndmin=2)
        except ValueError as exc:
            raise DataError(f"{path}: poses must be rows of 12 numbers ({exc})") from exc
        if rows.shape != (len(stems), 12) or not np.isfinite(rows).all():
            raise DataError(f"{path}: expected {len(stems)} rows (one per image, in stem order) of 12 finite numbers "
                            f"(a camera-to-world 3x4 matrix), found {rows.shape[0]} rows of {rows.shape[1]}")
        poses = np.tile(np.eye(4), (len(stems), 1, 1))
        poses[:, :3, :] = rows.reshape(-1, 3, 4)
        return dict(zip(stems, poses))

    def _has_neighbour(self, position: int, offset: int) -> bool:
        other = position + offset
        return super()._has_neighbour(position, offset) and min(position, other) not in self._gaps

    def _load(self, position: int) -> Frame:
        frame_id = self._ids[position]
        rgb_path, sparse_path = self._images[frame_id.frame], self._sparse[frame_id.frame]
        rgb, sparse = read_rgb(rgb_path), read_depth(sparse_path)
        check_same_size(rgb, rgb_path, sparse, sparse_path)
        gt = None
        if frame_id.frame in self._gt:
            gt_path = self._gt[frame_id.frame]
            gt = read_depth(gt_path)
            check_same_size(rgb, rgb_path, gt, gt_path)
        return Frame(rgb=rgb, sparse_depth=sparse, K=self._K[frame_id.frame], id=frame_id, gt_depth=gt,
                     pose=self._poses.get(frame_id.frame))

    def _load_neighbour(self, position: int, offset: int) -> Frame:
        frame_id = self._ids[position + offset]
        return rgb_only(read_rgb(self._images[frame_id.frame]), self._K[frame_id.frame], frame_id,
                        self._poses.get(frame_id.frame))


def _gaps(stems: list[str]) -> set[int]:
    """Positions i after which the sequence has a gap (see the module docstring)."""
    numbers = [re.search(r"(\d+)$", stem) for stem in stems]
    if len(stems) < 3 or not all(numbers):
        return set()
    steps = np.diff([int(m.group(1)) for m in numbers])
    return {int(i) for i in np.flatnonzero(steps > 2 * np.median(steps))}
