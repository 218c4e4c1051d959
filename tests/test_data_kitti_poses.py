"""KITTI drive poses from OXTS packets, on files written in the devkit's formats with motions
whose camera poses are known in closed form."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from chadet_core.data.kitti import KittiReader, write_kitti_drive
from chadet_core.data.oxts import (
    RIG_CAM0_FROM_VELO,
    RIG_VELO_FROM_IMU,
    format_oxts_packet,
    format_rigid_calib,
    latlon_from_metres,
    mercator_metres,
)
from chadet_core.errors import DataError

LAT0, LON0 = 49.011, 8.4169            # Karlsruhe, where KITTI was recorded
N = 6                                  # frames 0..5; depth frames 1..4
# KITTI's rig (IMU -> velodyne -> camera 0), as the writer of posed drives also uses it.
T_VELO_IMU, T_CAM0_VELO = RIG_VELO_FROM_IMU, RIG_CAM0_FROM_VELO


def _write_drive(root, make_frames, motion, camera_offset_x=0.06):
    """A drive whose IMU follows `motion(i) -> (x east, y north, z up, roll, pitch, yaw)`;
    returns the drive folder."""
    frames = make_frames(N, height=32, width=48)
    drive_dir = write_kitti_drive(root, frames, drive="0005", first_depth_id=1)
    mx0, my0 = mercator_metres(LAT0, LON0, LAT0)
    oxts = drive_dir / "oxts" / "data"
    oxts.mkdir(parents=True)
    for i in range(N):
        x, y, z, roll, pitch, yaw = motion(i)
        lat, lon = latlon_from_metres(mx0 + x, my0 + y, LAT0)
        (oxts / f"{i:010d}.txt").write_text(format_oxts_packet(lat, lon, 110.0 + z, roll, pitch, yaw) + "\n")
    date_dir = drive_dir.parent
    (date_dir / "calib_imu_to_velo.txt").write_text(format_rigid_calib(T_VELO_IMU))
    (date_dir / "calib_velo_to_cam.txt").write_text(
        format_rigid_calib(T_CAM0_VELO, ["delta_f: 0 0", "delta_c: 0 0"]))
    # P_rect_02[0, 3] = fx * tx: camera 2 sits 6 cm left of camera 0 (tx = +0.06 in KITTI's sign).
    calib = date_dir / "calib_cam_to_cam.txt"
    lines = calib.read_text().splitlines()
    fx = frames[0].K[0, 0]
    for j, line in enumerate(lines):
        if line.startswith("P_rect_02:"):
            values = line.split()[1:]
            values[3] = f"{fx * camera_offset_x:.12e}"
            lines[j] = "P_rect_02: " + " ".join(values)
    calib.write_text("\n".join(lines) + "\n")
    return drive_dir


def _camera_in_imu() -> np.ndarray:
    """(4, 4) pose of rectified camera 2 in the IMU frame, composed by hand (R_rect_00 = I)."""
    offset = np.eye(4)
    offset[0, 3] = 0.06
    return np.linalg.inv(offset @ T_CAM0_VELO @ T_VELO_IMU)


def _check(reader, expected_centres, expected_imu_rotations):
    """Camera centres to 1 cm, camera rotations (the IMU's times the mounting) to 0.1 degree."""
    frames = list(reader)
    assert [f.id.frame for f in frames] == [f"{i:010d}" for i in range(1, N - 1)]
    mounting = _camera_in_imu()[:3, :3]
    for frame, centre, R_imu in zip(frames, expected_centres, expected_imu_rotations):
        assert frame.pose is not None
        np.testing.assert_allclose(frame.pose[:3, 3], centre, atol=0.01)
        difference = frame.pose[:3, :3].T @ (R_imu @ mounting)
        angle = np.degrees(np.arccos(np.clip((np.trace(difference) - 1) / 2, -1, 1)))
        assert angle < 0.1, angle
        assert (frame.pose[:3, :3] @ [0.0, 1.0, 0.0])[2] < -0.9        # image y points down-ish


def _yaw(angle: float) -> np.ndarray:
    return np.array([[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0], [0, 0, 1]])


def test_a_straight_drive_east_moves_the_camera_along_the_worlds_x(tmp_path, make_frames):
    _write_drive(tmp_path, make_frames, lambda i: (1.5 * i, 0.0, 0.0, 0.0, 0.0, 0.0))
    reader = KittiReader(tmp_path, "0005", crop=None)
    assert reader.pose_note is None
    c = _camera_in_imu()[:3, 3]
    _check(reader, [c + [1.5 * i, 0, 0] for i in range(1, N - 1)], [np.eye(3)] * (N - 2))


def test_a_turn_follows_the_circle_and_rotates_the_camera_with_the_yaw(tmp_path, make_frames):
    radius, step = 20.0, np.deg2rad(9.0)
    motion = lambda i: (radius * np.sin(i * step), radius * (1 - np.cos(i * step)), 0.0, 0.0, 0.0, i * step)
    _write_drive(tmp_path, make_frames, motion)
    reader = KittiReader(tmp_path, "0005", crop=None)
    camera = _camera_in_imu()
    rotations = [_yaw(i * step) for i in range(1, N - 1)]
    centres = [np.array(motion(i)[:3]) + R @ camera[:3, 3] for i, R in zip(range(1, N - 1), rotations)]
    _check(reader, centres, rotations)


def test_a_slope_raises_the_camera_and_tilts_it_up(tmp_path, make_frames):
    # Level at frame 0 (the world), then 2 m per frame up a 6 degree slope. Nose up is negative
    # pitch in the devkit's R = Rz Ry Rx with x forward and z up.
    slope = np.deg2rad(6.0)
    motion = lambda i: (2.0 * i * np.cos(slope), 0.0, 2.0 * i * np.sin(slope), 0.0, -slope if i else 0.0, 0.0)
    _write_drive(tmp_path, make_frames, motion)
    reader = KittiReader(tmp_path, "0005", crop=None)
    R = np.array([[np.cos(slope), 0, -np.sin(slope)], [0, 1, 0], [np.sin(slope), 0, np.cos(slope)]])  # Ry(-slope)
    c = _camera_in_imu()[:3, 3]
    centres = [np.array(motion(i)[:3]) + R @ c for i in range(1, N - 1)]
    _check(reader, centres, [R] * (N - 2))
    assert reader[3].pose[2, 3] - reader[0].pose[2, 3] == pytest.approx(6.0 * np.sin(slope), abs=0.01)


def test_neighbours_carry_poses_for_known_pose_training(tmp_path, make_frames):
    _write_drive(tmp_path, make_frames, lambda i: (1.5 * i, 0.0, 0.0, 0.0, 0.0, 0.0))
    frame = KittiReader(tmp_path, "0005", crop=None, with_neighbours=True)[0]
    assert [n.pose is not None for n in frame.neighbours] == [True, True]
    assert frame.neighbours[1].pose[0, 3] - frame.pose[0, 3] == pytest.approx(1.5, abs=1e-3)


def test_without_oxts_frames_have_no_pose_and_the_reader_says_why(tmp_path, make_frames):
    drive_dir = write_kitti_drive(tmp_path, make_frames(N, height=32, width=48), drive="0005", first_depth_id=1)
    reader = KittiReader(tmp_path, "0005", crop=None)
    assert reader[0].pose is None and "oxts" in reader.pose_note and str(drive_dir) in reader.pose_note


def test_malformed_packets_and_calibration_name_the_file_and_line(tmp_path, make_frames):
    drive_dir = _write_drive(tmp_path, make_frames, lambda i: (1.5 * i, 0.0, 0.0, 0.0, 0.0, 0.0))
    packet = drive_dir / "oxts" / "data" / "0000000002.txt"
    good = packet.read_text()
    packet.write_text(" ".join(good.split()[:29]) + "\n")
    with pytest.raises(DataError, match=r"0000000002.txt: line 1: an OXTS packet holds 30 .* found 29"):
        KittiReader(tmp_path, "0005", crop=None)
    packet.write_text(good.replace(good.split()[0], "north", 1))
    with pytest.raises(DataError, match=r"0000000002.txt: line 1: .*non-numbers"):
        KittiReader(tmp_path, "0005", crop=None)
    packet.write_text(good)
    calib = drive_dir.parent / "calib_imu_to_velo.txt"
    calib.write_text("calib_time: x\nR: 1 0 0 0 1 0 0 0\nT: 0 0 0\n")
    with pytest.raises(DataError, match=r"calib_imu_to_velo.txt: line 2: R must hold 9 finite numbers, found 8"):
        KittiReader(tmp_path, "0005", crop=None)
    calib.write_text("calib_time: x\nR: 2 0 0 0 1 0 0 0 1\nT: 0 0 0\n")
    with pytest.raises(DataError, match=r"calib_imu_to_velo.txt: line 2: R is not a rotation"):
        KittiReader(tmp_path, "0005", crop=None)
    calib.unlink()
    reader = KittiReader(tmp_path, "0005", crop=None)
    assert reader[0].pose is None and "calib_imu_to_velo.txt" in reader.pose_note


def test_a_written_drive_with_poses_reads_back_its_camera_motion(tmp_path, make_frames):
    from chadet_core.data.synthetic.camera_paths import camera_poses

    # A curving drive up a slight slope, rolling a little: camera-to-world in a z-up world.
    i = np.arange(N, dtype=np.float64)
    yaw, pitch, roll = np.deg2rad(8.0) * i, np.deg2rad(3.0) * np.sin(i), np.deg2rad(1.0) * np.cos(i)
    position = np.stack([12.0 * np.sin(yaw), 12.0 * (1 - np.cos(yaw)), 0.4 * i + 1.65], 1)
    poses = camera_poses(position, yaw, pitch, roll)
    frames = [dataclasses.replace(f, pose=p) for f, p in zip(make_frames(N, height=32, width=48), poses)]
    for camera in ("image_02", "image_03"):
        write_kitti_drive(tmp_path, frames, drive="0005", first_depth_id=1, camera=camera, overwrite=True)
        read = KittiReader(tmp_path, "0005", camera=camera, crop=None)
        assert read.pose_note is None
        # The reader's world is the first IMU: compare each frame's pose relative to frame 1's.
        base = np.linalg.inv(read[0].pose)
        for k, frame in enumerate(read, start=1):
            expected = np.linalg.inv(poses[1]) @ poses[k]
            got = base @ frame.pose
            np.testing.assert_allclose(got[:3, 3], expected[:3, 3], atol=0.01)
            cos = (np.trace(got[:3, :3].T @ expected[:3, :3]) - 1) / 2
            assert np.degrees(np.arccos(np.clip(cos, -1, 1))) < 0.1


def test_writing_a_posed_drive_never_replaces_a_real_drives_calibration(tmp_path, make_frames):
    from chadet_core.data.synthetic.camera_paths import camera_poses

    i = np.arange(N, dtype=np.float64)
    poses = camera_poses(np.stack([1.5 * i, 0 * i, 0 * i + 1.65], 1), 0 * i, 0 * i, 0 * i)
    frames = [dataclasses.replace(f, pose=p) for f, p in zip(make_frames(N, height=32, width=48), poses)]
    theirs = tmp_path / "2011_09_26" / "calib_imu_to_velo.txt"
    theirs.parent.mkdir(parents=True)
    theirs.write_text(format_rigid_calib(np.eye(4)))             # a real drive's, say
    with pytest.raises(ValueError, match=r"calib_imu_to_velo.txt: exists with other values .*overwrite=True"):
        write_kitti_drive(tmp_path, frames, drive="0005", first_depth_id=1)
    assert theirs.read_text() == format_rigid_calib(np.eye(4)) and not (tmp_path / "2011_09_26" / "2011_09_26_drive_0005_sync" / "image_02").exists()
    # The same rig again (the other camera of the same frames) is no conflict.
    theirs.unlink()
    write_kitti_drive(tmp_path, frames, drive="0005", first_depth_id=1)
    write_kitti_drive(tmp_path, frames, drive="0005", first_depth_id=1, camera="image_03")
