"""VOID: writer and reader on small sequences in the released layout."""
from __future__ import annotations

import numpy as np
import pytest

from chadet_core.data.depth_io import write_depth_png
from chadet_core.data.void import VoidReader, read_pose, write_void_sequence
from chadet_core.errors import DataError


@pytest.fixture
def void_root(tmp_path, make_frames):
    """seq_a (5 frames, test) and seq_b (3 frames, train) of void_1500; 64x48 frames."""
    frames_a = make_frames(5, height=48, width=64, pose=True)
    frames_b = make_frames(3, height=48, width=64, pose=True, seed=1)
    write_void_sequence(tmp_path, "seq_a", frames_a, split="test")
    write_void_sequence(tmp_path, "seq_b", frames_b, split="train")
    return tmp_path, frames_a, frames_b


def _density(root, density=1500):
    return root / "void_release" / f"void_{density}"


def test_sequence_round_trip(void_root):
    root, frames, _ = void_root
    reader = VoidReader(root, 1500, sequence="seq_a")
    assert len(reader) == 5 and reader.sequence == "void_1500/seq_a"
    assert reader.frame_names == [f"{1552097915 + i / 30:.4f}" for i in range(5)]
    for frame, source in zip(reader, frames):
        assert frame.id.sequence == "seq_a"
        np.testing.assert_array_equal(frame.rgb, source.rgb)
        np.testing.assert_array_equal(frame.sparse_depth, source.sparse_depth)
        np.testing.assert_array_equal(frame.gt_depth, source.gt_depth)
        np.testing.assert_allclose(frame.pose, source.pose, atol=1e-9)
        np.testing.assert_allclose(frame.K, source.K, atol=1e-9)


def test_split_lists_in_release_format(void_root):
    root, frames_a, frames_b = void_root
    density = _density(root)
    lines = (density / "test_image.txt").read_text().splitlines()
    assert lines[0] == "void_1500/data/seq_a/image/1552097915.0000.png" and len(lines) == 5
    assert (density / "test_intrinsics.txt").read_text().splitlines() == ["void_1500/data/seq_a/K.txt"] * 5
    assert (density / "train_absolute_pose.txt").read_text().splitlines()[2] == \
        "void_1500/data/seq_b/absolute_pose/1552097915.0667.txt"
    for kind in ("sparse_depth", "validity_map", "ground_truth"):
        assert len((density / f"train_{kind}.txt").read_text().splitlines()) == 3
    for where in (root, root / "void_release", density):
        test = VoidReader(where, 1500, split="test")
        assert [i.sequence for i in test.frame_ids] == ["seq_a"] * 5
    listing = density / "test_image.txt"
    listing.write_text("".join(f"data/void_release/{line}\n" for line in lines))  # lists with a longer prefix
    assert VoidReader(root).frame_names == test.frame_names
    train = VoidReader(root, split="train")
    assert train.sequence == "void_1500/train"
    np.testing.assert_array_equal(train[2].rgb, frames_b[2].rgb)


def test_rewriting_a_sequence_replaces_its_list_lines(void_root, make_frames):
    root, _, _ = void_root
    with pytest.raises(ValueError, match="overwrite=True"):
        write_void_sequence(root, "seq_a", make_frames(2, height=48, width=64))
    write_void_sequence(root, "seq_a", make_frames(2, height=48, width=64), split="train", overwrite=True)
    assert len(VoidReader(root, sequence="seq_a")) == 2
    assert len(VoidReader(root, split="train")) == 5
    assert not (_density(root) / "test_image.txt").read_text().strip()
    assert "seq_a" not in (_density(root) / "test_ground_truth.txt").read_text()


def test_validity_map_masks_sparse_depth(void_root):
    root, frames, _ = void_root
    seq = _density(root) / "data" / "seq_a"
    stem = f"{1552097915:.4f}"
    noisy = frames[0].sparse_depth.copy()
    row, col = np.argwhere(noisy == 0)[0]
    noisy[row, col] = 3.0  # a value where the validity map says "no measurement"
    write_depth_png(seq / "sparse_depth" / f"{stem}.png", noisy)
    frame = VoidReader(root, sequence="seq_a")[0]
    np.testing.assert_array_equal(frame.sparse_depth, frames[0].sparse_depth)


def test_densities_are_separate(void_root, make_frames):
    root, _, _ = void_root
    frames = make_frames(2, height=48, width=64, seed=5)
    write_void_sequence(root, "seq_a", frames, density=150)
    reader = VoidReader(root, 150, sequence="seq_a")
    assert len(reader) == 2
    np.testing.assert_array_equal(reader[1].sparse_depth, frames[1].sparse_depth)
    with pytest.raises(DataError, match=r"no void_500/data folder .*found: void_150, void_1500"):
        VoidReader(root, 500)


def test_neighbours_come_from_the_sequence_not_the_split(void_root):
    root, frames, _ = void_root
    listing = _density(root) / "test_image.txt"
    lines = listing.read_text().splitlines()
    listing.write_text("\n".join([lines[1], lines[3]]) + "\n")  # a sampled split, like VOID's test set
    reader = VoidReader(root, split="test", with_neighbours=True)
    assert len(reader) == 2
    frame = reader[0]
    np.testing.assert_array_equal(frame.rgb, frames[1].rgb)
    np.testing.assert_array_equal(frame.neighbours[0].rgb, frames[0].rgb)
    np.testing.assert_array_equal(frame.neighbours[1].rgb, frames[2].rgb)
    np.testing.assert_allclose(frame.neighbours[1].pose, frames[2].pose)
    assert len(VoidReader(root, sequence="seq_a", with_neighbours=True)) == 3


def test_pose_formats(tmp_path):
    pose = np.eye(4)
    pose[:3, 3] = [1, 2, 3]
    (tmp_path / "a.txt").write_text("\n".join(" ".join(map(str, row)) for row in pose[:3]))
    np.testing.assert_array_equal(read_pose(tmp_path / "a.txt"), pose)
    (tmp_path / "b.txt").write_text(" ".join(map(str, pose.ravel())))
    np.testing.assert_array_equal(read_pose(tmp_path / "b.txt"), pose)
    bad_row = pose.copy()
    bad_row[3, 0] = 1
    (tmp_path / "c.txt").write_text(" ".join(map(str, bad_row.ravel())))
    with pytest.raises(DataError, match="c.txt: last row"):
        read_pose(tmp_path / "c.txt")
    (tmp_path / "d.txt").write_text(" ".join(["2"] * 12))
    with pytest.raises(DataError, match="d.txt: pose rotation is not orthonormal"):
        read_pose(tmp_path / "d.txt")
    (tmp_path / "e.txt").write_text("1 2 3")
    with pytest.raises(DataError, match="e.txt: .*found 3"):
        read_pose(tmp_path / "e.txt")


# ---- bad input ------------------------------------------------------------------------------


def test_unknown_sequence_lists_the_sequences(void_root):
    root, _, _ = void_root
    with pytest.raises(DataError, match="'seq_x' not found .*sequences found: seq_a, seq_b"):
        VoidReader(root, sequence="seq_x")
    with pytest.raises(DataError, match="not found"):
        VoidReader(root / "missing")
    with pytest.raises(DataError, match="split 'val'"):
        VoidReader(root, split="val")


def test_bad_split_lists(void_root):
    root, _, _ = void_root
    listing = _density(root) / "test_image.txt"
    original = listing.read_text()
    listing.write_text(original.replace("seq_a/image/1552097915.0333", "seq_a/image/1999999999.0000"))
    with pytest.raises(DataError, match=r"test_image.txt:2: listed image .*1999999999.0000.png not found"):
        VoidReader(root)
    listing.write_text("void_1500/data/seq_a/depth/1.png\n")
    with pytest.raises(DataError, match=r"test_image.txt:1: expected .*/image/<timestamp>.png"):
        VoidReader(root)
    listing.write_text("\n")
    with pytest.raises(DataError, match="test_image.txt: VOID split list is empty"):
        VoidReader(root)
    listing.unlink()
    with pytest.raises(DataError, match="test_image.txt: VOID split list not found"):
        VoidReader(root)


def test_missing_files_in_a_sequence(void_root):
    root, _, _ = void_root
    seq = _density(root) / "data" / "seq_b"
    (seq / "K.txt").write_text("1 0 0\n0 1 0\n")
    with pytest.raises(DataError, match="K.txt: VOID intrinsics K.txt .* found 6"):
        VoidReader(root, sequence="seq_b")
    (seq / "K.txt").unlink()
    with pytest.raises(DataError, match="K.txt: VOID intrinsics K.txt .*not found"):
        VoidReader(root, sequence="seq_b")
    (seq / "sparse_depth" / "1552097915.0333.png").unlink()
    with pytest.raises(DataError, match="1552097915.0333.png: sparse depth missing for 1 images"):
        VoidReader(root, split="train")


def test_corrupt_and_mismatched_pixels(void_root):
    root, _, _ = void_root
    seq = _density(root) / "data" / "seq_a"
    reader = VoidReader(root, sequence="seq_a")
    (seq / "ground_truth" / "1552097915.0000.png").write_bytes(b"\x89PNG\r\n\x1a\n broken")
    with pytest.raises(DataError, match="ground_truth/1552097915.0000.png: cannot decode"):
        reader[0]
    write_depth_png(seq / "validity_map" / "1552097915.0333.png", np.ones((48, 60), np.float32))
    with pytest.raises(DataError, match="validity_map/1552097915.0333.png: depth is 48x60"):
        reader[1]
    (seq / "absolute_pose" / "1552097915.0667.txt").write_text("not a pose")
    with pytest.raises(DataError, match="1552097915.0667.txt: camera pose must contain only numbers"):
        reader[2]
