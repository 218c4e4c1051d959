"""VOID (void_150 / void_500 / void_1500): reader and writer for the released layout.

    void_release/void_<N>/data/<sequence>/image/<timestamp>.png          RGB, 640x480 in the release
    void_release/void_<N>/data/<sequence>/sparse_depth/<timestamp>.png   uint16 metres x 256, ~N points
    void_release/void_<N>/data/<sequence>/validity_map/<timestamp>.png   non-zero where sparse depth is measured
    void_release/void_<N>/data/<sequence>/ground_truth/<timestamp>.png   uint16 metres x 256
    void_release/void_<N>/data/<sequence>/absolute_pose/<timestamp>.txt  camera-to-world, 3x4 or 4x4
    void_release/void_<N>/data/<sequence>/K.txt                          3x3
    void_release/void_<N>/{train,test}_{image,sparse_depth,validity_map,ground_truth,absolute_pose,intrinsics}.txt

The split lists hold one path per frame, relative to `void_release/`; the lists of one split are
parallel, so the reader takes frames from `<split>_image.txt` and finds the rest by the layout.

`absolute_pose` files are XIVO's camera-to-world transforms (a numpy text 3x4 [R | t]) in the
world of the sequence's start: the convention the VOID authors' own set-up code assumes when it
chains them into frame-to-frame motion for training (VOICED's `setup_dataset_void.py`, which
inverts the target frame's pose and composes it with the neighbour's). `Frame.pose` keeps them
as they are; the app and the trainer only use poses relative to another frame of the sequence,
as they do for KITTI's OXTS poses and the synthetic worlds'.
"""
from __future__ import annotations

import re
import shutil
from collections.abc import Sequence
from pathlib import Path, PurePosixPath

import numpy as np

from chadet_core.data.base import (
    Reader,
    check_same_size,
    files_with_suffix,
    find_dirs,
    read_intrinsics,
    require_dir,
    rgb_only,
)
from chadet_core.data.depth_io import read_depth_png, read_mask_png, read_rgb, write_depth_png, write_rgb, write_text
from chadet_core.data.frame import Frame, FrameId
from chadet_core.errors import DataError, UserInputError

SPLITS = ("train", "test")
_LIST_KINDS = ("image", "sparse_depth", "validity_map", "ground_truth", "absolute_pose", "intrinsics")
# Default timestamps for written sequences: the sensor's 30 Hz from an arbitrary March-2019 epoch,
# so names look like the release's (e.g. 1552097915.0333).
_FPS = 30.0
_FIRST_TIMESTAMP = 1552097915.0


def read_pose(path: str | Path) -> np.ndarray:
    """(4, 4) float64 camera-to-world from a text file of 12 (3x4) or 16 (4x4) numbers."""
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: camera pose not found")
    try:
        values = np.array(path.read_text().split(), dtype=np.float64)
    except (ValueError, UnicodeDecodeError) as exc:
        raise DataError(f"{path}: camera pose must contain only numbers (3x4 or 4x4)") from exc
    if values.size not in (12, 16) or not np.isfinite(values).all():
        raise DataError(f"{path}: camera pose must hold 12 (3x4) or 16 (4x4) finite numbers, found {values.size}")
    pose = np.eye(4)
    pose[:3] = values[:12].reshape(3, 4)
    if values.size == 16 and not np.allclose(values[12:], [0, 0, 0, 1]):
        raise DataError(f"{path}: last row of a 4x4 pose must be 0 0 0 1")
    rotation = pose[:3, :3]
    if not np.allclose(rotation.T @ rotation, np.eye(3), atol=1e-3):
        raise DataError(f"{path}: pose rotation is not orthonormal (expected a rigid camera-to-world transform)")
    return pose


def _format_matrix(matrix: np.ndarray) -> str:
    return "\n".join(" ".join(f"{v:.10e}" for v in row) for row in np.asarray(matrix, dtype=np.float64)) + "\n"


# --------------------------------------------------------------------------------------------
# Writer


def write_void_sequence(
    root: str | Path,
    name: str,
    frames: Sequence[Frame],
    density: int = 1500,
    split: str = "test",
    timestamps: Sequence[float] | None = None,
    overwrite: bool = False,
) -> Path:
    """Write frames as VOID sequence `name` under `root/void_release/void_<density>/`; returns
    the sequence folder. Read it back with `VoidReader(root, density, sequence=name)` or, through
    the split lists, `VoidReader(root, density, split=split)`.

    Timestamps default to 30 Hz. The validity map marks the non-zero sparse-depth pixels.
    `ground_truth/` and `absolute_pose/` (4x4) are written when the frames carry them (all or
    none must). The sequence's lines in every `{train,test}_*.txt` list are replaced, so writing
    a sequence again does not duplicate it; an existing sequence folder is an error unless
    `overwrite=True`, which deletes that folder first (stale frames would otherwise be read).
    """
    if not frames:
        raise UserInputError("no frames to write")
    if split not in SPLITS or density <= 0 or not re.fullmatch(r"[\w.-]+", name):
        raise UserInputError(
            f"need split in {SPLITS}, density > 0 and a plain folder name; got {split!r}, {density}, {name!r}"
        )
    size, K = frames[0].size, frames[0].K
    for frame in frames:
        if frame.size != size or not np.allclose(frame.K, K):
            raise UserInputError(f"{frame.id}: every frame of a sequence must share size {size} and K (one K.txt)")
    has_gt, has_pose = (frames[0].gt_depth is not None), (frames[0].pose is not None)
    if any((f.gt_depth is not None) != has_gt for f in frames):
        raise UserInputError("either every frame has ground truth or none has")
    if any((f.pose is not None) != has_pose for f in frames):
        raise UserInputError("either every frame has a pose or none has")
    if timestamps is None:
        timestamps = [_FIRST_TIMESTAMP + i / _FPS for i in range(len(frames))]
    if len(timestamps) != len(frames) or np.any(np.diff(timestamps) <= 0):
        raise UserInputError("timestamps must be strictly increasing, one per frame")
    stems = [f"{t:.4f}" for t in timestamps]
    if len(set(stems)) != len(stems):
        raise UserInputError("timestamps must differ at 4 decimals (they name the files)")

    density_dir = Path(root) / "void_release" / f"void_{density}"
    seq_dir = density_dir / "data" / name
    if seq_dir.exists():
        if not overwrite:
            raise UserInputError(f"{seq_dir}: sequence exists; pass overwrite=True to replace it")
        shutil.rmtree(seq_dir)
    for stem, frame in zip(stems, frames):
        write_rgb(seq_dir / "image" / f"{stem}.png", frame.rgb)
        write_depth_png(seq_dir / "sparse_depth" / f"{stem}.png", frame.sparse_depth)
        # VOID stores validity as uint16 0 / 256, i.e. "1.0" in the depth convention.
        write_depth_png(seq_dir / "validity_map" / f"{stem}.png", (frame.sparse_depth > 0).astype(np.float32))
        if has_gt:
            write_depth_png(seq_dir / "ground_truth" / f"{stem}.png", frame.gt_depth)
        if has_pose:
            write_text(seq_dir / "absolute_pose" / f"{stem}.txt", _format_matrix(frame.pose))
    write_text(seq_dir / "K.txt", _format_matrix(K))

    written = [k for k in _LIST_KINDS if (k != "ground_truth" or has_gt) and (k != "absolute_pose" or has_pose)]
    for list_split in SPLITS:
        for kind in _LIST_KINDS:
            path = density_dir / f"{list_split}_{kind}.txt"
            lines = path.read_text().splitlines() if path.is_file() else []
            lines = [line for line in lines if line.strip() and _list_sequence(line) != name]
            if list_split == split and kind in written:
                lines += [_list_line(density, name, kind, stem) for stem in stems]
            if lines or path.is_file():
                write_text(path, "".join(f"{line}\n" for line in lines))
    return seq_dir


def _list_line(density: int, sequence: str, kind: str, stem: str) -> str:
    prefix = f"void_{density}/data/{sequence}"
    if kind == "intrinsics":
        return f"{prefix}/K.txt"
    return f"{prefix}/{kind}/{stem}.{'txt' if kind == 'absolute_pose' else 'png'}"


def _list_sequence(line: str) -> str | None:
    """The sequence a split-list line refers to, counted from the end: `<sequence>/K.txt` or
    `<sequence>/<kind>/<file>` (whatever prefix the list uses)."""
    parts = PurePosixPath(line.strip().replace("\\", "/")).parts
    depth = 2 if parts and parts[-1] == "K.txt" else 3
    return parts[-depth] if len(parts) >= depth else None


# --------------------------------------------------------------------------------------------
# Reader


class VoidReader(Reader):
    """VOID frames: one sequence by name, or a split through its list file.

    Args:
        root: `void_release`, a folder above it, or the `void_<density>` folder itself.
        density: 150, 500 or 1500 sparse points (which `void_<density>` folder to read).
        split: `train` or `test`, read from `<split>_image.txt` (ignored when `sequence` is given).
        sequence: read all frames of `data/<sequence>/` in time order instead of a split.
        with_neighbours: attach frames t-1 / t+1 of the same sequence (by timestamp, whether or
            not they are in the split).

    Frames: rgb (H, W, 3) uint8; sparse_depth (H, W) float32 metres, zero outside the validity
    map; gt_depth metres or None without `ground_truth/`; pose (4, 4) camera-to-world or None.
    """

    dataset = "void"
    temporal = True

    def __init__(
        self,
        root: str | Path,
        density: int = 1500,
        split: str = "test",
        *,
        sequence: str | None = None,
        with_neighbours: bool = False,
    ) -> None:
        root = require_dir(Path(root), "VOID dataset")
        self._data = _density_dir(root, density) / "data"
        if sequence is not None:
            seq_dir = self._data / sequence
            if not (seq_dir / "image").is_dir():
                found = sorted(p.name for p in self._data.iterdir() if (p / "image").is_dir())
                raise DataError(
                    f"VOID sequence {sequence!r} not found in {self._data}; sequences found: {', '.join(found) or 'none'}"
                )
            entries = [(sequence, p.stem) for p in files_with_suffix(seq_dir / "image", (".png",), "VOID image")]
            label = f"void_{density}/{sequence}"
        else:
            if split not in SPLITS:
                raise DataError(f"VOID split {split!r}: expected one of {', '.join(SPLITS)}")
            entries = _read_split(self._data.parent / f"{split}_image.txt", self._data)
            label = f"void_{density}/{split}"
        sparse_files = [self._file(s, "sparse_depth", t) for s, t in entries]
        missing = [path for path in sparse_files if not path.is_file()]
        if missing:
            raise DataError(f"{missing[0]}: sparse depth missing for {len(missing)} images (every image needs one)")
        sequences = dict.fromkeys(s for s, _ in entries)
        self._K = {s: read_intrinsics(self._data / s / "K.txt", "VOID intrinsics K.txt") for s in sequences}
        self._timelines: dict[str, tuple[list[str], dict[str, int]]] = {}
        self.density = density
        super().__init__(label, [FrameId(self.dataset, s, t) for s, t in entries], with_neighbours=with_neighbours)

    def _file(self, sequence: str, kind: str, stem: str) -> Path:
        return self._data / sequence / kind / f"{stem}.{'txt' if kind == 'absolute_pose' else 'png'}"

    def _pose(self, sequence: str, stem: str) -> np.ndarray | None:
        if not (self._data / sequence / "absolute_pose").is_dir():
            return None
        return read_pose(self._file(sequence, "absolute_pose", stem))

    def _load(self, position: int) -> Frame:
        frame_id = self._ids[position]
        seq, stem = frame_id.sequence, frame_id.frame
        rgb_path, sparse_path = self._file(seq, "image", stem), self._file(seq, "sparse_depth", stem)
        rgb, sparse = read_rgb(rgb_path), read_depth_png(sparse_path)
        check_same_size(rgb, rgb_path, sparse, sparse_path)
        if (self._data / seq / "validity_map").is_dir():
            valid_path = self._file(seq, "validity_map", stem)
            valid = read_mask_png(valid_path)
            check_same_size(rgb, rgb_path, valid, valid_path)
            sparse = np.where(valid, sparse, np.float32(0))
        gt = None
        if (self._data / seq / "ground_truth").is_dir():
            gt_path = self._file(seq, "ground_truth", stem)
            gt = read_depth_png(gt_path)
            check_same_size(rgb, rgb_path, gt, gt_path)
        return Frame(rgb=rgb, sparse_depth=sparse, K=self._K[seq], id=frame_id, gt_depth=gt, pose=self._pose(seq, stem))

    def _timeline(self, sequence: str) -> tuple[list[str], dict[str, int]]:
        """Every timestamp of a sequence in time order (a split holds only some), and their positions."""
        if sequence not in self._timelines:
            stems = [p.stem for p in files_with_suffix(self._data / sequence / "image", (".png",), "VOID image")]
            self._timelines[sequence] = stems, {stem: i for i, stem in enumerate(stems)}
        return self._timelines[sequence]

    def _neighbour_stem(self, position: int, offset: int) -> str | None:
        frame_id = self._ids[position]
        stems, where = self._timeline(frame_id.sequence)
        other = where[frame_id.frame] + offset
        return stems[other] if 0 <= other < len(stems) else None

    def _has_neighbour(self, position: int, offset: int) -> bool:
        return self._neighbour_stem(position, offset) is not None

    def _load_neighbour(self, position: int, offset: int) -> Frame:
        seq, stem = self._ids[position].sequence, self._neighbour_stem(position, offset)
        rgb = read_rgb(self._file(seq, "image", stem))
        return rgb_only(rgb, self._K[seq], FrameId(self.dataset, seq, stem), self._pose(seq, stem))


def _density_dir(root: Path, density: int) -> Path:
    folders = find_dirs(root, lambda f: re.fullmatch(r"void_\d+", f.name) is not None and (f / "data").is_dir(), 4)
    for folder in folders:
        if folder.name == f"void_{density}":
            return folder
    found = ", ".join(sorted({f.name for f in folders})) or "none"
    raise DataError(f"{root}: no void_{density}/data folder found (VOID folders found: {found})")


def _read_split(list_path: Path, data_dir: Path) -> list[tuple[str, str]]:
    """(sequence, timestamp) of every line of a `<split>_image.txt`, checked to exist."""
    if not list_path.is_file():
        raise DataError(f"{list_path}: VOID split list not found")
    try:
        lines = list_path.read_text().splitlines()
    except UnicodeDecodeError as exc:
        raise DataError(f"{list_path}: not a text split list (one path per line expected)") from exc
    entries = []
    for number, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        parts = PurePosixPath(line.strip().replace("\\", "/")).parts
        if len(parts) < 3 or parts[-2] != "image" or not parts[-1].endswith(".png"):
            raise DataError(
                f"{list_path}:{number}: expected .../data/<sequence>/image/<timestamp>.png, got {line.strip()!r}"
            )
        sequence, stem = parts[-3], parts[-1][: -len(".png")]
        if not (data_dir / sequence / "image" / parts[-1]).is_file():
            raise DataError(f"{list_path}:{number}: listed image {data_dir / sequence / 'image' / parts[-1]} not found")
        entries.append((sequence, stem))
    if not entries:
        raise DataError(f"{list_path}: VOID split list is empty")
    return entries
