"""NYUv2 readers (labeled .mat as HDF5, .h5 folders) and sparse sampling."""
from __future__ import annotations

import h5py
import numpy as np
import pytest

from chadet_core.data.nyuv2 import NYU_CROP, NYU_K, NyuH5Reader, NyuLabeledReader, split_indices
from chadet_core.data.sparse_sampling import sample_sparse
from chadet_core.errors import DataError


def _scene(n: int, height: int, width: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(n, H, W, 3) uint8 images and (n, H, W) metres: textured, with a hole of invalid depth."""
    rng = np.random.default_rng(seed)
    rgb = rng.integers(0, 256, (n, height, width, 3), dtype=np.uint8)
    depth = rng.uniform(0.5, 9.0, (n, height, width)).astype(np.float32)
    depth[:, :4, :4] = 0
    return rgb, depth


def _write_labeled(path, rgb, depth) -> None:
    """As MATLAB v7.3 stores them: axes reversed (column-major)."""
    with h5py.File(path, "w") as file:
        file["images"] = rgb.transpose(0, 3, 2, 1)
        file["depths"] = depth.transpose(0, 2, 1)


def test_standard_test_split():
    test, train = split_indices("test"), split_indices("train")
    assert len(test) == 654 and len(set(test)) == 654 and len(train) == 795
    assert np.all(np.diff(test) > 0) and test[0] == 0 and test[-1] == 1448
    assert list(test[:6]) == [0, 1, 8, 13, 14, 15]
    assert not set(test) & set(train) and len(split_indices("all")) == 1449
    with pytest.raises(DataError, match="split 'val'"):
        split_indices("val")


def test_labeled_mat_is_transposed_back_and_sampled(tmp_path):
    rgb, depth = _scene(3, 48, 64)
    _write_labeled(tmp_path / "nyu.mat", rgb, depth)
    reader = NyuLabeledReader(tmp_path / "nyu.mat", split="all", num_points=200)
    assert len(reader) == 3 and reader.frame_names == ["00000", "00001", "00002"]
    frame = reader[1]
    np.testing.assert_array_equal(frame.rgb, rgb[1])
    np.testing.assert_array_equal(frame.gt_depth, depth[1])
    scale = np.diag([64 / 640, 48 / 480, 1.0])
    np.testing.assert_allclose(frame.K, scale @ NYU_K)
    points = frame.sparse_depth > 0
    assert points.sum() == 200
    np.testing.assert_array_equal(frame.sparse_depth[points], depth[1][points])
    again = NyuLabeledReader(tmp_path / "nyu.mat", split="all", num_points=200)[1]
    np.testing.assert_array_equal(again.sparse_depth, frame.sparse_depth)
    uniform = NyuLabeledReader(tmp_path / "nyu.mat", split="all", num_points=200, sampling="uniform")
    assert (uniform[0].sparse_depth > 0).sum() == 200
    assert not np.array_equal(uniform[0].sparse_depth, uniform[1].sparse_depth)


def test_test_split_picks_the_listed_frames(tmp_path):
    n = 1449
    rgb = np.broadcast_to((np.arange(n) % 256).astype(np.uint8)[:, None, None, None], (n, 6, 8, 3))
    depth = np.broadcast_to((1 + np.arange(n) / 1000).astype(np.float32)[:, None, None], (n, 6, 8))
    _write_labeled(tmp_path / "nyu.mat", np.ascontiguousarray(rgb), np.ascontiguousarray(depth))
    reader = NyuLabeledReader(tmp_path / "nyu.mat", num_points=5)
    assert len(reader) == 654 and reader.frame_names[:3] == ["00000", "00001", "00008"]
    frame = reader[2]
    assert frame.rgb.max() == 8 and frame.gt_depth.max() == pytest.approx(1.008)
    assert len(NyuLabeledReader(tmp_path / "nyu.mat", split="train")) == 795


def test_crop_to_416x576_shifts_principal_point(tmp_path):
    rgb, depth = _scene(1, 480, 640)
    _write_labeled(tmp_path / "nyu.mat", rgb, depth)
    frame = NyuLabeledReader(tmp_path / "nyu.mat", split="all", crop=NYU_CROP)[0]
    assert frame.size == NYU_CROP
    np.testing.assert_allclose(frame.K[:2, 2], NYU_K[:2, 2] - 32)
    np.testing.assert_array_equal(frame.rgb, rgb[0, 32:448, 32:608])
    assert (frame.sparse_depth > 0).sum() == 1500


def test_h5_folder(tmp_path):
    rgb, depth = _scene(2, 48, 64, seed=3)
    for i, name in enumerate(("bathroom_0001/00001.h5", "kitchen_0002/00007.h5")):
        (tmp_path / name).parent.mkdir(exist_ok=True)
        with h5py.File(tmp_path / name, "w") as file:
            file["rgb"] = rgb[i].transpose(2, 0, 1)
            file["depth"] = depth[i]
    reader = NyuH5Reader(tmp_path, num_points=100)
    assert reader.frame_names == ["bathroom_0001/00001", "kitchen_0002/00007"]
    frame = reader[1]
    np.testing.assert_array_equal(frame.rgb, rgb[1])
    np.testing.assert_array_equal(frame.gt_depth, depth[1])
    assert (frame.sparse_depth > 0).sum() == 100


# ---- bad input ------------------------------------------------------------------------------


def test_bad_labeled_files(tmp_path):
    (tmp_path / "old.mat").write_bytes(b"MATLAB 5.0 MAT-file" + bytes(200))
    with pytest.raises(DataError, match="old.mat: cannot open as HDF5"):
        NyuLabeledReader(tmp_path / "old.mat")
    with pytest.raises(DataError, match="missing.mat: NYUv2 labeled .mat not found"):
        NyuLabeledReader(tmp_path / "missing.mat")
    rgb, depth = _scene(2, 12, 16)
    with h5py.File(tmp_path / "nodepth.mat", "w") as file:
        file["images"] = rgb.transpose(0, 3, 2, 1)
        file["rawDepths"] = depth.transpose(0, 2, 1)
    with pytest.raises(DataError, match="no 'depths' array \\(keys: images, rawDepths\\)"):
        NyuLabeledReader(tmp_path / "nodepth.mat")
    with h5py.File(tmp_path / "mismatch.mat", "w") as file:
        file["images"] = rgb.transpose(0, 3, 2, 1)
        file["depths"] = depth[:, :10].transpose(0, 2, 1)
    with pytest.raises(DataError, match="mismatch.mat: 'images' .* do not match"):
        NyuLabeledReader(tmp_path / "mismatch.mat", split="all")
    _write_labeled(tmp_path / "small.mat", rgb, depth)
    with pytest.raises(DataError, match="indexes the 1449 labeled frames but the file has 2; use split='all'"):
        NyuLabeledReader(tmp_path / "small.mat")
    with pytest.raises(DataError, match="smaller than the 416x576 crop"):
        NyuLabeledReader(tmp_path / "small.mat", split="all", crop=NYU_CROP)[0]
    with pytest.raises(DataError, match="no temporal neighbours"):
        NyuLabeledReader(tmp_path / "small.mat", split="all", with_neighbours=True)
    with pytest.raises(DataError, match="got 'harris', 1500"):
        NyuLabeledReader(tmp_path / "small.mat", split="all", sampling="harris")


def test_bad_h5_folders(tmp_path):
    with pytest.raises(DataError, match="no .h5 files found"):
        NyuH5Reader(tmp_path)
    with h5py.File(tmp_path / "a.h5", "w") as file:
        file["rgb"] = np.zeros((48, 64, 3), np.uint8)  # channels last: not the format
        file["depth"] = np.ones((48, 64), np.float32)
    with pytest.raises(DataError, match="a.h5: 'rgb' \\(48, 64, 3\\) and 'depth' \\(48, 64\\) do not match"):
        NyuH5Reader(tmp_path)[0]
    with h5py.File(tmp_path / "a.h5", "w") as file:
        file["rgb"] = np.zeros((3, 48, 64), np.uint8)
        file["depth"] = np.ones((48, 64), np.float32)
    data = (tmp_path / "a.h5").read_bytes()
    (tmp_path / "a.h5").write_bytes(data[: len(data) // 2])
    with pytest.raises(DataError, match="a.h5: cannot"):
        NyuH5Reader(tmp_path)[0]


# ---- sparse sampling ------------------------------------------------------------------------


def test_uniform_sampling_is_seeded_and_only_on_valid_depth():
    depth = np.full((48, 64), 2.0, np.float32)
    depth[:, :32] = 0
    depth[0, 40] = np.nan
    rgb = np.zeros((48, 64, 3), np.uint8)
    a = sample_sparse(rgb, depth, 300, "uniform", seed=(0, 7))
    assert (a > 0).sum() == 300 and not a[:, :32].any() and a[0, 40] == 0
    np.testing.assert_array_equal(a, sample_sparse(rgb, depth, 300, "uniform", seed=(0, 7)))
    assert not np.array_equal(a, sample_sparse(rgb, depth, 300, "uniform", seed=(0, 8)))
    assert (sample_sparse(rgb, depth, 5000, "uniform") > 0).sum() == 32 * 48 - 1  # all valid pixels


def test_corner_sampling_picks_corners_then_tops_up():
    rgb = np.zeros((48, 64, 3), np.uint8)
    rgb[10:20, 10:30] = 255  # one bright rectangle: four strong corners
    depth = np.full((48, 64), 3.0, np.float32)
    four = sample_sparse(rgb, depth, 4, "corners")
    ys, xs = np.nonzero(four)
    assert len(ys) == 4
    assert all(min(abs(y - 10), abs(y - 19)) <= 1 and min(abs(x - 10), abs(x - 29)) <= 1 for y, x in zip(ys, xs))
    many = sample_sparse(rgb, depth, 500, "corners", seed=1)
    assert (many > 0).sum() == 500 and np.all(many[four > 0] == 3.0)
    with pytest.raises(ValueError, match="method 'harris'"):
        sample_sparse(rgb, depth, 10, "harris")
