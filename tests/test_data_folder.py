"""The user's-own-folder reader, and the frame-range / naming behaviour every reader shares."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from chadet_core.data.base import parse_frame_range
from chadet_core.data.depth_io import write_depth_png, write_rgb
from chadet_core.data.folder import FolderReader
from chadet_core.errors import DataError

STEMS = ["frame2", "frame10", "frame1"]  # natural order: frame1, frame2, frame10


@pytest.fixture
def folder(tmp_path, make_frames):
    frames = make_frames(3, height=48, width=64)
    for stem, frame in zip(STEMS, frames):
        write_rgb(tmp_path / "image" / f"{stem}.png", frame.rgb)
    write_depth_png(tmp_path / "sparse_depth" / "frame2.png", frames[0].sparse_depth)
    np.save(tmp_path / "sparse_depth" / "frame10.npy", frames[1].sparse_depth)
    np.save(tmp_path / "sparse_depth" / "frame1.npy", frames[2].sparse_depth)
    write_depth_png(tmp_path / "ground_truth" / "frame10.png", frames[1].gt_depth)
    np.savetxt(tmp_path / "K.txt", frames[0].K)
    return tmp_path, dict(zip(STEMS, frames))


def test_frames_matched_by_stem_in_natural_order(folder):
    root, frames = folder
    reader = FolderReader(root)
    assert reader.frame_names == ["frame1", "frame2", "frame10"]
    assert reader.sequence == root.name
    for frame in reader:
        source = frames[frame.id.frame]
        np.testing.assert_array_equal(frame.rgb, source.rgb)
        np.testing.assert_array_equal(frame.sparse_depth, source.sparse_depth)
        np.testing.assert_allclose(frame.K, source.K)
    assert reader[0].gt_depth is None
    np.testing.assert_array_equal(reader[2].gt_depth, frames["frame10"].gt_depth)


def test_per_frame_intrinsics_override_K_txt(folder):
    root, frames = folder
    (root / "intrinsics").mkdir()
    (root / "intrinsics" / "frame2.txt").write_text("100 0 30 0 101 20 0 0 1")  # 9 numbers on one line
    reader = FolderReader(root)
    np.testing.assert_allclose(reader[1].K, [[100, 0, 30], [0, 101, 20], [0, 0, 1]])
    np.testing.assert_allclose(reader[0].K, frames["frame1"].K)
    (root / "K.txt").unlink()
    with pytest.raises(DataError, match="no intrinsics for frame 'frame1'"):
        FolderReader(root)


def test_neighbours_follow_stem_order(folder):
    root, frames = folder
    reader = FolderReader(root, with_neighbours=True)
    assert reader.frame_names == ["frame2"]
    previous, following = reader[0].neighbours
    np.testing.assert_array_equal(previous.rgb, frames["frame1"].rgb)
    np.testing.assert_array_equal(following.rgb, frames["frame10"].rgb)
    assert not following.sparse_depth.any() and following.gt_depth is None


def test_frame_range_selection(folder):
    root, _ = folder
    reader = FolderReader(root)
    assert reader.select("1:3").frame_names == ["frame2", "frame10"]
    assert reader.select("::2").frame_names == ["frame1", "frame10"]
    assert reader.select("2").frame_names == ["frame10"]
    assert reader.select(slice(1, None)).select("1:").frame_names == ["frame10"]
    assert len(reader) == 3  # a selection is a view; the reader is unchanged
    with pytest.raises(DataError, match=r"frame range 1:4 is outside the sequence \(frames 0..2\)"):
        reader.select("1:4")
    with pytest.raises(DataError, match="first frame 3 is outside"):
        reader.select("3:")
    with pytest.raises(DataError, match="step must be >= 1"):
        reader.select("::0")
    with pytest.raises(DataError, match="expected start:stop:step"):
        parse_frame_range("a:b")
    with pytest.raises(IndexError):
        reader[3]


# ---- bad input ------------------------------------------------------------------------------


def test_images_without_sparse_depth_are_named(folder):
    root, _ = folder
    (root / "sparse_depth" / "frame1.npy").unlink()
    (root / "sparse_depth" / "frame10.npy").unlink()
    with pytest.raises(DataError, match="no sparse depth .* for images frame1, frame10"):
        FolderReader(root)


def test_missing_empty_and_duplicate(tmp_path, folder):
    root, _ = folder
    with pytest.raises(DataError, match="nowhere: dataset folder not found"):
        FolderReader(tmp_path / "nowhere")
    (root / "sparse_depth" / "frame1.png").write_bytes(b"")
    with pytest.raises(DataError, match="two files for frame 'frame1'"):
        FolderReader(root)
    empty = tmp_path / "empty"
    (empty / "image").mkdir(parents=True)
    with pytest.raises(DataError, match="image: no image files"):
        FolderReader(empty)


def test_bad_depth_files(folder):
    root, frames = folder
    reader = FolderReader(root)
    bad = frames["frame1"].sparse_depth.copy()
    bad[3, 3] = np.nan
    np.save(root / "sparse_depth" / "frame1.npy", bad)
    with pytest.raises(DataError, match="frame1.npy: depth contains NaN or inf"):
        reader[0]
    cv2.imwrite(str(root / "sparse_depth" / "frame2.png"), np.zeros((48, 64), np.uint8))
    with pytest.raises(DataError, match="frame2.png: expected a uint16 depth PNG"):
        reader[1]
    write_depth_png(root / "ground_truth" / "frame10.png", np.zeros((40, 64), np.float32))
    with pytest.raises(DataError, match="frame10.png: depth is 40x64 but its image .* is 48x64"):
        reader[2]


def test_corrupt_image_and_bad_K(folder):
    root, _ = folder
    (root / "image" / "frame1.png").write_bytes(b"\x89PNG\r\n\x1a\n truncated")
    with pytest.raises(DataError, match="frame1.png: cannot decode"):
        FolderReader(root)[0]
    (root / "K.txt").write_text("fx fy")
    with pytest.raises(DataError, match="K.txt: intrinsics .* must contain only numbers"):
        FolderReader(root)
    (root / "K.txt").write_text("1 0 0 0 1 0 0 0 0")
    with pytest.raises(DataError, match="K.txt: intrinsics is not a pinhole K"):
        FolderReader(root)
