"""NYU Depth v2: the labeled `.mat` (with the standard 654-frame test split) and `.h5` folders.

- `nyu_depth_v2_labeled.mat` is MATLAB v7.3, i.e. HDF5. MATLAB is column-major, so h5py sees
  every array with its axes reversed: `images` (1449, 3, 640, 480) uint8 and `depths`
  (1449, 640, 480) float metres; frame i is `images[i].transpose(2, 1, 0)` -> (480, 640, 3).
- Folders of `.h5` files (as distributed by sparse-to-dense and used by many peers) hold `rgb`
  (3, 480, 640) uint8 and `depth` (480, 640) float metres each.

There is no sparse sensor: sparse input is sampled from the dense depth with
`sparse_sampling.sample_sparse`, seeded by (seed, frame index) so every run sees the same points.
Intrinsics are the ones peers use for 640x480 (scaled if the images were resized). The optional
416x576 centre crop (`crop=NYU_CROP`) drops the white border of the projected images and shifts
cx, cy; sampling happens after the crop, so the crop still gets `num_points` points.
"""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import h5py
import numpy as np

from chadet_core.data.base import Reader, require_dir
from chadet_core.data.frame import Frame, FrameId
from chadet_core.data.sparse_sampling import METHODS, sample_sparse
from chadet_core.errors import DataError

NYU_K = np.array([[518.858, 0.0, 325.582], [0.0, 519.470, 253.736], [0.0, 0.0, 1.0]])
NYU_SIZE = (480, 640)
NYU_CROP = (416, 576)
LABELED_FRAMES = 1449
SPLITS = ("test", "train", "all")

# The standard test split (Silberman et al. 2012, `testNdxs` of splits.mat), 0-based indices into
# the 1449 labeled frames, as inclusive runs. Transcribed from the 654-line
# `train_test_inputs/nyudepthv2_test_files_with_gt.txt` of the BTS / AdaBins repositories, whose
# file numbers are these 0-based indices (their extraction script names frame i `rgb_%05d` when
# i + 1 is in testNdxs). The 795 other frames are the standard training split.
_TEST_RUNS = (
    (0, 1), (8, 8), (13, 17), (20, 20), (27, 42), (45, 46), (55, 56), (58, 62), (75, 78), (83, 90),
    (116, 118), (124, 128), (130, 133), (136, 136), (152, 154), (166, 168), (170, 175), (179, 201),
    (206, 211), (219, 221), (249, 249), (263, 263), (270, 272), (278, 284), (295, 301), (309, 311),
    (314, 316), (324, 334), (350, 351), (354, 363), (383, 389), (394, 396), (410, 413), (429, 434),
    (440, 447), (461, 465), (468, 476), (507, 512), (514, 525), (530, 532), (536, 538), (548, 550),
    (554, 570), (578, 582), (590, 593), (602, 606), (611, 612), (616, 620), (632, 637), (643, 644),
    (649, 650), (655, 657), (662, 663), (667, 672), (675, 680), (685, 689), (692, 693), (696, 698),
    (705, 712), (716, 717), (723, 727), (730, 733), (742, 743), (758, 786), (799, 803), (809, 813),
    (820, 822), (832, 845), (849, 851), (856, 861), (868, 870), (905, 907), (916, 918), (925, 927),
    (931, 934), (944, 946), (958, 961), (964, 966), (969, 976), (990, 994), (1000, 1003), (1009, 1011),
    (1020, 1022), (1031, 1033), (1037, 1038), (1047, 1048), (1051, 1052), (1056, 1057), (1074, 1083),
    (1087, 1095), (1097, 1103), (1105, 1108), (1116, 1118), (1122, 1130), (1134, 1135), (1143, 1157),
    (1161, 1166), (1169, 1170), (1173, 1175), (1178, 1183), (1191, 1195), (1200, 1211), (1215, 1219),
    (1225, 1229), (1232, 1234), (1246, 1249), (1253, 1264), (1274, 1279), (1284, 1294), (1296, 1298),
    (1301, 1307), (1313, 1314), (1328, 1331), (1334, 1339), (1346, 1348), (1352, 1355), (1363, 1364),
    (1367, 1368), (1383, 1390), (1393, 1400), (1406, 1413), (1420, 1423), (1429, 1432), (1440, 1448),
)


def split_indices(split: str) -> np.ndarray:
    """0-based labeled-set indices of `split`: "test" (654), "train" (795) or "all" (1449)."""
    if split not in SPLITS:
        raise DataError(f"NYUv2 split {split!r}: expected one of {', '.join(SPLITS)}")
    test = np.concatenate([np.arange(a, b + 1) for a, b in _TEST_RUNS])
    if split == "test":
        return test
    everything = np.arange(LABELED_FRAMES)
    return everything if split == "all" else np.setdiff1d(everything, test)


def nyu_intrinsics(height: int, width: int) -> np.ndarray:
    """Peers' 640x480 K, scaled to an image of `height` x `width` (a resized copy of NYUv2)."""
    K = NYU_K.copy()
    K[0] *= width / NYU_SIZE[1]
    K[1] *= height / NYU_SIZE[0]
    return K


class _SampledReader(Reader):
    """Shared by both NYUv2 layouts: crop, then sample sparse depth from the dense depth."""

    dataset = "nyuv2"

    def __init__(self, sequence: str, ids: list[FrameId], indices: list[int], *, crop: tuple[int, int] | None,
                 sampling: str, num_points: int, seed: int, with_neighbours: bool) -> None:
        # indices: each frame's number in its dataset; with `seed` it seeds the frame's sampling.
        if sampling not in METHODS or num_points < 1:
            raise DataError(f"NYUv2 sparse sampling: need method in {', '.join(METHODS)} and num_points >= 1, "
                            f"got {sampling!r}, {num_points}")
        self.crop, self.sampling, self.num_points, self.seed = crop, sampling, num_points, seed
        self._indices = indices
        super().__init__(sequence, ids, with_neighbours=with_neighbours)

    def _frame(self, position: int, rgb: np.ndarray, depth: np.ndarray, where: str) -> Frame:
        depth = np.where(np.isfinite(depth), depth, 0).astype(np.float32)
        frame = Frame(rgb=rgb, sparse_depth=np.zeros_like(depth), K=nyu_intrinsics(*depth.shape),
                      id=self._ids[position], gt_depth=depth)
        if self.crop is not None:
            if frame.size[0] < self.crop[0] or frame.size[1] < self.crop[1]:
                raise DataError(f"{where}: frame is {frame.size[0]}x{frame.size[1]}, smaller than the "
                                f"{self.crop[0]}x{self.crop[1]} crop (pass crop=None)")
            frame = frame.crop_center(*self.crop)
        sparse = sample_sparse(frame.rgb, frame.gt_depth, self.num_points, self.sampling,
                               seed=(self.seed, self._indices[position]))
        return replace(frame, sparse_depth=sparse)


def _open_h5(path: Path) -> h5py.File:
    try:
        return h5py.File(path, "r")
    except OSError as exc:
        raise DataError(f"{path}: cannot open as HDF5 (MATLAB v7.3 .mat or .h5 expected; {exc})") from exc


def _dataset(file: h5py.File, key: str, path: Path, ndim: int) -> h5py.Dataset:
    if key not in file or not isinstance(file[key], h5py.Dataset):
        raise DataError(f"{path}: no '{key}' array (keys: {', '.join(sorted(file.keys()))})")
    if file[key].ndim != ndim:
        raise DataError(f"{path}: '{key}' has shape {file[key].shape}, expected {ndim} dimensions")
    return file[key]


class NyuLabeledReader(_SampledReader):
    """Frames of `nyu_depth_v2_labeled.mat`: a split of the 1449 labeled frames.

    Args:
        path: the labeled `.mat` file.
        split: "test" (the standard 654), "train" (795) or "all" (every frame in the file; the
            only choice for a file that is not the full 1449-frame set).
        crop: None (full 480x640) or (height, width) centre crop, e.g. `NYU_CROP`.
        sampling, num_points, seed: sparse input, see `sparse_sampling`.

    Frames: rgb (480, 640, 3) uint8, gt_depth the file's `depths` (metres; in-painted, so dense),
    sparse_depth sampled from it, names the 5-digit 0-based labeled indices (`00045`).
    """

    def __init__(self, path: str | Path, split: str = "test", *, crop: tuple[int, int] | None = None,
                 sampling: str = "corners", num_points: int = 1500, seed: int = 0,
                 with_neighbours: bool = False) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise DataError(f"{self.path}: NYUv2 labeled .mat not found")
        indices = split_indices(split)
        with _open_h5(self.path) as file:
            images = _dataset(file, "images", self.path, 4)
            depths = _dataset(file, "depths", self.path, 3)
            n = images.shape[0]
            if images.shape[1] != 3 or depths.shape != (n, images.shape[2], images.shape[3]):
                raise DataError(f"{self.path}: 'images' {images.shape} and 'depths' {depths.shape} do not match "
                                f"(expected (N, 3, 640, 480) and (N, 640, 480))")
            if images.dtype != np.uint8:
                raise DataError(f"{self.path}: 'images' must be uint8, got {images.dtype}")
        if split == "all":
            indices = np.arange(n)
        elif n != LABELED_FRAMES:
            raise DataError(f"{self.path}: the {split} split indexes the {LABELED_FRAMES} labeled frames but the file "
                            f"has {n}; use split='all'")
        ids = [FrameId(self.dataset, split, f"{i:05d}") for i in indices]
        super().__init__(split, ids, [int(i) for i in indices], crop=crop, sampling=sampling,
                         num_points=num_points, seed=seed, with_neighbours=with_neighbours)

    def _load(self, position: int) -> Frame:
        index = self._indices[position]
        # Opened per frame: h5py handles must not be shared across DataLoader worker processes.
        with _open_h5(self.path) as file:
            try:
                rgb = np.ascontiguousarray(file["images"][index].transpose(2, 1, 0))
                depth = np.ascontiguousarray(file["depths"][index].T)
            except OSError as exc:
                raise DataError(f"{self.path}: cannot read frame {index} (truncated file? {exc})") from exc
        return self._frame(position, rgb, depth, f"{self.path}[{index}]")


class NyuH5Reader(_SampledReader):
    """Frames of a folder of NYUv2 `.h5` files (searched recursively, ordered by path).

    Same options as `NyuLabeledReader` minus the split; frame names are the paths relative to
    `folder` without `.h5` (e.g. `bathroom_0001/00001`).
    """

    def __init__(self, folder: str | Path, *, crop: tuple[int, int] | None = None, sampling: str = "corners",
                 num_points: int = 1500, seed: int = 0, with_neighbours: bool = False) -> None:
        folder = require_dir(Path(folder), "NYUv2 .h5")
        self._files = sorted(folder.rglob("*.h5"))
        if not self._files:
            raise DataError(f"{folder}: no .h5 files found")
        names = [p.relative_to(folder).with_suffix("").as_posix() for p in self._files]
        ids = [FrameId(self.dataset, folder.name, name) for name in names]
        super().__init__(folder.name, ids, list(range(len(ids))), crop=crop, sampling=sampling,
                         num_points=num_points, seed=seed, with_neighbours=with_neighbours)

    def _load(self, position: int) -> Frame:
        path = self._files[position]
        with _open_h5(path) as file:
            try:
                rgb = _dataset(file, "rgb", path, 3)[()]
                depth = _dataset(file, "depth", path, 2)[()]
            except OSError as exc:
                raise DataError(f"{path}: cannot read 'rgb' / 'depth' (truncated file? {exc})") from exc
        if rgb.shape[0] != 3 or rgb.shape[1:] != depth.shape:
            raise DataError(
                f"{path}: 'rgb' {rgb.shape} and 'depth' {depth.shape} do not match (expected (3, H, W), (H, W))"
            )
        if rgb.dtype != np.uint8:
            raise DataError(f"{path}: 'rgb' must be uint8, got {rgb.dtype}")
        return self._frame(position, np.ascontiguousarray(rgb.transpose(1, 2, 0)), depth.astype(np.float32), str(path))
