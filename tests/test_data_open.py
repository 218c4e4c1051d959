"""`open_reader`: one entry point that dispatches to every dataset's reader."""
from __future__ import annotations

import h5py
import numpy as np
import pytest

from chadet_core.data.depth_io import write_depth_png, write_rgb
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
