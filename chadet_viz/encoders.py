"""Image encodings for the recording: depth and error maps as uint16 PNG, RGB as JPEG, small
class images as PNG, block means of float maps. Pure functions of arrays, so the logger can run them in threads."""
from __future__ import annotations

import cv2
import numpy as np
import rerun as rr

from chadet_core.errors import UserInputError

_JPEG_QUALITY = 85
# zlib level 1 with run-length matching: 2-4x faster than the default on 16-bit depth, and as
# small (the low bytes of a depth map are noise that longer matches do not find anyway). The
# Paeth row filter alone: on depth maps libpng's per-row choice picks it anyway, after trying
# every filter on every row (docs/experiments.md). Older OpenCV builds have no filter option.
_PNG_OPTIONS = [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_RLE]
if hasattr(cv2, "IMWRITE_PNG_FILTER"):
    _PNG_OPTIONS += [cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_PAETH]


def to_uint16(values: np.ndarray, scale: float) -> np.ndarray:
    """round(values * scale), saturated to uint16; NaN -> 0. In place on one temporary: this
    runs on several full-size maps a frame."""
    scaled = np.multiply(values, scale, dtype=np.float32)
    np.nan_to_num(scaled, copy=False, nan=0.0, posinf=65535.0, neginf=0.0)
    np.clip(scaled, 0.0, 65535.0, out=scaled)
    scaled += 0.5
    return scaled.astype(np.uint16)


def pooled(values: np.ndarray, factor: int) -> np.ndarray:
    """(h, w) float map -> (h // factor, w // factor) means of factor x factor blocks (a ragged
    last row / column is dropped); factor 1 returns the map itself."""
    if factor == 1:
        return values
    h, w = values.shape[0] // factor * factor, values.shape[1] // factor * factor
    # OpenCV's area resize at an integer factor is the block mean, many times faster than
    # NumPy's reshape-and-mean on the dozen maps a frame (docs/experiments.md).
    block = np.ascontiguousarray(values[:h, :w], dtype=np.float32)
    return cv2.resize(block, (w // factor, h // factor), interpolation=cv2.INTER_AREA)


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
