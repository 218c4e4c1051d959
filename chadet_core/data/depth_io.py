"""Reading and writing the image files every dataset uses, with errors that name the file.

Depth PNGs follow the KITTI / VOID convention: uint16, metres = value / 256, 0 = missing.
"""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from chadet_core.atomic import atomic_write
from chadet_core.errors import DataError, UserInputError

DEPTH_PNG_SCALE = 256.0
_MAX_PNG_DEPTH = 65535 / DEPTH_PNG_SCALE


def _require_file(path: Path, what: str) -> None:
    if not path.is_file():
        raise DataError(f"{path}: {what} not found")


_JPEG_START, _JPEG_END = b"\xff\xd8", b"\xff\xd9"


def read_rgb(path: str | Path) -> np.ndarray:
    """(H, W, 3) uint8 RGB from a PNG or JPEG."""
    path = Path(path)
    _require_file(path, "RGB image")
    data = np.fromfile(path, dtype=np.uint8)
    # OpenCV decodes a truncated JPEG without an error, greying the missing rows: insist on the
    # end-of-image marker (some writers pad after it).
    if data[:2].tobytes() == _JPEG_START and _JPEG_END not in data[-64:].tobytes():
        raise DataError(f"{path}: truncated JPEG (no end-of-image marker)")
    image = cv2.imdecode(data, cv2.IMREAD_COLOR) if data.size else None
    if image is None:
        raise DataError(f"{path}: cannot decode as an image (corrupt or truncated?)")
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def read_depth_png(path: str | Path) -> np.ndarray:
    """(H, W) float32 metres from a uint16 PNG (value / 256; 0 = missing)."""
    path = Path(path)
    _require_file(path, "depth PNG")
    raw = cv2.imread(str(path), cv2.IMREAD_ANYDEPTH | cv2.IMREAD_UNCHANGED)
    if raw is None:
        raise DataError(f"{path}: cannot decode as a PNG (corrupt or truncated?)")
    if raw.ndim != 2:
        raise DataError(f"{path}: expected a single-channel uint16 depth PNG, got {raw.ndim} dims {raw.shape}")
    if raw.dtype != np.uint16:
        raise DataError(f"{path}: expected a uint16 depth PNG (metres x 256), got {raw.dtype}")
    return raw.astype(np.float32) / DEPTH_PNG_SCALE


def read_depth_npy(path: str | Path) -> np.ndarray:
    """(H, W) float32 metres from a .npy file; NaN/inf/negative values are errors."""
    path = Path(path)
    _require_file(path, "depth .npy")
    try:
        depth = np.load(path, allow_pickle=False)
    except (ValueError, OSError) as exc:
        raise DataError(f"{path}: cannot read as a numpy array ({exc})") from exc
    depth = np.squeeze(depth)
    if depth.ndim != 2:
        raise DataError(f"{path}: expected an HxW depth array in metres, got shape {depth.shape}")
    if not np.issubdtype(depth.dtype, np.floating) and not np.issubdtype(depth.dtype, np.integer):
        raise DataError(f"{path}: expected a numeric depth array, got {depth.dtype}")
    depth = depth.astype(np.float32)
    if not np.isfinite(depth).all():
        raise DataError(f"{path}: depth contains NaN or inf (use 0 for missing points)")
    if (depth < 0).any():
        raise DataError(f"{path}: depth contains negative values (expected metres, 0 = missing)")
    return depth


def read_depth(path: str | Path) -> np.ndarray:
    """Depth in metres from a uint16 PNG or a .npy file, by extension."""
    path = Path(path)
    if path.suffix.lower() == ".npy":
        return read_depth_npy(path)
    return read_depth_png(path)


def write_depth_png(path: str | Path, depth: np.ndarray) -> None:
    """Write metres as a uint16 PNG (x 256), atomically. Depth beyond 255.99 m is an error."""
    path = Path(path)
    depth = np.asarray(depth, dtype=np.float32)
    if depth.ndim != 2 or not np.isfinite(depth).all() or (depth < 0).any():
        raise UserInputError(f"{path}: depth to write must be finite, non-negative HxW metres")
    if depth.max(initial=0.0) > _MAX_PNG_DEPTH:
        raise UserInputError(f"{path}: depth {depth.max():.1f} m exceeds the uint16/256 PNG range")
    raw = np.round(depth * DEPTH_PNG_SCALE).astype(np.uint16)

    atomic_write(path, lambda tmp: Path(tmp).write_bytes(_encode(path, raw)), overwrite=True)


def write_rgb(path: str | Path, rgb: np.ndarray) -> None:
    """Write (H, W, 3) uint8 RGB as PNG or JPEG (by extension), atomically."""
    path = Path(path)

    atomic_write(path, lambda tmp: Path(tmp).write_bytes(_encode(path, cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))),
                 overwrite=True)


def _encode(path: Path, image: np.ndarray) -> bytes:
    """The image file's bytes, in the format `path`'s extension names. Encoded in memory and
    written by Python, so a failed write is the OSError it is (cv2.imwrite only says False, and
    deletes the file)."""
    ok, encoded = cv2.imencode(path.suffix, image)
    if not ok:
        raise UserInputError(f"{path}: cv2 cannot encode a {image.dtype} image of shape {image.shape} as {path.suffix}")
    return encoded.tobytes()


def read_matrix_txt(path: str | Path, shape: tuple[int, int], what: str) -> np.ndarray:
    """A whitespace-separated numeric matrix (e.g. K.txt as 3x3 or 9 numbers) reshaped to `shape`."""
    path = Path(path)
    _require_file(path, what)
    try:
        values = np.array(path.read_text().split(), dtype=np.float64)
    except ValueError as exc:
        raise DataError(f"{path}: {what} must contain only numbers") from exc
    if values.size != shape[0] * shape[1]:
        raise DataError(f"{path}: {what} must hold {shape[0]}x{shape[1]} numbers, found {values.size}")
    if not np.isfinite(values).all():
        raise DataError(f"{path}: {what} contains NaN or inf")
    return values.reshape(shape)


def write_text(path: str | Path, text: str) -> None:
    """Write a text file (calibration, K.txt, split lists) atomically, creating parent folders."""
    path = Path(path)
    atomic_write(path, lambda tmp: Path(tmp).write_text(text), overwrite=True)


def read_mask_png(path: str | Path) -> np.ndarray:
    """(H, W) bool from a single-channel 8- or 16-bit PNG: True where the value is non-zero."""
    path = Path(path)
    _require_file(path, "validity-map PNG")
    raw = cv2.imread(str(path), cv2.IMREAD_ANYDEPTH | cv2.IMREAD_UNCHANGED)
    if raw is None:
        raise DataError(f"{path}: cannot decode as a PNG (corrupt or truncated?)")
    if raw.ndim != 2:
        raise DataError(f"{path}: expected a single-channel validity map, got shape {raw.shape}")
    return raw > 0
