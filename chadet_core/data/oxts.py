"""Camera poses of a KITTI raw drive from its GPS/IMU (OXTS) packets and calibration files.

    <date>/<drive>/oxts/data/<10 digits>.txt    one packet per frame: 30 numbers (the devkit's
                                                dataformat.txt: lat, lon, alt, roll, pitch, yaw, ...)
    <date>/calib_imu_to_velo.txt                R, T: IMU -> velodyne
    <date>/calib_velo_to_cam.txt                R, T: velodyne -> camera 0 (unrectified)
    <date>/calib_cam_to_cam.txt                 R_rect_00, P_rect_0x

Following the devkit (convertOxtsToPose.m): a Mercator projection whose scale is the cosine of
the first packet's latitude, rotation R = Rz(yaw) Ry(pitch) Rx(roll), and the IMU pose of the
first frame as the world: x forward, y left, z up at the drive's start. A rectified camera's
pose is T_world_imu inv(T_cam_imu) with T_cam_imu = T_rect_cam0 T_cam0_velo T_velo_imu, where
T_rect_cam0 = R_rect_00 and camera x's offset from camera 0 is P_rect_0x[0, 3] / P_rect_0x[0, 0].
"""
from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from pathlib import Path

import numpy as np

from chadet_core.data.depth_io import write_text
from chadet_core.errors import DataError, UserInputError

#: Earth radius of the devkit's Mercator projection (metres).
EARTH_RADIUS = 6378137.0
OXTS_FIELDS = 30


def read_oxts_packet(path: Path) -> np.ndarray:
    """(30,) float64: one OXTS packet (the first line of the file)."""
    try:
        line = path.read_text().strip().splitlines()[0] if path.stat().st_size else ""
        values = np.array(line.split(), dtype=np.float64)
    except (OSError, UnicodeDecodeError) as exc:
        raise DataError(f"{path}: cannot read an OXTS packet ({exc})") from exc
    except ValueError as exc:
        raise DataError(f"{path}: line 1: an OXTS packet holds {OXTS_FIELDS} numbers, got non-numbers") from exc
    if values.size != OXTS_FIELDS or not np.isfinite(values[:6]).all():
        raise DataError(f"{path}: line 1: an OXTS packet holds {OXTS_FIELDS} finite numbers "
                        f"(lat lon alt roll pitch yaw ...), found {values.size}")
    if abs(values[0]) > 90 or abs(values[1]) > 180:
        raise DataError(f"{path}: line 1: latitude {values[0]} / longitude {values[1]} out of range")
    return values


def _calib_fields(path: Path) -> dict[str, tuple[int, str]]:
    """name -> (line number, text after the colon) of a `name: values` calibration file."""
    if not path.is_file():
        raise DataError(f"{path}: calibration file not found")
    try:
        lines = path.read_text().splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise DataError(f"{path}: cannot read as a text calibration file ({exc})") from exc
    fields = {}
    for number, line in enumerate(lines, start=1):
        name, colon, values = line.partition(":")
        if colon:
            fields[name.strip()] = (number, values)
    return fields


def _numbers(path: Path, fields: dict[str, tuple[int, str]], key: str, count: int) -> np.ndarray:
    if key not in fields:
        raise DataError(f"{path}: no '{key}:' line (expected {count} numbers)")
    number, text = fields[key]
    try:
        values = np.array(text.split(), dtype=np.float64)
    except ValueError as exc:
        raise DataError(f"{path}: line {number}: {key} must hold {count} numbers, got {text.strip()!r}") from exc
    if values.size != count or not np.isfinite(values).all():
        raise DataError(f"{path}: line {number}: {key} must hold {count} finite numbers, found {values.size}")
    return values


def read_rigid_calib(path: Path) -> np.ndarray:
    """(4, 4) transform from a `R: 9 numbers` / `T: 3 numbers` file (calib_imu_to_velo.txt,
    calib_velo_to_cam.txt); R must be a rotation."""
    fields = _calib_fields(path)
    T = np.eye(4)
    T[:3, :3] = _numbers(path, fields, "R", 9).reshape(3, 3)
    T[:3, 3] = _numbers(path, fields, "T", 3)
    if not np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-4) or np.linalg.det(T[:3, :3]) < 0:
        raise DataError(f"{path}: line {fields['R'][0]}: R is not a rotation matrix")
    return T


def rectified_camera_from_cam0(path: Path, camera_number: str) -> np.ndarray:
    """(4, 4) T_camx_cam0: R_rect_00, then camera x's baseline offset, from calib_cam_to_cam.txt."""
    fields = _calib_fields(path)
    T_rect = np.eye(4)
    T_rect[:3, :3] = _numbers(path, fields, "R_rect_00", 9).reshape(3, 3)
    P = _numbers(path, fields, f"P_rect_{camera_number}", 12).reshape(3, 4)
    offset = np.eye(4)
    offset[0, 3] = P[0, 3] / P[0, 0]
    return offset @ T_rect


def _rotation(roll: float, pitch: float, yaw: float) -> np.ndarray:
    cr, sr, cp, sp, cy, sy = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch), np.cos(yaw), np.sin(yaw)
    Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def mercator_metres(lat: float, lon: float, lat0: float) -> tuple[float, float]:
    """The devkit's Mercator: (x east, y north) metres of (lat, lon) degrees at scale cos(lat0)."""
    scale = np.cos(np.deg2rad(lat0))
    return (float(scale * np.deg2rad(lon) * EARTH_RADIUS),
            float(scale * EARTH_RADIUS * np.log(np.tan(np.deg2rad(90.0 + lat) / 2.0))))


def imu_poses(packets: np.ndarray) -> np.ndarray:
    """(N, 4, 4) IMU-to-world poses from (N, >= 6) packets, the first frame's IMU as the world."""
    lat0 = packets[0, 0]
    poses = np.tile(np.eye(4), (len(packets), 1, 1))
    for pose, (lat, lon, alt, roll, pitch, yaw) in zip(poses, packets[:, :6]):
        pose[:2, 3] = mercator_metres(lat, lon, lat0)
        pose[2, 3] = alt
        pose[:3, :3] = _rotation(roll, pitch, yaw)
    return np.linalg.inv(poses[0]) @ poses


def drive_camera_poses(drive_dir: Path, stems: Sequence[str], camera_number: str) -> dict[str, np.ndarray] | str:
    """Camera-to-world (4, 4) poses of the rectified camera for each frame stem, or why there
    are none (a one-line reason: missing oxts/ or calibration files). A malformed packet or
    calibration file raises DataError naming it."""
    oxts_dir = drive_dir / "oxts" / "data"
    date_dir = drive_dir.parent
    if not oxts_dir.is_dir():
        return f"no {oxts_dir} (GPS/IMU packets)"
    needed = [date_dir / name for name in ("calib_imu_to_velo.txt", "calib_velo_to_cam.txt", "calib_cam_to_cam.txt")]
    missing = [p for p in needed if not p.is_file()]
    if missing:
        return f"no {missing[0]}"
    packet_paths = [oxts_dir / f"{stem}.txt" for stem in stems]
    absent = [p for p in packet_paths if not p.is_file()]
    if absent:
        return f"no OXTS packet {absent[0]}"
    T_velo_imu = read_rigid_calib(needed[0])
    T_cam0_velo = read_rigid_calib(needed[1])
    T_cam_imu = rectified_camera_from_cam0(needed[2], camera_number) @ T_cam0_velo @ T_velo_imu
    # The first packet of the drive anchors the projection, whichever frames are asked for.
    first = sorted(oxts_dir.glob("*.txt"))[0]
    packets = np.stack([read_oxts_packet(first)] + [read_oxts_packet(p) for p in packet_paths])
    poses = imu_poses(packets)[1:] @ np.linalg.inv(T_cam_imu)
    return dict(zip(stems, poses))


def roll_pitch_yaw(R: np.ndarray) -> tuple[float, float, float]:
    """Inverse of `_rotation`: the devkit's angles of R = Rz(yaw) Ry(pitch) Rx(roll), with
    |pitch| < 90 degrees (a vehicle's IMU is never vertical)."""
    pitch = float(np.arcsin(np.clip(-R[2, 0], -1.0, 1.0)))
    return float(np.arctan2(R[2, 1], R[2, 2])), pitch, float(np.arctan2(R[1, 0], R[0, 0]))


#: The rig `write_drive_poses` writes, after KITTI's: the IMU 0.81 m behind and 0.8 m below the
#: LiDAR with the same axes (x forward, y left, z up); camera 0 (x right, y down, z forward)
#: 0.27 m ahead of the LiDAR and 8 cm above it.
RIG_VELO_FROM_IMU = np.array([[1.0, 0, 0, -0.81], [0, 1, 0, 0.32], [0, 0, 1, -0.80], [0, 0, 0, 1]])
RIG_CAM0_FROM_VELO = np.array([[0.0, -1, 0, 0.0], [0, 0, -1, -0.08], [1, 0, 0, -0.27], [0, 0, 0, 1]])
#: Where written drives are on the globe: Karlsruhe, where KITTI was recorded.
RIG_ORIGIN = (49.011, 8.4169, 110.0)


def _differs(path: Path, values: np.ndarray, read: Callable[[Path], np.ndarray]) -> bool:
    """Whether an existing `path` holds other values than `values` (to 1e-7) or cannot be read."""
    try:
        return not np.allclose(read(path), values, rtol=0.0, atol=1e-7)
    except DataError:
        return True


def write_drive_poses(drive_dir: Path, camera_poses: Sequence[np.ndarray], camera_number: str,
                      overwrite: bool = False) -> None:
    """Write `oxts/data/<i>.txt` for frame ids 0..n-1 and the date's `calib_imu_to_velo.txt` /
    `calib_velo_to_cam.txt` (the `RIG_*` mounting) so that `drive_camera_poses` gives back
    `camera_poses` relative to the first frame's IMU.

    Args:
        drive_dir: `<date>/<date>_drive_<n>_sync`; the date folder must already hold the
            `calib_cam_to_cam.txt` of the camera (its R_rect_00 and P_rect place the camera).
        camera_poses: (4, 4) camera-to-world of each frame in a world with z up (x east,
            y north: the synthetic worlds' convention), so that the IMU stays near level.
        camera_number: "02" or "03", the camera whose poses these are.
        overwrite: replace packets and calibration files that say something else; without
            it they are refused (a real drive's files are never replaced).
    """
    date_dir = drive_dir.parent
    T_cam_imu = (rectified_camera_from_cam0(date_dir / "calib_cam_to_cam.txt", camera_number)
                 @ RIG_CAM0_FROM_VELO @ RIG_VELO_FROM_IMU)
    files = [(date_dir / "calib_imu_to_velo.txt", format_rigid_calib(RIG_VELO_FROM_IMU), RIG_VELO_FROM_IMU,
              read_rigid_calib),
             (date_dir / "calib_velo_to_cam.txt", format_rigid_calib(RIG_CAM0_FROM_VELO, ["delta_f: 0 0", "delta_c: 0 0"]),
              RIG_CAM0_FROM_VELO, read_rigid_calib)]
    lat0, lon0, alt0 = RIG_ORIGIN
    origin = np.array(mercator_metres(lat0, lon0, lat0))
    imu = [np.asarray(pose, dtype=np.float64) @ T_cam_imu for pose in camera_poses]
    first = imu[0][:3, 3]
    for i, T_world_imu in enumerate(imu):
        # The first packet sits exactly at the origin: its latitude is the projection's scale.
        x, y = origin + T_world_imu[:2, 3] - first[:2]
        lat, lon = latlon_from_metres(x, y, lat0)
        packet = np.array([lat, lon, alt0 + T_world_imu[2, 3] - first[2], *roll_pitch_yaw(T_world_imu[:3, :3])])
        files.append((drive_dir / "oxts" / "data" / f"{i:010d}.txt", format_oxts_packet(*packet) + "\n", packet,
                      lambda path: read_oxts_packet(path)[:6]))
    # All checked before any is written: a conflict leaves the folder as it was. The same values
    # again (the other camera of the same frames) are no conflict.
    if not overwrite:
        for path, _, values, read in files:
            if path.exists() and _differs(path, values, read):
                raise UserInputError(f"{path}: exists with other values than these frames' poses give "
                                     f"(pass overwrite=True to replace it)")
    for path, text, _, _ in files:
        write_text(path, text)


def format_oxts_packet(lat: float, lon: float, alt: float, roll: float, pitch: float, yaw: float) -> str:
    """One packet line in the devkit's format: the six pose fields, then 24 others (velocities,
    accelerations, rates, accuracies and status), here zeros and plausible status values."""
    rest = [0.0] * 17 + [0.05, 0.02, 4, 10, 4, 4, 6]
    return " ".join(f"{v:.12g}" for v in (lat, lon, alt, roll, pitch, yaw, *rest))


def format_rigid_calib(T: np.ndarray, extra: Iterable[str] = ()) -> str:
    """A calib_imu_to_velo.txt / calib_velo_to_cam.txt body for transform `T`."""
    lines = ["calib_time: 25-May-2012 16:47:16",
             "R: " + " ".join(f"{v:.9e}" for v in T[:3, :3].ravel()),
             "T: " + " ".join(f"{v:.9e}" for v in T[:3, 3]), *extra]
    return "\n".join(lines) + "\n"


def latlon_from_metres(x: float, y: float, lat0: float) -> tuple[float, float]:
    """Inverse of the devkit's Mercator: (lat, lon) in degrees of a point x east, y north of the
    equator / meridian at the projection scale cos(lat0) (for writing test drives)."""
    scale = np.cos(np.deg2rad(lat0))
    lon = np.rad2deg(x / (scale * EARTH_RADIUS))
    lat = np.rad2deg(2.0 * np.arctan(np.exp(y / (scale * EARTH_RADIUS)))) - 90.0
    return float(lat), float(lon)
