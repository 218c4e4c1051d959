"""The embedded synthetic worlds: determinism, exact geometry, photometric consistency, sensors, CLI."""
from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from chadet_core.data.synthetic import (HELD_OUT_SEEDS, MAX_DEPTH, MAX_FRAMES, TRAIN_SEEDS, SyntheticWorld,
                                        camera_for_size, is_held_out, split_of)
from chadet_core.data.synthetic.render import Renderer
from chadet_core.data.synthetic.sensors import kitti_lidar, lidar_depth
from chadet_core.data.synthetic.street import build_street, street_plan

STREET_SMALL = (176, 608)
ROOM_SMALL = (240, 320)


@pytest.fixture(scope="module")
def street_native():
    """Frame 4 of street seed 3 at KITTI raw size (1242x375)."""
    return SyntheticWorld("street", 3).frame(4)


@pytest.fixture(scope="module")
def room_native():
    return SyntheticWorld("room", 3).frame(4)


def _equal(a, b) -> bool:
    return (np.array_equal(a.rgb, b.rgb) and np.array_equal(a.sparse_depth, b.sparse_depth)
            and np.array_equal(a.gt_depth, b.gt_depth) and np.array_equal(a.pose, b.pose)
            and np.array_equal(a.K, b.K) and a.id == b.id)


def _world_points(frame) -> np.ndarray:
    """(3, H*W) world coordinates of every pixel from gt depth, K and pose."""
    h, w = frame.size
    v, u = np.mgrid[0:h, 0:w]
    pix = np.stack([u.ravel(), v.ravel(), np.ones(h * w)])
    cam = np.linalg.inv(frame.K) @ pix * frame.gt_depth.ravel()
    return frame.pose[:3, :3] @ cam + frame.pose[:3, 3:4]


def _warp(frame, other) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Reproject `frame`'s pixels into `other` (gt depth + poses + K).

    Returns per pixel of `frame`: |colour difference| (mean over RGB) to `other` sampled there,
    whether the point is visible in `other` (in view and agreeing with its gt depth), and the
    relative depth disagreement.
    """
    h, w = frame.size
    world = _world_points(frame)
    to_other = np.linalg.inv(other.pose)
    cam = to_other[:3, :3] @ world + to_other[:3, 3:4]
    pix = other.K @ cam
    u = (pix[0] / pix[2]).reshape(h, w).astype(np.float32)
    v = (pix[1] / pix[2]).reshape(h, w).astype(np.float32)
    inside = (frame.gt_depth > 0) & (cam[2].reshape(h, w) > 0.1) & (u >= 0) & (u <= w - 1) & (v >= 0) & (v <= h - 1)
    other_z = cv2.remap(other.gt_depth, u, v, cv2.INTER_NEAREST)
    rel = np.abs(other_z - cam[2].reshape(h, w)) / np.maximum(cam[2].reshape(h, w), 1e-6)
    visible = inside & (rel < 0.02)
    warped = cv2.remap(other.rgb.astype(np.float32), u, v, cv2.INTER_LINEAR)
    diff = np.abs(warped - frame.rgb.astype(np.float32)).mean(axis=2)
    return diff, visible, np.where(inside, rel, np.inf)


@pytest.mark.parametrize("kind,size", [("street", STREET_SMALL), ("room", ROOM_SMALL)])
def test_same_seed_gives_identical_frames_and_frames_do_not_depend_on_length(kind, size):
    a = SyntheticWorld(kind, 11, *size).render_sequence(3)
    b = SyntheticWorld(kind, 11, *size).render_sequence(3)
    assert all(_equal(x, y) for x, y in zip(a, b))
    # Frame 2 again, from a world whose street has first been built much further (x > 500 m).
    longer = SyntheticWorld(kind, 11, *size)
    longer.frame(600)
    assert _equal(longer.frame(2), a[2])
    assert a[0].id.dataset == f"synthetic-{kind}" and a[0].id.sequence == "seed11" and a[2].id.frame == "0000000002"


@pytest.mark.parametrize("kind,size", [("street", STREET_SMALL), ("room", ROOM_SMALL)])
def test_different_seeds_give_different_worlds(kind, size):
    a, b = SyntheticWorld(kind, 1, *size).frame(0), SyntheticWorld(kind, 2, *size).frame(0)
    assert np.abs(a.rgb.astype(int) - b.rgb.astype(int)).mean() > 10
    assert not np.array_equal(a.gt_depth, b.gt_depth)


def test_street_gt_is_z_where_a_surface_is_hit_within_range_and_zero_for_sky_or_beyond(street_native):
    f = street_native
    assert f.size == (375, 1242) and f.rgb.dtype == np.uint8
    raw = Renderer(build_street(street_plan(3), 500.0)).render(f.pose, f.K, *f.size).depth  # 0 = no hit
    sky = raw == 0
    assert 0.01 < sky.mean() < 0.5
    assert np.nonzero(sky)[0].max() < f.K[1, 2] + 15  # rays miss only above the horizon (+ pitch, roll) ...
    sky_rgb = f.rgb[sky].astype(int)
    assert (sky_rgb[:, 2] > sky_rgb[:, 0] + 10).all()  # ... into the blue sky
    assert (f.gt_depth[sky] == 0).all()
    near = (raw > 0) & (raw <= MAX_DEPTH["street"])
    assert near.mean() > 0.8 and np.array_equal(f.gt_depth[near], raw[near])
    assert (f.gt_depth[raw > MAX_DEPTH["street"]] == 0).all()


def test_room_depth_positive_everywhere(room_native):
    gt = room_native.gt_depth
    assert room_native.size == (480, 640)
    assert (gt > 0).all() and gt.max() < 10.0


def test_gt_depth_is_z_depth_the_road_backprojects_onto_its_plane(street_native):
    # The bottom-centre pixels see the road ahead (world z = 0); if gt were distance along the
    # ray instead of z, off-axis pixels would land below or above the plane.
    world = _world_points(street_native).reshape(3, *street_native.size)
    road = world[:, -30:, 480:760]
    assert np.abs(road[2]).max() < 2e-3
    assert np.ptp(road[1]) > 1.5  # a wide span of off-axis pixels


@pytest.mark.parametrize("kind,size", [("street", STREET_SMALL), ("room", ROOM_SMALL)])
def test_neighbours_reproject_consistently_and_photometrically(kind, size):
    frames = SyntheticWorld(kind, 5, *size).render_sequence(3, with_neighbours=True)
    assert [f.id.frame for f in frames] == ["0000000001", "0000000002", "0000000003"]
    f = frames[1]
    assert [n.id.frame for n in f.neighbours] == ["0000000001", "0000000003"]
    # Linked, not re-rendered: the neighbours are the adjacent frames' own arrays.
    assert np.shares_memory(f.neighbours[0].rgb, frames[0].rgb)
    assert np.shares_memory(f.neighbours[1].gt_depth, frames[2].gt_depth)
    assert all(not n.neighbours for n in f.neighbours)
    for other in f.neighbours:
        diff, visible, rel = _warp(f, other)
        # Geometry: most in-view pixels land on the same surface in the neighbour.
        assert np.isfinite(rel).mean() > 0.5 and (rel[np.isfinite(rel)] < 0.02).mean() > 0.85
        # Photometry: the warped neighbour matches (view-independent shading), unlike no warp.
        unwarped = np.abs(other.rgb.astype(float) - f.rgb.astype(float)).mean(axis=2)[visible].mean()
        assert diff[visible].mean() < 4.0
        assert np.median(diff[visible]) < 1.0
        assert diff[visible].mean() < 0.3 * unwarped


def test_street_camera_moves_about_a_metre_a_frame_at_car_height():
    poses = SyntheticWorld("street", 9).poses(range(0, 20))
    steps = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)
    assert 0.7 < steps.mean() < 1.3
    assert np.allclose(poses[:, 2, 3], 1.65, atol=0.05)
    forward = poses[:, :3, 2]  # camera z axis in the world
    assert (forward[:, 0] > 0.99).all()  # looking down the street, with slight yaw / pitch


def test_lidar_density_and_agreement_with_ground_truth(street_native):
    sparse, gt = street_native.sparse_depth, street_native.gt_depth
    h = sparse.shape[0]
    density = (sparse[h // 2:] > 0).mean()
    assert 0.03 < density < 0.08, density
    both = (sparse > 0) & (gt > 0)
    rel = np.abs(sparse[both] - gt[both]) / gt[both]
    assert np.median(rel) < 0.01


def test_lidar_sees_through_object_boundaries(street_native):
    # Mounted 0.27 m behind and 0.08 m above the camera, the LiDAR sees background past the edges
    # of poles, trees and cars; those returns land on foreground pixels, as in real KITTI. The
    # same sweep from a LiDAR at the camera's centre has almost none.
    f = street_native

    def see_through(sparse):
        both = (sparse > 0) & (f.gt_depth > 0)
        return (both & (sparse > f.gt_depth + np.maximum(1.0, 0.1 * f.gt_depth))).sum(), both.sum()

    behind, returns = see_through(f.sparse_depth)
    assert 100 < behind < 0.05 * returns
    lidar = kitti_lidar()
    centred = np.eye(4)
    centred[:3, :3] = lidar.camera_from_lidar[:3, :3]
    renderer = Renderer(build_street(street_plan(3), 500.0))
    sparse = lidar_depth(renderer, replace(lidar, camera_from_lidar=centred), f.pose, f.K, *f.size,
                         np.random.default_rng(0))
    assert see_through(sparse)[0] < 0.2 * behind


def test_lidar_noise_parameter():
    exact = SyntheticWorld("street", 4, *STREET_SMALL).frame(1).sparse_depth
    noisy = SyntheticWorld("street", 4, *STREET_SMALL, lidar_noise=0.05).frame(1).sparse_depth
    both = (exact > 0) & (noisy > 0)
    assert both.sum() > 0.9 * (exact > 0).sum()
    assert 0.02 < np.std(noisy[both] - exact[both]) < 0.08


def test_room_vo_points_at_corners_with_exact_depth(room_native):
    sparse, gt = room_native.sparse_depth, room_native.gt_depth
    points = sparse > 0
    assert 1400 <= points.sum() <= 1500
    assert np.array_equal(sparse[points], gt[points])
    gray = cv2.cvtColor(room_native.rgb, cv2.COLOR_RGB2GRAY)
    cornerness = cv2.cornerMinEigenVal(gray, 3)
    assert np.median(cornerness[points]) > 5 * np.median(cornerness)
    few = SyntheticWorld("room", 3, vo_points=150).frame(4).sparse_depth
    assert (few > 0).sum() == 150


def test_reduced_size_scales_K_consistently():
    native, half = camera_for_size("room"), camera_for_size("room", 240, 320)
    assert np.allclose(half.K[0, 0], native.K[0, 0] / 2) and np.allclose(half.K[0, 2], (native.K[0, 2] + 0.5) / 2 - 0.5)
    small = SyntheticWorld("room", 8, *ROOM_SMALL).frame(2)
    big = SyntheticWorld("room", 8).frame(2)
    # Pixel (u, v) at half size is centred on native pixel coordinate (2u + 0.5, 2v + 0.5).
    v, u = np.mgrid[0:240, 0:320].astype(np.float32)
    sampled = cv2.remap(big.gt_depth, 2 * u + 0.5, 2 * v + 0.5, cv2.INTER_LINEAR)
    assert np.median(np.abs(sampled - small.gt_depth) / small.gt_depth) < 1e-3
    street = camera_for_size("street", *STREET_SMALL)
    assert (street.height, street.width) == STREET_SMALL and street.K[0, 0] == street.K[1, 1]


def test_held_out_seeds_are_the_test_split():
    assert not is_held_out(0) and not is_held_out(999_999)
    assert is_held_out(1_000_000) and is_held_out(1_000_042)
    assert split_of(7) == "train" and split_of(HELD_OUT_SEEDS[3]) == "test"
    test_world = SyntheticWorld.for_split("room", "test", 2)
    assert test_world.seed == 1_000_002 and test_world.split == "test"
    assert SyntheticWorld.for_split("street", "train", 5).split == "train"
    with pytest.raises(ValueError, match="index"):
        SyntheticWorld.for_split("street", "train", len(TRAIN_SEEDS))  # would be a test seed


@pytest.mark.parametrize("call,message", [
    (lambda: SyntheticWorld("street", -1), "seed must be in"),
    (lambda: SyntheticWorld("forest", 0), "unknown world 'forest'"),
    (lambda: SyntheticWorld("room", 0, lidar_noise=-0.1), "lidar_noise must be >= 0"),
    (lambda: SyntheticWorld("room", 0, 4, 4), "too small"),
    (lambda: SyntheticWorld("room", 0).frame(MAX_FRAMES), f"frame index {MAX_FRAMES} outside"),
    (lambda: SyntheticWorld("room", 0).render_sequence(2, with_neighbours=True, start=MAX_FRAMES - 3),
     f"frame index {MAX_FRAMES} outside"),
])
def test_invalid_arguments_are_refused(call, message):
    with pytest.raises(ValueError, match=message):
        call()


def _run_cli(args):
    from chadet_viz.cli import app

    return CliRunner().invoke(app, args)


def test_synth_cli_writes_kitti_that_the_reader_loads(tmp_path):
    from chadet_core.data.kitti import KittiReader

    out = tmp_path / "kitti"
    result = _run_cli(["synth", "--world", "street", "--frames", "12", "--seed", "1000003", "--out", str(out),
                       "--size", "64x208"])
    assert result.exit_code == 0, result.output
    reader = KittiReader(out, "0005", crop=None)
    assert len(reader) == 2  # ids 5 and 6 of 0..11 carry depth, as in real KITTI
    frame = reader[0]
    expected = SyntheticWorld("street", 1_000_003, 64, 208).frame(5)
    assert frame.id.frame == "0000000005"
    assert np.array_equal(frame.rgb, expected.rgb)
    assert np.abs(frame.sparse_depth - expected.sparse_depth).max() <= 1 / 256
    assert np.abs(frame.gt_depth - expected.gt_depth).max() <= 1 / 256
    assert np.allclose(frame.K, expected.K, atol=1e-3)
    assert (out / "data_depth_velodyne" / "val").is_dir()  # a held-out seed goes to KITTI's val split


def test_synth_cli_refuses_a_non_empty_folder(tmp_path):
    mine = tmp_path / "notes.txt"
    mine.write_text("keep me")
    result = _run_cli(["synth", "--world", "room", "--frames", "2", "--out", str(tmp_path), "--size", "48x64"])
    assert result.exit_code == 2
    assert "not empty" in result.output
    assert mine.read_text() == "keep me" and sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt"]
    result = _run_cli(["synth", "--world", "room", "--frames", "2", "--out", str(tmp_path), "--size", "48x64",
                       "--overwrite", "--points", "150"])
    assert result.exit_code == 0, result.output
    from chadet_core.data.void import VoidReader

    frames = list(VoidReader(tmp_path, 150, sequence="seed0"))
    assert len(frames) == 2 and frames[0].pose is not None and mine.read_text() == "keep me"
