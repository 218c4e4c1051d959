"""KITTI depth completion: writer and readers on small drives in the real layout."""
from __future__ import annotations

import shutil

import cv2
import numpy as np
import pytest

from chadet_core.data.depth_io import write_depth_png, write_rgb
from chadet_core.data.frame import Frame, FrameId
from chadet_core.data.kitti import (
    KittiReader,
    KittiValSelectionReader,
    read_calib_K,
    write_kitti_drive,
)
from chadet_core.errors import DataError

DRIVE = "2011_09_26_drive_0005_sync"


@pytest.fixture
def drive(tmp_path, make_frames):
    """13 raw frames (ids 0..12) -> depth ids 5..7, as in the real release."""
    frames = make_frames(13)
    write_kitti_drive(tmp_path, frames)
    return tmp_path, frames


def _velodyne(root, drive=DRIVE):
    return root / "data_depth_velodyne" / "val" / drive / "proj_depth" / "velodyne_raw" / "image_02"


def test_written_drive_has_the_official_layout(drive):
    root, _ = drive
    raw = root / "2011_09_26" / DRIVE / "image_02" / "data"
    assert sorted(p.name for p in raw.iterdir()) == [f"{i:010d}.png" for i in range(13)]
    assert sorted(p.name for p in _velodyne(root).iterdir()) == [f"{i:010d}.png" for i in (5, 6, 7)]
    gt = root / "data_depth_annotated" / "val" / DRIVE / "proj_depth" / "groundtruth" / "image_02"
    assert sorted(p.name for p in gt.iterdir()) == [f"{i:010d}.png" for i in (5, 6, 7)]
    depth = cv2.imread(str(gt / "0000000005.png"), cv2.IMREAD_UNCHANGED)
    assert depth.dtype == np.uint16


def test_calibration_file_is_complete_and_gives_K(drive):
    root, frames = drive
    calib = root / "2011_09_26" / "calib_cam_to_cam.txt"
    fields = dict(line.split(":", 1) for line in calib.read_text().splitlines())
    expected = {"calib_time", "corner_dist"} | {
        f"{key}_{cam:02d}" for cam in range(4) for key in ("S", "K", "D", "R", "T", "S_rect", "R_rect", "P_rect")
    }
    assert set(fields) == expected
    P2 = np.array(fields["P_rect_02"].split(), float).reshape(3, 4)
    np.testing.assert_allclose(P2[:, :3], frames[0].K, rtol=1e-6)
    P1 = np.array(fields["P_rect_01"].split(), float).reshape(3, 4)
    assert P1[0, 3] == pytest.approx(-0.537 * frames[0].K[0, 0], rel=1e-6)  # the stereo baseline
    assert fields["S_rect_02"].split() == ["1.280000e+02", "4.000000e+01"]
    np.testing.assert_allclose(read_calib_K(calib, "image_03"), frames[0].K, rtol=1e-6)


def test_depth_frames_align_with_raw_by_id(drive):
    root, frames = drive
    reader = KittiReader(root, "0005", crop=None)
    assert len(reader) == 3
    assert reader.frame_names == ["0000000005", "0000000006", "0000000007"]
    assert reader.sequence == DRIVE
    for i, frame in enumerate(reader):
        source = frames[5 + i]
        assert str(frame.id) == f"kitti/{DRIVE}/{5 + i:010d}"
        np.testing.assert_array_equal(frame.rgb, source.rgb)
        np.testing.assert_array_equal(frame.sparse_depth, source.sparse_depth)
        np.testing.assert_array_equal(frame.gt_depth, source.gt_depth)
        np.testing.assert_allclose(frame.K, source.K, rtol=1e-6)
        assert frame.pose is None


def test_sequence_by_number_or_name(drive):
    root, _ = drive
    for name in ("0005", "5", DRIVE, "2011_09_26_drive_0005"):
        assert KittiReader(root, name, crop=None).sequence == DRIVE


def test_unknown_missing_or_ambiguous_sequence_lists_what_was_found(drive, make_frames):
    root, _ = drive
    with pytest.raises(DataError, match=r"'0099' not found.*2011_09_26: 0005"):
        KittiReader(root, "0099")
    with pytest.raises(DataError, match="needs a sequence.*2011_09_26: 0005"):
        KittiReader(root, None)
    write_kitti_drive(root, make_frames(11), date="2011_09_28", drive="0005")
    with pytest.raises(DataError, match="ambiguous.*2011_09_26_drive_0005_sync, 2011_09_28_drive_0005_sync"):
        KittiReader(root, "0005")
    assert KittiReader(root, "2011_09_28_drive_0005_sync", crop=None).frame_names == ["0000000005"]


def test_drives_found_under_raw_folders_and_explicit_roots(drive, tmp_path_factory):
    root, frames = drive
    nested = tmp_path_factory.mktemp("nested")
    shutil.move(root / "2011_09_26", nested / "kitti_raw_data" / "2011_09_26")
    shutil.move(root / "data_depth_velodyne", nested / "depth" / "data_depth_velodyne")
    shutil.move(root / "data_depth_annotated", nested / "data_depth_annotated")
    frame = KittiReader(nested, "0005", crop=None)[0]
    np.testing.assert_array_equal(frame.rgb, frames[5].rgb)

    elsewhere = tmp_path_factory.mktemp("elsewhere")
    shutil.move(nested / "kitti_raw_data", elsewhere / "raw")
    with pytest.raises(DataError, match="no raw images under"):
        KittiReader(nested, "0005")
    reader = KittiReader(nested, "0005", crop=None, raw_root=elsewhere)
    np.testing.assert_array_equal(reader[1].rgb, frames[6].rgb)
    assert reader[1].gt_depth is not None
    reader = KittiReader(elsewhere, "0005", crop=None, depth_root=nested / "depth", gt_root=nested)
    np.testing.assert_array_equal(reader[2].gt_depth, frames[7].gt_depth)


def test_default_bottom_centre_crop_adjusts_K(tmp_path):
    h, w = 375, 1242
    K = np.array([[721.5, 0.0, 609.6], [0.0, 721.5, 172.9], [0.0, 0.0, 1.0]])
    ramp = np.broadcast_to(np.arange(w, dtype=np.float32) / 64, (h, w)).copy()
    rgb = np.zeros((h, w, 3), np.uint8)
    rgb[h - 1, :, 0] = 255  # last row marks where the crop must end
    frames = [Frame(rgb=rgb, sparse_depth=ramp, K=K, id=FrameId("t", "s", str(i))) for i in range(2)]
    write_kitti_drive(tmp_path, frames, first_depth_id=0)
    frame = KittiReader(tmp_path, "0005")[0]
    assert frame.size == (352, 1216)
    left = (w - 1216) // 2
    np.testing.assert_allclose(frame.K[:2, 2], [609.6 - left, 172.9 - (h - 352)], rtol=1e-6)
    np.testing.assert_allclose(frame.sparse_depth[0], ramp[0, left:left + 1216], atol=1 / 512)
    assert frame.rgb[-1, :, 0].min() == 255 and frame.gt_depth is None


def test_crop_larger_than_frame_is_an_error(drive):
    root, _ = drive
    with pytest.raises(DataError, match="smaller than the 352x1216 crop.*crop=None"):
        KittiReader(root, "0005")[0]


def test_neighbours_are_raw_frames_either_side(drive):
    root, frames = drive
    reader = KittiReader(root, "0005", crop=None, with_neighbours=True)
    assert len(reader) == 3  # raw ids 4 and 8 exist around the depth ids
    frame = reader[0]
    assert [n.id.frame for n in frame.neighbours] == ["0000000004", "0000000006"]
    np.testing.assert_array_equal(frame.neighbours[0].rgb, frames[4].rgb)
    np.testing.assert_array_equal(frame.neighbours[1].rgb, frames[6].rgb)
    assert not frame.neighbours[0].sparse_depth.any() and frame.neighbours[0].gt_depth is None


def test_frames_without_raw_neighbours_are_dropped(tmp_path, make_frames):
    write_kitti_drive(tmp_path, make_frames(3), first_depth_id=0)
    assert KittiReader(tmp_path, "0005", crop=None).frame_names == ["0000000000", "0000000001", "0000000002"]
    assert KittiReader(tmp_path, "0005", crop=None, with_neighbours=True).frame_names == ["0000000001"]


def test_writer_rejects_inconsistent_input_and_protects_existing_drives(tmp_path, make_frames):
    frames = make_frames(11)
    with pytest.raises(ValueError, match="no depth frames"):
        write_kitti_drive(tmp_path, frames[:10])
    mixed = make_frames(12)
    mixed[5] = Frame(mixed[5].rgb, mixed[5].sparse_depth, mixed[5].K, mixed[5].id)  # no ground truth
    with pytest.raises(ValueError, match="ground truth"):
        write_kitti_drive(tmp_path, mixed)
    write_kitti_drive(tmp_path, make_frames(13))
    with pytest.raises(ValueError, match="overwrite=True"):
        write_kitti_drive(tmp_path, frames)
    write_kitti_drive(tmp_path, frames, overwrite=True)
    assert KittiReader(tmp_path, "0005", crop=None).frame_names == ["0000000005"]  # no stale ids
    other_K = make_frames(11, width=64)
    with pytest.raises(ValueError, match="different P_rect_02"):
        write_kitti_drive(tmp_path, other_K, drive="0009")


# ---- bad input ------------------------------------------------------------------------------


def test_missing_and_empty_folders(tmp_path, drive):
    root, _ = drive
    with pytest.raises(DataError, match="not found"):
        KittiReader(tmp_path / "nope", "0005")
    (tmp_path / "empty").mkdir()
    with pytest.raises(DataError, match="no KITTI drives found"):
        KittiReader(tmp_path / "empty", "0005")
    for png in _velodyne(root).iterdir():
        png.unlink()
    with pytest.raises(DataError, match="no velodyne_raw depth PNG files"):
        KittiReader(root, "0005")


def test_missing_or_malformed_calibration(drive):
    root, _ = drive
    calib = root / "2011_09_26" / "calib_cam_to_cam.txt"
    text = calib.read_text()
    calib.write_text(text.replace("P_rect_02: ", "P_rect_02: 1.0 x "))
    with pytest.raises(DataError, match=r"calib_cam_to_cam.txt: P_rect_02 must hold 12 numbers"):
        KittiReader(root, "0005")
    lines = [line for line in text.splitlines() if not line.startswith("P_rect_02")]
    calib.write_text("\n".join(lines))
    with pytest.raises(DataError, match="no P_rect_02 line"):
        KittiReader(root, "0005")
    calib.write_text(text.replace("P_rect_02: ", "P_rect_02: 7.0 "))  # 13 numbers
    with pytest.raises(DataError, match="found 13"):
        KittiReader(root, "0005")
    calib.unlink()
    with pytest.raises(DataError, match="calib_cam_to_cam.txt: KITTI calibration not found"):
        KittiReader(root, "0005")


def test_missing_raw_image_or_ground_truth_for_a_depth_frame(drive):
    root, _ = drive
    gt = root / "data_depth_annotated" / "val" / DRIVE / "proj_depth" / "groundtruth" / "image_02"
    (gt / "0000000006.png").unlink()
    with pytest.raises(DataError, match="no ground truth for 1 depth frames, e.g. 0000000006.png"):
        KittiReader(root, "0005")
    (root / "2011_09_26" / DRIVE / "image_02" / "data" / "0000000007.png").unlink()
    with pytest.raises(DataError, match="no raw image for 1 depth frames, e.g. 0000000007.png"):
        KittiReader(root, "0005")


def test_missing_depth_for_a_raw_drive(drive):
    root, _ = drive
    shutil.rmtree(root / "data_depth_velodyne")
    with pytest.raises(DataError, match="raw images found.*but no sparse depth"):
        KittiReader(root, "0005")


def test_corrupt_8bit_and_mismatched_files(drive):
    root, _ = drive
    reader = KittiReader(root, "0005", crop=None)
    raw = root / "2011_09_26" / DRIVE / "image_02" / "data" / "0000000005.png"
    raw.write_bytes(raw.read_bytes()[:200])
    with pytest.raises(DataError, match="0000000005.png: cannot decode"):
        reader[0]
    cv2.imwrite(str(_velodyne(root) / "0000000006.png"), np.zeros((40, 128), np.uint8))
    with pytest.raises(DataError, match="0000000006.png: expected a uint16 depth PNG"):
        reader[1]
    write_depth_png(_velodyne(root) / "0000000007.png", np.zeros((40, 100), np.float32))
    with pytest.raises(DataError, match="depth is 40x100 but its image .* is 40x128"):
        reader[2]


# ---- val_selection_cropped --------------------------------------------------------------------


def _val_selection(root, make_frames):
    folder = root / "val_selection_cropped"
    frames = make_frames(3, height=48, width=64)
    names = [("2011_09_26_drive_0002_sync", 5, "image_02"), ("2011_09_26_drive_0002_sync", 5, "image_03"),
             ("2011_09_26_drive_0013_sync", 40, "image_02")]
    for frame, (drive, frame_id, camera) in zip(frames, names):
        tail = f"{frame_id:010d}_{camera}"
        write_rgb(folder / "image" / f"{drive}_image_{tail}.png", frame.rgb)
        write_depth_png(folder / "velodyne_raw" / f"{drive}_velodyne_raw_{tail}.png", frame.sparse_depth)
        write_depth_png(folder / "groundtruth_depth" / f"{drive}_groundtruth_depth_{tail}.png", frame.gt_depth)
        (folder / "intrinsics").mkdir(exist_ok=True)
        (folder / "intrinsics" / f"{drive}_image_{tail}.txt").write_text(" ".join(f"{v:.6f}" for v in frame.K.ravel()))
    return folder, frames


def test_val_selection_reads_every_frame_with_its_own_files(tmp_path, make_frames):
    folder, frames = _val_selection(tmp_path / "kitti", make_frames)
    for sub in ("image", "velodyne_raw", "intrinsics"):  # the anonymous test set looks alike
        (tmp_path / "kitti" / "test_depth_completion_anonymous" / sub).mkdir(parents=True)
    reader = KittiValSelectionReader(tmp_path)
    assert len(reader) == 3 and reader.sequence == "val_selection_cropped"
    assert reader.frame_names == ["2011_09_26_drive_0002_sync/0000000005_image_02",
                                  "2011_09_26_drive_0002_sync/0000000005_image_03",
                                  "2011_09_26_drive_0013_sync/0000000040_image_02"]
    for frame, source in zip(reader, frames):
        np.testing.assert_array_equal(frame.rgb, source.rgb)
        np.testing.assert_array_equal(frame.sparse_depth, source.sparse_depth)
        np.testing.assert_array_equal(frame.gt_depth, source.gt_depth)
        np.testing.assert_allclose(frame.K, source.K, atol=1e-6)
    only = KittiValSelectionReader(folder, "0013")
    assert only.frame_names == ["0000000040_image_02"]
    with pytest.raises(DataError, match="no temporal neighbours"):
        KittiValSelectionReader(folder, with_neighbours=True)


def test_val_selection_bad_input(tmp_path, make_frames):
    folder, _ = _val_selection(tmp_path, make_frames)
    (folder / "intrinsics" / "2011_09_26_drive_0002_sync_image_0000000005_image_02.txt").write_text("1 2 3")
    with pytest.raises(DataError, match="image_02.txt: KITTI intrinsics .* found 3"):
        KittiValSelectionReader(folder)[0]
    (folder / "velodyne_raw" / "2011_09_26_drive_0013_sync_velodyne_raw_0000000040_image_02.png").unlink()
    with pytest.raises(DataError, match="velodyne_raw_0000000040_image_02.png: missing"):
        KittiValSelectionReader(folder)
    (folder / "image" / "holiday.png").write_bytes(b"")
    with pytest.raises(DataError, match="holiday.png: name does not match"):
        KittiValSelectionReader(folder)
    with pytest.raises(DataError, match="no val_selection_cropped folder"):
        KittiValSelectionReader(folder / "image")
