"""Image encodings for the recording: depth as uint16 PNG, colour maps and error maps as JPEG,
small class images as PNG. Pure functions of arrays, so the logger can run them in threads."""
from __future__ import annotations

import cv2
import numpy as np
import rerun as rr

from chadet_core.errors import UserInputError

_JPEG_QUALITY = 85
# zlib level 1 with run-length matching: 2-4x faster than the default on 16-bit depth, and as
# small (the low bytes of a depth map are noise that longer matches do not find anyway).
_PNG_OPTIONS = [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_RLE]


def to_uint16(values: np.ndarray, scale: float) -> np.ndarray:
    """round(values * scale), saturated to uint16; NaN -> 0. In place on one temporary: this
    runs on several full-size maps a frame."""
    scaled = np.multiply(values, scale, dtype=np.float32)
    np.nan_to_num(scaled, copy=False, nan=0.0, posinf=65535.0, neginf=0.0)
    np.clip(scaled, 0.0, 65535.0, out=scaled)
    scaled += 0.5
    return scaled.astype(np.uint16)


def colormapped(values: np.ndarray) -> rr.EncodedImage:
    """[0, 1] values as a viridis JPEG (rr.Image has no colormap; raw maps would be grey)."""
    levels = cv2.convertScaleAbs(values.astype(np.float32, copy=False), alpha=255.0)  # rounds, saturates
    return rr.EncodedImage(contents=jpeg(cv2.applyColorMap(levels, cv2.COLORMAP_VIRIDIS)), media_type="image/jpeg")


def diverging_lut() -> np.ndarray:
    """(256, 1, 3) BGR lookup table, blue - white - red."""
    t = np.linspace(-1.0, 1.0, 256)
    red = np.where(t < 0, 1.0 + t, 1.0)
    blue = np.where(t > 0, 1.0 - t, 1.0)
    green = 1.0 - np.abs(t)
    return (np.stack([blue, green, red], axis=1)[:, None, :] * 255.0 + 0.5).astype(np.uint8)


def encoded_jpeg(bgr: np.ndarray) -> rr.EncodedImage:
    return rr.EncodedImage(contents=jpeg(bgr), media_type="image/jpeg")


def encoded_png(image: np.ndarray) -> rr.EncodedImage:
    return rr.EncodedImage(contents=png(image), media_type="image/png")


def jpeg(bgr: np.ndarray) -> bytes:
    ok, data = cv2.imencode(".jpg", np.ascontiguousarray(bgr), [cv2.IMWRITE_JPEG_QUALITY, _JPEG_QUALITY])
    if not ok:
        raise UserInputError(f"cannot JPEG-encode an image of shape {bgr.shape}")
    return data.tobytes()


def png(image: np.ndarray) -> bytes:
    ok, data = cv2.imencode(".png", image, _PNG_OPTIONS)
    if not ok:
        raise UserInputError(f"cannot PNG-encode an image of shape {image.shape} {image.dtype}")
    return data.tobytes()
