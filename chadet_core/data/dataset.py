"""A torch `Dataset` over any reader, for training and evaluation."""
from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch
from torch.utils.data import Dataset

from chadet_core.data.base import Reader
from chadet_core.data.frame import Frame
from chadet_core.errors import DataError

#: An augmentation: gets the (cropped) frame and the sample's seeded generator, returns a frame.
Augment = Callable[[Frame, np.random.Generator], Frame]


def _image(rgb: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(rgb.transpose(2, 0, 1))).float().div_(255.0)


def _depth(depth: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(depth, dtype=np.float32))[None]


class DepthCompletionDataset(Dataset):
    """Frames of `reader` as tensors.

    Each item is a dict:
        image (3, H, W) float32 in [0, 1]; sparse (1, H, W) float32 metres (0 = none);
        K (3, 3) float32 of the (cropped) image; gt (1, H, W) float32 metres, zeros when the frame
        has none, with has_gt (bool tensor) saying which; neighbours (2, 3, H, W) images at t-1,
        t+1 when the reader has `with_neighbours`; index (int) into the reader; name (str).

    Args:
        reader: any `Reader`.
        crop: (height, width) window, K adjusted; centred unless `random_crop`.
        random_crop: place the window at random (training).
        seed: with the epoch and the index, seeds each item's generator (crop position and
            `augment`), so a run can be repeated exactly whatever the worker count.
        augment: optional `Augment` applied after cropping.
    """

    def __init__(self, reader: Reader, *, crop: tuple[int, int] | None = None, random_crop: bool = False,
                 seed: int = 0, augment: Augment | None = None) -> None:
        self.reader, self.crop, self.random_crop, self.seed, self.augment = reader, crop, random_crop, seed, augment
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        """New random crops / augmentations each epoch (call before creating the epoch's iterator)."""
        self.epoch = epoch

    def __len__(self) -> int:
        return len(self.reader)

    def __getitem__(self, index: int) -> dict[str, torch.Tensor | int | str]:
        frame = self.reader[index]
        rng = np.random.default_rng((self.seed, self.epoch, index))
        if self.crop is not None:
            frame = self._crop(frame, rng)
        if self.augment is not None:
            frame = self.augment(frame, rng)
        has_gt = frame.gt_depth is not None
        item: dict[str, torch.Tensor | int | str] = {
            "image": _image(frame.rgb),
            "sparse": _depth(frame.sparse_depth),
            "K": torch.from_numpy(frame.K.astype(np.float32)),
            "gt": _depth(frame.gt_depth) if has_gt else torch.zeros((1, *frame.size)),
            "has_gt": torch.tensor(has_gt),
            "index": index,
            "name": str(frame.id),
        }
        if frame.neighbours:
            item["neighbours"] = torch.stack([_image(n.rgb) for n in frame.neighbours])
        return item

    def _crop(self, frame: Frame, rng: np.random.Generator) -> Frame:
        height, width = self.crop
        h, w = frame.size
        if height > h or width > w:
            raise DataError(f"{frame.id}: frame is {h}x{w}, smaller than the {height}x{width} crop")
        if not self.random_crop:
            return frame.crop_center(height, width)
        return frame.crop(int(rng.integers(0, h - height + 1)), int(rng.integers(0, w - width + 1)), height, width)
