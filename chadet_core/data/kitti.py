"""KITTI depth completion: reader and writer for the official layout.

    <raw>/<date>/calib_cam_to_cam.txt
    <raw>/<date>/<date>_drive_<NNNN>_sync/image_0{2,3}/data/<10 digits>.png            RGB, ids 0..N-1
    data_depth_velodyne/{train,val}/<drive>/proj_depth/velodyne_raw/image_0{2,3}/*.png    sparse, ids 5..N-6
    data_depth_annotated/{train,val}/<drive>/proj_depth/groundtruth/image_0{2,3}/*.png    ground truth
    val_selection_cropped/{image,velodyne_raw,groundtruth_depth,intrinsics}/              1000 eval frames

Depth PNGs are uint16 metres x 256. Depth frames are matched to raw RGB by file stem (never by
position: the depth set starts at id 5). K of a rectified camera is the left 3x3 of `P_rect_0x`.
"""
from __future__ import annotations

import re
import shutil
from collections import defaultdict
from collections.abc import Iterable, Sequence
from pathlib import Path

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
from chadet_core.data.depth_io import read_depth_png, read_rgb, write_depth_png, write_rgb, write_text
from chadet_core.data.frame import Frame, FrameId
from chadet_core.data.oxts import drive_camera_poses, write_drive_poses
from chadet_core.errors import DataError, UserInputError

#: The bottom-centre crop everyone trains and evaluates on (height, width).
DEFAULT_CROP = (352, 1216)
CAMERAS = ("image_02", "image_03")
_DRIVE = re.compile(r"^(\d{4}_\d{2}_\d{2})_drive_(\d{4})_sync$")
# Deep enough for e.g. <root>/kitti/depth/data_depth_velodyne/train/<drive>; drive folders stop the search.
_SEARCH_DEPTH = 6
_VAL_NAME = re.compile(r"^(?P<drive>\d{4}_\d{2}_\d{2}_drive_\d{4}_sync)_image_(?P<id>\d{10})_(?P<camera>image_0[23])$")


# --------------------------------------------------------------------------------------------
# Calibration


def read_calib_K(path: str | Path, camera: str = "image_02") -> np.ndarray:
    """(3, 3) float64 intrinsics of rectified `camera` from a raw `calib_cam_to_cam.txt`."""
    path = Path(path)
    key = f"P_rect_{_camera_number(camera)}"
    if not path.is_file():
        raise DataError(
            f"{path}: KITTI calibration not found (expected calib_cam_to_cam.txt in the date folder above the drive)"
        )
    try:
        lines = path.read_text().splitlines()
    except (UnicodeDecodeError, OSError) as exc:
        raise DataError(f"{path}: cannot read as a text calibration file ({exc})") from exc
    for line in lines:
        name, _, values = line.partition(":")
        if name.strip() != key:
            continue
        try:
            P = np.array(values.split(), dtype=np.float64)
        except ValueError as exc:
            raise DataError(f"{path}: {key} must hold 12 numbers (3x4 row-major), got {values.strip()!r}") from exc
        if P.size != 12 or not np.isfinite(P).all():
            raise DataError(f"{path}: {key} must hold 12 finite numbers (3x4 row-major), found {P.size}")
        K = P.reshape(3, 4)[:, :3]
        if K[0, 0] <= 0 or K[1, 1] <= 0 or not np.allclose(K[2], [0, 0, 1]) or K[1, 0] != 0:
            raise DataError(f"{path}: {key} is not a pinhole projection [fx 0 cx tx; 0 fy cy ty; 0 0 1 tz]")
        return K
    raise DataError(f"{path}: no {key} line (expected '{key}: ' and 12 numbers, 3x4 row-major)")


def _camera_number(camera: str) -> str:
    if camera not in CAMERAS:
        raise DataError(f"KITTI camera {camera!r}: expected one of {', '.join(CAMERAS)}")
    return camera[-2:]


# Offsets of cameras 0-3 along x from camera 0 (T_0x, metres) in KITTI's rig; with the frames' K
# they give the P_rect_0x[0, 3] = fx * tx a real file has, so stereo tools read written drives too.
_RIG_X_OFFSETS = (0.0, -0.537, 0.0596, -0.4731)


def format_calib_cam_to_cam(K: np.ndarray, width: int, height: int) -> str:
    """A complete `calib_cam_to_cam.txt` for an undistorted rig whose four cameras all have `K`.

    Every field of the real file is present (calib_time, corner_dist, S/K/D/R/T and
    S_rect/R_rect/P_rect for cameras 00-03); distortion is zero and rotations identity because
    the images are already rectified.
    """
    def row(values: Iterable[float]) -> str:
        return " ".join(f"{v:.6e}" for v in values)

    eye = np.eye(3).ravel()
    lines = ["calib_time: 09-Jan-2012 13:57:47", f"corner_dist: {9.95e-2:.6e}"]
    for cam, tx in enumerate(_RIG_X_OFFSETS):
        P = np.zeros((3, 4))
        P[:, :3] = K
        P[0, 3] = K[0, 0] * tx
        lines += [
            f"S_{cam:02d}: {row((width, height))}",
            f"K_{cam:02d}: {row(np.asarray(K).ravel())}",
            f"D_{cam:02d}: {row(np.zeros(5))}",
            f"R_{cam:02d}: {row(eye)}",
            f"T_{cam:02d}: {row((tx, 0.0, 0.0))}",
            f"S_rect_{cam:02d}: {row((width, height))}",
            f"R_rect_{cam:02d}: {row(eye)}",
            f"P_rect_{cam:02d}: {row(P.ravel())}",
        ]
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------------------------
# Writer


def write_kitti_drive(
    root: str | Path,
    frames: Sequence[Frame],
    date: str = "2011_09_26",
    drive: str = "0005",
    split: str = "val",
    camera: str = "image_02",
    first_depth_id: int = 5,
    overwrite: bool = False,
) -> Path:
    """Write frames as one KITTI drive in the official layout under `root`; returns the raw drive
    folder `root/<date>/<date>_drive_<drive>_sync`. Read it back with `KittiReader(root, drive)`.

    Frame i becomes raw RGB id i (0..n-1). As in the real release, sparse depth (velodyne_raw) and
    ground truth (groundtruth, skipped when the frames have none) are written only for ids
    `first_depth_id .. n-1-first_depth_id`. `<date>/calib_cam_to_cam.txt` is written from the
    frames' K (all frames must share K and size). Depth beyond 255.99 m does not fit the format
    and raises ValueError, as do inconsistent frames. When every frame has a pose (camera-to-
    world, z up), the drive gets OXTS packets and the IMU / LiDAR calibration files from which
    the reader recovers those poses (`oxts.write_drive_poses`; existing ones with other values,
    such as a real drive's, are refused unless `overwrite=True`). A drive that already has this camera is an
    error unless `overwrite=True`, which first deletes that camera's folders (stale frames of a
    longer earlier drive would otherwise be read back).
    """
    root = Path(root)
    number = _camera_number(camera)
    if not re.fullmatch(r"\d{4}", drive) or not re.fullmatch(r"\d{4}_\d{2}_\d{2}", date):
        raise UserInputError(f"drive must be 4 digits and date YYYY_MM_DD, got drive={drive!r} date={date!r}")
    n = len(frames)
    depth_ids = range(first_depth_id, n - first_depth_id)
    if first_depth_id < 0 or not depth_ids:
        raise UserInputError(f"{n} frames leave no depth frames between ids {first_depth_id} and {n - 1 - first_depth_id}")
    size, K = frames[0].size, frames[0].K
    for frame in frames:
        if frame.size != size or not np.allclose(frame.K, K):
            raise UserInputError(
                f"{frame.id}: every frame of a drive must share size {size} and K (one calibration per drive)"
            )
    with_gt = [frames[i].gt_depth is not None for i in depth_ids]
    if any(with_gt) and not all(with_gt):
        raise UserInputError("either every depth frame has ground truth or none has")

    drive_name = f"{date}_drive_{drive}_sync"
    raw_dir = root / date / drive_name
    velodyne = root / "data_depth_velodyne" / split / drive_name / "proj_depth" / "velodyne_raw" / camera
    groundtruth = root / "data_depth_annotated" / split / drive_name / "proj_depth" / "groundtruth" / camera
    calib = root / date / "calib_cam_to_cam.txt"
    if calib.is_file() and not np.allclose(read_calib_K(calib, camera), K):
        sharing = [p for p in calib.parent.glob("*/image_0*") if p != raw_dir / camera]
        if sharing or not overwrite:
            raise UserInputError(
                f"{calib}: exists with a different P_rect_{number}; drives of one date share one calibration"
            )
    if (raw_dir / camera).exists():
        if not overwrite:
            raise UserInputError(f"{raw_dir / camera}: drive exists; pass overwrite=True to replace it")
        for folder in (raw_dir / camera, velodyne, groundtruth):
            shutil.rmtree(folder, ignore_errors=True)
    write_text(calib, format_calib_cam_to_cam(K, width=size[1], height=size[0]))
    if all(frame.pose is not None for frame in frames):
        write_drive_poses(raw_dir, [frame.pose for frame in frames], number, overwrite)

    for i, frame in enumerate(frames):
        write_rgb(raw_dir / camera / "data" / f"{i:010d}.png", frame.rgb)
    for i in depth_ids:
        write_depth_png(velodyne / f"{i:010d}.png", frames[i].sparse_depth)
        if all(with_gt):
            write_depth_png(groundtruth / f"{i:010d}.png", frames[i].gt_depth)
    return raw_dir


# --------------------------------------------------------------------------------------------
# Finding drives


def _is_drive(folder: Path) -> bool:
    return bool(_DRIVE.match(folder.name))


def _drives_with(folders: Sequence[Path], part: Sequence[str]) -> dict[str, list[Path]]:
    """Drive name -> those drive folders that contain the sub-path `part` (raw or depth)."""
    found: dict[str, list[Path]] = defaultdict(list)
    for folder in folders:
        if folder.joinpath(*part).is_dir():
            found[folder.name].append(folder)
    return found


def describe_drives(drives: Iterable[str]) -> str:
    """Compact list for messages: `2011_09_26: 0001 0005; 2011_09_28: 0001`."""
    by_date: dict[str, list[str]] = defaultdict(list)
    for name in sorted(drives):
        date, number = _DRIVE.match(name).groups()
        by_date[date].append(number)
    return "; ".join(f"{date}: {' '.join(numbers)}" for date, numbers in by_date.items()) or "none"


def resolve_drive(sequence: str | None, drives: Iterable[str], where: Path) -> str:
    """The drive meant by `sequence`: a number (`"0005"`, `"5"`, any date) or a full drive name;
    None is an error that lists the drives, as is a sequence that matches none or several."""
    drives = sorted(set(drives))
    if sequence is None:
        raise DataError(
            f"KITTI needs a sequence (drive number like 0005) under {where}; sequences found: {describe_drives(drives)}"
        )
    wanted = sequence.strip()
    if wanted.isdigit():
        matches = [d for d in drives if d.endswith(f"_drive_{int(wanted):04d}_sync")]
    else:
        matches = [d for d in drives if d in (wanted, f"{wanted}_sync")]
    if len(matches) > 1:
        raise DataError(
            f"KITTI sequence {sequence!r} is ambiguous under {where}: {', '.join(matches)}; give the full drive name"
        )
    if not matches:
        raise DataError(
            f"KITTI sequence {sequence!r} not found under {where}; sequences found: {describe_drives(drives)}"
        )
    return matches[0]


def _discover(root: Path, camera: str, raw_root: str | Path | None, depth_root: str | Path | None,
              gt_root: str | Path | None):
    """The roots searched, and drive name -> folders holding raw images, sparse depth and ground
    truth; DataError when the roots hold no drive at all."""
    root = require_dir(root, "KITTI dataset")
    _camera_number(camera)
    roots = {kind: require_dir(Path(r), f"KITTI {kind}") if r is not None else root
             for kind, r in (("raw", raw_root), ("depth", depth_root), ("ground-truth", gt_root))}
    drive_dirs = {r: find_dirs(r, _is_drive, _SEARCH_DEPTH) for r in set(roots.values())}
    raw = _drives_with(drive_dirs[roots["raw"]], (camera, "data"))
    sparse = _drives_with(drive_dirs[roots["depth"]], ("proj_depth", "velodyne_raw"))
    gt = _drives_with(drive_dirs[roots["ground-truth"]], ("proj_depth", "groundtruth"))
    if not sparse and not raw:
        raise DataError(
            f"{root}: no KITTI drives found (expected <date>/<date>_drive_NNNN_sync/{camera}/data/ and "
            f"data_depth_velodyne/{{train,val}}/<drive>/proj_depth/velodyne_raw/ within {_SEARCH_DEPTH} levels)"
        )
    return roots, raw, sparse, gt


def kitti_drives(root: str | Path, camera: str = "image_02", raw_root: str | Path | None = None,
                 depth_root: str | Path | None = None) -> list[str]:
    """Every drive under the roots with both raw images and sparse depth, sorted (what a run
    without a sequence goes over); DataError when there is none."""
    root = Path(root)
    _, raw, sparse, _ = _discover(root, camera, raw_root, depth_root, None)
    drives = sorted(set(raw) & set(sparse))
    if not drives:
        raise DataError(f"{root}: no KITTI drive has both raw images ({camera}/data/) and sparse depth "
                        f"(proj_depth/velodyne_raw/); raw: {describe_drives(raw)}; depth: {describe_drives(sparse)}")
    return drives


def _pick_split(folders: list[Path], split: str | None, drive: str, what: str) -> Path | None:
    if split is not None:
        folders = [f for f in folders if f.parent.name == split]
    if len(folders) > 1:
        shown = ", ".join(str(f) for f in folders)
        raise DataError(f"{drive}: {what} found in several places ({shown}); pass split='train' or 'val'")
    return folders[0] if folders else None


# --------------------------------------------------------------------------------------------
# Readers


class KittiReader(Reader):
    """One drive of KITTI depth completion: frames are the ids that have sparse depth.

    Args:
        root: where the dataset was unpacked; raw drives and the depth folders are searched for
            a few levels below it (at the root, under `raw/`, `kitti_raw_data/`, ...).
        sequence: drive number (`"0005"`, any date) or full name (`2011_09_26_drive_0005_sync`).
        camera: `image_02` (left colour) or `image_03`.
        split: `train` / `val`, only needed if a drive's depth exists in both.
        crop: (height, width) bottom-centre crop, adjusting K; None keeps the full ~1242x375 frame.
        raw_root, depth_root, gt_root: search these instead of `root` for raw drives,
            `velodyne_raw` and `groundtruth` drives.
        with_neighbours: attach raw frames t-1 / t+1 (they exist for every depth frame).

    Frames: rgb (H, W, 3) uint8, sparse_depth / gt_depth (H, W) float32 metres, pose (4, 4)
    camera-to-world from the drive's OXTS packets (`chadet_core.data.oxts`; the world is the
    first frame's IMU: x forward, y left, z up), or None with `pose_note` saying why (no
    `oxts/` folder or calibration file).
    """

    dataset = "kitti"
    temporal = True

    def __init__(
        self,
        root: str | Path,
        sequence: str | None,
        *,
        camera: str = "image_02",
        split: str | None = None,
        crop: tuple[int, int] | None = DEFAULT_CROP,
        raw_root: str | Path | None = None,
        depth_root: str | Path | None = None,
        gt_root: str | Path | None = None,
        with_neighbours: bool = False,
    ) -> None:
        root = Path(root)
        roots, raw, sparse, gt = _discover(root, camera, raw_root, depth_root, gt_root)
        drive = resolve_drive(sequence, set(sparse) | set(raw), root)
        depth_dir = _pick_split(sparse.get(drive, []), split, drive, "velodyne_raw depth")
        if depth_dir is None:
            raise DataError(
                f"{drive}: raw images found at {raw[drive][0]} but no sparse depth under {roots['depth']} "
                f"(expected data_depth_velodyne/{{train,val}}/{drive}/proj_depth/velodyne_raw/{camera}/)"
            )
        if drive not in raw:
            raise DataError(
                f"{drive}: sparse depth found at {depth_dir} but no raw images under {roots['raw']} "
                f"(expected <date>/{drive}/{camera}/data/, from the KITTI raw download)"
            )
        self._rgb_dir = raw[drive][0] / camera / "data"
        self._sparse_dir = depth_dir / "proj_depth" / "velodyne_raw" / camera
        stems = [p.stem for p in files_with_suffix(self._sparse_dir, (".png",), "velodyne_raw depth PNG")]
        missing = [s for s in stems if not (self._rgb_dir / f"{s}.png").is_file()]
        if missing:
            raise DataError(f"{self._rgb_dir}: no raw image for {len(missing)} depth frames, e.g. {missing[0]}.png")
        gt_dirs = gt.get(drive, [])
        if split is None and len(gt_dirs) > 1:
            # Ground truth of the same split as the sparse depth, when both splits hold the drive.
            gt_dirs = [f for f in gt_dirs if f.parent.name == depth_dir.parent.name] or gt_dirs
        gt_dir = _pick_split(gt_dirs, split, drive, "ground truth")
        self._gt_dir = gt_dir / "proj_depth" / "groundtruth" / camera if gt_dir is not None else None
        if self._gt_dir is not None:
            missing = [s for s in stems if not (self._gt_dir / f"{s}.png").is_file()]
            if missing:
                raise DataError(
                    f"{self._gt_dir}: no ground truth for {len(missing)} depth frames, e.g. {missing[0]}.png"
                )
        self._K = read_calib_K(raw[drive][0].parent / "calib_cam_to_cam.txt", camera)
        image_stems = [p.stem for p in sorted(self._rgb_dir.glob("*.png"))]
        poses = drive_camera_poses(raw[drive][0], image_stems, _camera_number(camera))
        self._poses, self.pose_note = (None, poses) if isinstance(poses, str) else (poses, None)
        self.camera = camera
        self.crop = crop
        super().__init__(drive, [FrameId(self.dataset, drive, s) for s in stems], with_neighbours=with_neighbours)

    def _load(self, position: int) -> Frame:
        frame_id = self._ids[position]
        rgb_path = self._rgb_dir / f"{frame_id.frame}.png"
        sparse_path = self._sparse_dir / f"{frame_id.frame}.png"
        rgb, sparse = read_rgb(rgb_path), read_depth_png(sparse_path)
        check_same_size(rgb, rgb_path, sparse, sparse_path)
        gt = None
        if self._gt_dir is not None:
            gt_path = self._gt_dir / f"{frame_id.frame}.png"
            gt = read_depth_png(gt_path)
            check_same_size(rgb, rgb_path, gt, gt_path)
        return self._cropped(Frame(rgb=rgb, sparse_depth=sparse, K=self._K, id=frame_id, gt_depth=gt,
                                   pose=self._pose(frame_id.frame)), rgb_path)

    def _pose(self, stem: str) -> np.ndarray | None:
        return None if self._poses is None else self._poses[stem].copy()

    def _neighbour_stem(self, position: int, offset: int) -> str:
        return f"{int(self._ids[position].frame) + offset:010d}"

    def _has_neighbour(self, position: int, offset: int) -> bool:
        return (self._rgb_dir / f"{self._neighbour_stem(position, offset)}.png").is_file()

    def _load_neighbour(self, position: int, offset: int) -> Frame:
        stem = self._neighbour_stem(position, offset)
        path = self._rgb_dir / f"{stem}.png"
        frame = rgb_only(read_rgb(path), self._K, FrameId(self.dataset, self.sequence, stem), self._pose(stem))
        return self._cropped(frame, path)

    def _cropped(self, frame: Frame, path: Path) -> Frame:
        if self.crop is None:
            return frame
        height, width = self.crop
        if frame.size[0] < height or frame.size[1] < width:
            raise DataError(
                f"{path}: frame is {frame.size[0]}x{frame.size[1]}, smaller than the {height}x{width} crop "
                f"(pass crop=None to keep full frames)"
            )
        return frame.crop_bottom_center(height, width)


class KittiValSelectionReader(Reader):
    """The 1000-frame `val_selection_cropped` evaluation set (already 1216x352, per-frame K).

    Args:
        root: the `val_selection_cropped` folder or a folder a few levels above it.
        sequence: optionally keep only one drive (number or full name, as for `KittiReader`).
        with_neighbours: not available (the selection has no temporal neighbours): DataError.

    Ground truth is None when there is no `groundtruth_depth/` folder.
    """

    dataset = "kitti-val-selection"

    def __init__(self, root: str | Path, sequence: str | None = None, *, with_neighbours: bool = False) -> None:
        root = require_dir(Path(root), "KITTI val_selection_cropped")
        folders = find_dirs(root, lambda f: (f / "image").is_dir() and (f / "velodyne_raw").is_dir(), 4)
        if not folders:
            raise DataError(f"{root}: no val_selection_cropped folder (with image/ and velodyne_raw/) found")
        # test_depth_completion_anonymous/ has the same sub-folders; the name decides.
        self._dir = min(folders, key=lambda f: f.name != "val_selection_cropped")
        entries = []
        for path in files_with_suffix(self._dir / "image", (".png",), "KITTI val-selection image"):
            match = _VAL_NAME.match(path.stem)
            if match is None:
                raise DataError(f"{path}: name does not match <drive>_image_<10 digits>_image_0x.png")
            entries.append(match)
        if sequence is not None:
            drive = resolve_drive(sequence, {m["drive"] for m in entries}, self._dir)
            entries = [m for m in entries if m["drive"] == drive]
        has_gt = (self._dir / "groundtruth_depth").is_dir()
        for match in entries:
            for path in self._paths(match.string, has_gt):
                if not path.is_file():
                    raise DataError(
                        f"{path}: missing (every image/ file needs its velodyne_raw, intrinsics and ground truth)"
                    )
        self._has_gt = has_gt
        self._stems = [m.string for m in entries]
        ids = [FrameId(self.dataset, m["drive"], f"{m['id']}_{m['camera']}") for m in entries]
        super().__init__(self._dir.name if sequence is None else ids[0].sequence, ids, with_neighbours=with_neighbours)

    def _paths(self, stem: str, has_gt: bool) -> list[Path]:
        """image, velodyne_raw, intrinsics and (if present) ground truth of one image stem."""
        paths = [
            self._dir / "image" / f"{stem}.png",
            self._dir / "velodyne_raw" / f"{stem.replace('_image_', '_velodyne_raw_', 1)}.png",
            self._dir / "intrinsics" / f"{stem}.txt",
        ]
        if has_gt:
            paths.append(self._dir / "groundtruth_depth" / f"{stem.replace('_image_', '_groundtruth_depth_', 1)}.png")
        return paths

    def _load(self, position: int) -> Frame:
        rgb_path, sparse_path, k_path, *gt_path = self._paths(self._stems[position], self._has_gt)
        rgb, sparse = read_rgb(rgb_path), read_depth_png(sparse_path)
        check_same_size(rgb, rgb_path, sparse, sparse_path)
        gt = None
        if gt_path:
            gt = read_depth_png(gt_path[0])
            check_same_size(rgb, rgb_path, gt, gt_path[0])
        K = read_intrinsics(k_path, "KITTI intrinsics")
        return Frame(rgb=rgb, sparse_depth=sparse, K=K, id=self._ids[position], gt_depth=gt)
