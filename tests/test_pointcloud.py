"""Coloured point clouds from depth: geometry, the point budget and .ply export."""
from __future__ import annotations

import numpy as np
import pytest

from chadet_core.geometry.pointcloud import estimate_voxel_size, point_cloud

K = np.array([[100.0, 0.0, 32.0], [0.0, 100.0, 24.0], [0.0, 0.0, 1.0]])


def _rgb(h: int, w: int) -> np.ndarray:
    v, u = np.mgrid[0:h, 0:w]
    return np.stack([u % 256, v % 256, np.full_like(u, 7)], axis=-1).astype(np.uint8)


def test_under_budget_every_valid_pixel_becomes_its_point_with_its_colour():
    depth = np.full((48, 64), 5.0, np.float32)
    depth[0, :] = 0.0                     # invalid
    depth[1, :] = np.nan                  # invalid
    cloud = point_cloud(depth, _rgb(48, 64), K, max_points=10_000)
    assert len(cloud) == 46 * 64 and cloud.voxel_size == 0.0
    # Pixel (u, v) at depth z is at ((u - cx) z / fx, (v - cy) z / fy, z).
    i = np.flatnonzero((cloud.colors[:, 0] == 40) & (cloud.colors[:, 1] == 30))
    assert len(i) == 1
    np.testing.assert_allclose(cloud.positions[i[0]], [(40 - 32) * 5 / 100, (30 - 24) * 5 / 100, 5.0], atol=1e-5)


def test_pose_moves_points_into_the_world_frame():
    depth = np.full((48, 64), 2.0, np.float32)
    pose = np.eye(4)
    pose[:3, :3] = [[0, 0, 1], [0, 1, 0], [-1, 0, 0]]      # camera z -> world x
    pose[:3, 3] = [10.0, 0.0, 1.0]
    local = point_cloud(depth, _rgb(48, 64), K)
    world = point_cloud(depth, _rgb(48, 64), K, pose=pose)
    np.testing.assert_allclose(world.positions, local.positions @ pose[:3, :3].T + pose[:3, 3], atol=1e-5)
    np.testing.assert_allclose(world.positions[:, 0], 12.0, atol=1e-5)


def test_max_depth_drops_far_pixels_and_an_empty_map_gives_an_empty_cloud():
    depth = np.full((48, 64), 5.0, np.float32)
    depth[:, :32] = 90.0
    assert len(point_cloud(depth, _rgb(48, 64), K, max_depth=80.0)) == 48 * 32
    empty = point_cloud(np.zeros((48, 64), np.float32), _rgb(48, 64), K)
    assert empty.positions.shape == (0, 3) and empty.colors.shape == (0, 3)


@pytest.mark.parametrize("budget", [500, 3000, 20_000])
def test_voxel_downsampling_meets_the_budget_without_wasting_it(budget):
    # A KITTI-like scene: a road rising to the horizon and a wall, 352x1216 pixels.
    h, w = 352, 1216
    K_kitti = np.array([[721.5, 0.0, 608.0], [0.0, 721.5, 172.9], [0.0, 0.0, 1.0]])
    v = np.arange(h, dtype=np.float32)[:, None]
    road = np.where(v > 180, 1.65 * 721.5 / np.maximum(v - 172.9, 1.0), 0.0)
    depth = np.broadcast_to(np.where(road > 0, np.minimum(road, 40.0), 40.0), (h, w)).astype(np.float32)
    cloud = point_cloud(depth, np.zeros((h, w, 3), np.uint8), K_kitti, max_points=budget)
    assert 0.5 * budget <= len(cloud) <= budget
    assert cloud.voxel_size > 0


def test_voxel_estimate_grows_as_the_budget_shrinks():
    depth = np.random.default_rng(0).uniform(2.0, 60.0, 100_000)
    sizes = [estimate_voxel_size(depth, 700.0, target) for target in (40_000, 10_000, 1_000)]
    assert sizes[0] < sizes[1] < sizes[2]


def test_ply_export_round_trips_and_never_overwrites_silently(tmp_path):
    import open3d as o3d

    depth = np.full((48, 64), 3.0, np.float32)
    cloud = point_cloud(depth, _rgb(48, 64), K, max_points=800)
    path = tmp_path / "frame.ply"
    cloud.save_ply(path)
    back = o3d.io.read_point_cloud(str(path))
    np.testing.assert_allclose(np.asarray(back.points), cloud.positions, atol=1e-5)
    np.testing.assert_allclose(np.asarray(back.colors) * 255, cloud.colors, atol=0.51)
    with pytest.raises(FileExistsError):
        cloud.save_ply(path)
    cloud.save_ply(path, overwrite=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["frame.ply"]


def test_evenly_thinned_keeps_an_even_subset_within_the_budget():
    from chadet_core.geometry.pointcloud import PointCloud

    positions = np.arange(3000, dtype=np.float32).reshape(1000, 3)
    colors = np.tile(np.arange(1000, dtype=np.uint16)[:, None] % 256, (1, 3)).astype(np.uint8)
    cloud = PointCloud(positions, colors, voxel_size=0.2)
    thinned = cloud.evenly_thinned(100)
    assert len(thinned) == 100 and thinned.voxel_size == 0.2
    rows = thinned.positions[:, 0] / 3
    assert rows[0] == 0 and rows[-1] == 999 and np.ptp(np.diff(rows)) <= 1      # spread evenly, ends kept
    np.testing.assert_array_equal(thinned.colors, colors[rows.astype(int)])       # colours follow their points
    assert cloud.evenly_thinned(1000) is cloud
