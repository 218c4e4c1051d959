"""Training augmentation against the synthetic world's look and sensor: photometric changes of
the network's input image, and sparse-point dropout that varies the input density.

Only the network's input is augmented: the photometric loss compares the un-augmented frames,
as in monodepth2, so a colour change cannot be explained by depth.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class PhotometricAugment:
    """Random brightness, contrast, saturation, per-channel gain, gamma, blur and sensor noise.

    Attributes are the ranges sampled uniformly per image (factors around 1); blur and noise are
    applied with `blur_probability` and always respectively (sigma drawn from its range).
    """

    brightness: tuple[float, float] = (0.6, 1.4)
    contrast: tuple[float, float] = (0.6, 1.4)
    saturation: tuple[float, float] = (0.4, 1.5)
    channel_gain: tuple[float, float] = (0.85, 1.15)
    gamma: tuple[float, float] = (0.7, 1.4)
    blur_probability: float = 0.3
    blur_sigma: tuple[float, float] = (0.4, 1.5)
    noise_sigma: tuple[float, float] = (0.0, 0.04)

    def __call__(self, image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """(3, H, W) float32 in [0, 1] -> the same, augmented (a new array)."""
        x = image * rng.uniform(*self.brightness)
        mean = x.mean()
        x = (x - mean) * rng.uniform(*self.contrast) + mean
        grey = x.mean(axis=0, keepdims=True)
        x = (x - grey) * rng.uniform(*self.saturation) + grey
        x = x * rng.uniform(*self.channel_gain, size=(3, 1, 1))
        x = np.clip(x, 0.0, 1.0) ** rng.uniform(*self.gamma)
        if rng.random() < self.blur_probability:
            sigma = rng.uniform(*self.blur_sigma)
            x = np.stack([cv2.GaussianBlur(c, (0, 0), sigma) for c in x])
        x = x + rng.normal(0.0, rng.uniform(*self.noise_sigma), size=x.shape)
        return np.clip(x, 0.0, 1.0).astype(np.float32)


def drop_points(sparse: np.ndarray, keep: float, rng: np.random.Generator) -> np.ndarray:
    """`sparse` with each point kept with probability `keep` (a new array).

    Shapes: (1, H, W) metres, 0 = no point.
    """
    return np.where(rng.random(sparse.shape) < keep, sparse, 0.0).astype(np.float32)


def split_points(sparse: np.ndarray, hidden_fraction: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(visible, hidden): each point goes to `hidden` with probability `hidden_fraction`. The
    network sees `visible`; the hidden-point loss checks its prediction where `hidden` has depth.
    At least one point stays visible whenever `sparse` has one (an empty input is an error).

    Shapes: (1, H, W) metres -> two (1, H, W).
    """
    hide = (rng.random(sparse.shape) < hidden_fraction) & (sparse > 0)
    if hide.sum() == (sparse > 0).sum() and hide.any():
        hide.flat[np.flatnonzero(hide)[0]] = False
    return np.where(hide, 0.0, sparse).astype(np.float32), np.where(hide, sparse, 0.0).astype(np.float32)
