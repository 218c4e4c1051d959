"""The torch Dataset over readers, and `open_reader` dispatch."""
from __future__ import annotations

from dataclasses import replace

import h5py
import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from chadet_core.data.dataset import DepthCompletionDataset
from chadet_core.data.depth_io import write_depth_png, write_rgb
from chadet_core.data.folder import FolderReader
from chadet_core.data.kitti import write_kitti_drive
from chadet_core.data.nyuv2 import NyuH5Reader, NyuLabeledReader
from chadet_core.data.open import open_reader
from chadet_core.data.void import write_void_sequence
from chadet_core.errors import DataError


@pytest.fixture
def folder(tmp_path, make_frames):
    """Four 48x64 frames; only the first two have ground truth."""
    frames = make_frames(4, height=48, width=64)
    for i, frame in enumerate(frames):
        write_rgb(tmp_path / "image" / f"{i:03d}.png", frame.rgb)
        write_depth_png(tmp_path / "sparse_depth" / f"{i:03d}.png", frame.sparse_depth)
        if i < 2:
            write_depth_png(tmp_path / "ground_truth" / f"{i:03d}.png", frame.gt_depth)
    np.savetxt(tmp_path / "K.txt", frames[0].K)
    return tmp_path, frames


def test_items_are_tensors_in_the_documented_layout(folder):
    root, frames = folder
    item = DepthCompletionDataset(FolderReader(root))[0]
    assert item["image"].shape == (3, 48, 64) and item["image"].dtype == torch.float32
    np.testing.assert_allclose(item["image"].permute(1, 2, 0).numpy(), frames[0].rgb / 255.0, atol=1e-6)
    assert item["sparse"].shape == (1, 48, 64)
    np.testing.assert_array_equal(item["sparse"][0].numpy(), frames[0].sparse_depth)
    assert item["K"].dtype == torch.float32 and item["K"].shape == (3, 3)
    np.testing.assert_array_equal(item["gt"][0].numpy(), frames[0].gt_depth)
    assert item["has_gt"].item() is True and "neighbours" not in item
    assert item["name"] == f"folder/{root.name}/000" and item["index"] == 0


def test_missing_ground_truth_is_zeros_and_a_flag_and_batches_collate(folder):
    root, _ = folder
    batch = next(iter(DataLoader(DepthCompletionDataset(FolderReader(root)), batch_size=4)))
    assert batch["image"].shape == (4, 3, 48, 64) and batch["gt"].shape == (4, 1, 48, 64)
    assert batch["has_gt"].tolist() == [True, True, False, False]
    assert not batch["gt"][2:].any()
    assert batch["index"].tolist() == [0, 1, 2, 3] and len(batch["name"]) == 4


def test_neighbour_images(folder):
    root, frames = folder
    item = DepthCompletionDataset(FolderReader(root, with_neighbours=True))[0]
    assert item["neighbours"].shape == (2, 3, 48, 64)
    np.testing.assert_allclose(item["neighbours"][1].permute(1, 2, 0).numpy(), frames[2].rgb / 255.0, atol=1e-6)


def test_center_crop_adjusts_K(folder):
    root, frames = folder
    item = DepthCompletionDataset(FolderReader(root), crop=(32, 48))[0]
    assert item["image"].shape == (3, 32, 48)
    np.testing.assert_allclose(item["K"][:2, 2].numpy(), frames[0].K[:2, 2] - [8, 8], rtol=1e-6)
    np.testing.assert_array_equal(item["sparse"][0].numpy(), frames[0].sparse_depth[8:40, 8:56])


def test_random_crop_is_seeded_and_consistent_with_K(folder):
    root, frames = folder
    dataset = DepthCompletionDataset(FolderReader(root, with_neighbours=True), crop=(16, 16), random_crop=True, seed=3)

    def window(item):
        # The crop's top-left corner, recovered from how far the principal point moved.
        left, top = np.rint(frames[1].K[:2, 2] - item["K"][:2, 2].numpy()).astype(int)
        return top, left

    first = dataset[0]
    top, left = window(first)
    np.testing.assert_array_equal(first["sparse"][0].numpy(), frames[1].sparse_depth[top:top + 16, left:left + 16])
    np.testing.assert_allclose(first["neighbours"][0].permute(1, 2, 0).numpy(),
                               frames[0].rgb[top:top + 16, left:left + 16] / 255.0, atol=1e-6)
    assert window(dataset[0]) == (top, left)
    windows = set()
    for epoch in range(6):
        dataset.set_epoch(epoch)
        windows.add(window(dataset[0]))
    assert len(windows) > 1


def test_augment_hook_and_crop_errors(folder):
    root, _ = folder

    def drop_sparse(frame, rng):
        assert isinstance(rng, np.random.Generator)
        return replace(frame, sparse_depth=np.zeros_like(frame.sparse_depth))

    assert not DepthCompletionDataset(FolderReader(root), augment=drop_sparse)[1]["sparse"].any()
    with pytest.raises(DataError, match="smaller than the 64x64 crop"):
        DepthCompletionDataset(FolderReader(root), crop=(64, 64))[0]


# ---- open_reader ------------------------------------------------------------------------------


def test_open_reader_dispatches_every_dataset(tmp_path, folder, make_frames):
    root, _ = folder
    assert open_reader("folder", root).frame_names == ["000", "001", "002", "003"]
    assert len(open_reader("folder", root.parent, root.name, with_neighbours=True)) == 2

    write_kitti_drive(tmp_path / "kitti", make_frames(12))
    kitti = open_reader("kitti", tmp_path / "kitti", "0005", crop=None)
    assert kitti.frame_names == ["0000000005", "0000000006"]

    write_void_sequence(tmp_path / "void", "room", make_frames(3, height=48, width=64, pose=True), density=500)
    assert len(open_reader("void", tmp_path / "void", density=500)) == 3
    assert open_reader("void", tmp_path / "void", "room", density=500).sequence == "void_500/room"

    with h5py.File(tmp_path / "nyu.mat", "w") as file:
        file["images"] = np.zeros((2, 3, 64, 48), np.uint8)
        file["depths"] = np.ones((2, 64, 48), np.float32)
    nyu = open_reader("nyuv2", tmp_path / "nyu.mat", "all", num_points=10)
    assert isinstance(nyu, NyuLabeledReader) and len(nyu) == 2
    (tmp_path / "h5" / "val").mkdir(parents=True)
    with h5py.File(tmp_path / "h5" / "val" / "00001.h5", "w") as file:
        file["rgb"] = np.zeros((3, 48, 64), np.uint8)
        file["depth"] = np.ones((48, 64), np.float32)
    assert isinstance(open_reader("nyuv2", tmp_path / "h5", "val"), NyuH5Reader)


def test_open_reader_errors_list_the_choices(tmp_path, folder):
    root, _ = folder
    with pytest.raises(DataError, match="unknown dataset 'kitty': expected one of kitti, kitti-val-selection"):
        open_reader("kitty", root)
    with pytest.raises(DataError, match="folder: unknown option\\(s\\) crop; accepted: with_neighbours"):
        open_reader("folder", root, crop=(1, 1))
    with pytest.raises(DataError, match="sequence folder not found; folders found: ground_truth, image, sparse_depth"):
        open_reader("folder", root, "seq_9")
    with pytest.raises(DataError, match="nyu.mat: not found \\(expected the labeled .mat file or a folder of .h5"):
        open_reader("nyuv2", tmp_path / "nyu.mat")
