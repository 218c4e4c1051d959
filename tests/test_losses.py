"""Warping and the unsupervised losses, checked on analytic scenes where both views are exact."""
from __future__ import annotations

import math

import pytest
import torch

from chadet_core.geometry.camera import backproject
from chadet_core.training.losses import (
    LossWeights,
    UnsupervisedLoss,
    inverse_depth_loss,
    photometric_loss,
    smoothness_loss,
    sparse_depth_loss,
    ssim,
)
from chadet_core.training.warping import inverse_warp

H, W = 48, 64


STEPS_OF_TRAINING = 80


def _K(batch: int = 1) -> torch.Tensor:
    K = torch.tensor([[50.0, 0.0, (W - 1) / 2], [0.0, 50.0, (H - 1) / 2], [0.0, 0.0, 1.0]])
    return K.expand(batch, 3, 3).clone()


def _pose(rx_deg: float, ry_deg: float, t: tuple[float, float, float]) -> torch.Tensor:
    """(4, 4) T_{t->s}: rotation about x then y, then translation."""
    ax, ay = math.radians(rx_deg), math.radians(ry_deg)
    rot_x = torch.tensor([[1, 0, 0], [0, math.cos(ax), -math.sin(ax)], [0, math.sin(ax), math.cos(ax)]])
    rot_y = torch.tensor([[math.cos(ay), 0, math.sin(ay)], [0, 1, 0], [-math.sin(ay), 0, math.cos(ay)]])
    T = torch.eye(4)
    T[:3, :3] = rot_y @ rot_x
    T[:3, 3] = torch.tensor(t)
    return T


# A plane n . X = d in camera t, textured by a smooth function of the 3D point, so that any view
# of it can be rendered exactly by ray casting (no forward warping needed).
PLANE_N = torch.tensor([0.1, -0.2, 1.0])
PLANE_D = 4.0


def _texture(points: torch.Tensor) -> torch.Tensor:
    """(3, N) points in camera t -> (3, N) colours in [0, 1], about 0.25 rad per pixel at 4 m."""
    x, y = points[0], points[1]
    return torch.stack(
        [0.5 + 0.2 * torch.sin(3.0 * x + 2.0 * y + c) + 0.15 * torch.cos(2.5 * y - 1.5 * x + 2 * c) for c in range(3)]
    )


def _rays(K: torch.Tensor) -> torch.Tensor:
    v, u = torch.meshgrid(torch.arange(H, dtype=torch.float32), torch.arange(W, dtype=torch.float32), indexing="ij")
    pixels = torch.stack([u, v, torch.ones_like(u)]).reshape(3, -1)
    return torch.linalg.inv(K[0]) @ pixels


def _render_pair(T_t_to_s: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Frame t, frame s (both (1, 3, H, W)) and the true depth of t (1, 1, H, W) of the plane."""
    K = _K()
    rays = _rays(K)
    depth = PLANE_D / (PLANE_N @ rays)
    image_t = _texture(rays * depth)
    R, t = T_t_to_s[:3, :3], T_t_to_s[:3, 3]
    centre_s = -R.T @ t
    dirs = R.T @ rays  # pixel rays of camera s, expressed in camera t
    lam = (PLANE_D - PLANE_N @ centre_s) / (PLANE_N @ dirs)
    image_s = _texture(centre_s[:, None] + lam * dirs)
    return image_t.reshape(1, 3, H, W), image_s.reshape(1, 3, H, W), depth.reshape(1, 1, H, W)


POSES = (_pose(1.0, 3.0, (0.4, 0.05, 0.1)), _pose(-1.0, -2.0, (-0.4, -0.05, -0.1)))


def _scene() -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """image_t (1,3,H,W), neighbours (1,2,3,H,W), poses (1,2,4,4), true depth (1,1,H,W)."""
    renders = [_render_pair(T) for T in POSES]
    image_t, depth = renders[0][0], renders[0][2]
    neighbours = torch.stack([r[1][0] for r in renders]).unsqueeze(0)
    return image_t, neighbours, torch.stack(POSES).unsqueeze(0), depth


def test_identity_pose_warp_is_identity() -> None:
    torch.manual_seed(0)
    source = torch.rand(2, 3, H, W)
    depth = 1 + 9 * torch.rand(2, 1, H, W)
    warped, valid = inverse_warp(source, depth, _K(2), torch.eye(4).expand(2, 4, 4))
    assert valid[..., 1:-1, 1:-1].all()
    torch.testing.assert_close(warped[..., 1:-1, 1:-1], source[..., 1:-1, 1:-1], atol=1e-5, rtol=0)


def test_warp_samples_shifted_source_and_masks_out_of_view() -> None:
    # Fronto-parallel plane at 4 m, camera moved so points shift by fx * 1 m / 4 m = 12.5 px.
    source = torch.arange(W, dtype=torch.float32).expand(1, 3, H, W).contiguous()
    depth = torch.full((1, 1, H, W), 4.0)
    T = _pose(0.0, 0.0, (1.0, 0.0, 0.0)).unsqueeze(0)
    warped, valid = inverse_warp(source, depth, _K(), T)
    u = torch.arange(W)
    assert torch.equal(valid[0, 0], (u + 12.5 <= W - 1).expand(H, W))
    torch.testing.assert_close(warped[0, :, :, : W - 13], (u[: W - 13] + 12.5).float().expand(3, H, W - 13))


def test_warp_masks_points_behind_the_source_camera() -> None:
    depth = torch.full((1, 1, H, W), 4.0)
    _, valid = inverse_warp(torch.rand(1, 3, H, W), depth, _K(), _pose(0.0, 0.0, (0.0, 0.0, -5.0)).unsqueeze(0))
    assert not valid.any()


def test_ssim_is_one_for_identical_images_and_lower_otherwise() -> None:
    torch.manual_seed(0)
    x = torch.rand(1, 3, 16, 16)
    torch.testing.assert_close(ssim(x, x), torch.ones_like(x))
    assert ssim(x, torch.rand(1, 3, 16, 16)).mean() < 0.5


def test_photometric_loss_near_zero_in_view_for_true_geometry_and_larger_for_wrong_depth() -> None:
    image_t, neighbours, poses, depth = _scene()
    K = _K()
    w = LossWeights.for_dataset("kitti")

    def in_view_colour_error(d: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
        """The colour term less what the out-of-view pixels add: the unwarped source's error."""
        floor = 0.0
        for s in range(2):
            _, valid = inverse_warp(neighbours[:, s], d, K, p[:, s])
            floor += ((image_t - neighbours[:, s]).abs().sum(1, keepdim=True) * ~valid).mean() / 2
        return photometric_loss(image_t, neighbours, p, d, K, 1.0, 0.0) - floor

    _, valid = inverse_warp(neighbours[:, 0], depth, K, poses[:, 0])
    assert valid.float().mean() > 0.7
    # Both views are exact renders, so the residual in view is only bilinear resampling error.
    true = in_view_colour_error(depth, poses)
    assert 0 <= true < 3e-3
    wrong_pose = poses.clone()
    wrong_pose[..., 0, 3] *= 1.3
    for wrong in (in_view_colour_error(depth * 0.85, poses), in_view_colour_error(depth * 1.15, poses),
                  in_view_colour_error(depth, wrong_pose)):
        assert wrong > 10 * true
    full = photometric_loss(image_t, neighbours, poses, depth, K, w.color, w.ssim)
    for d, p in ((depth * 0.85, poses), (depth * 1.15, poses), (depth, wrong_pose)):
        assert photometric_loss(image_t, neighbours, p, d, K, w.color, w.ssim) > full


def test_a_pose_that_moves_every_pixel_out_of_view_costs_the_still_cameras_error() -> None:
    # Left out, such pixels would make a pose far away free.
    image_t, neighbours, poses, depth = _scene()
    K, w = _K(), LossWeights.for_dataset("kitti")
    away = poses.clone()
    away[..., :3, 3] = torch.tensor([0.0, 0.0, -50.0])          # every point behind camera s
    assert not inverse_warp(neighbours[:, 0], depth, K, away[:, 0])[1].any()
    still = photometric_loss(image_t, neighbours, torch.eye(4).expand(1, 2, 4, 4), torch.full_like(depth, 1e6), K,
                             w.color, w.ssim)
    lost = photometric_loss(image_t, neighbours, away, depth, K, w.color, w.ssim)
    assert lost == pytest.approx(float(still), rel=1e-4)
    assert lost > 3 * photometric_loss(image_t, neighbours, poses, depth, K, w.color, w.ssim)
    away.requires_grad_()
    photometric_loss(image_t, neighbours, away, depth, K, w.color, w.ssim).backward()
    assert not away.grad.any()                                  # a constant: it pulls no pose


def test_photometric_gradient_reaches_depth_and_pose() -> None:
    image_t, neighbours, poses, depth = _scene()
    depth = (depth * 1.1).requires_grad_()
    poses = poses.clone().requires_grad_()
    photometric_loss(image_t, neighbours, poses, depth, _K(), 0.15, 0.95).backward()
    assert depth.grad is not None and depth.grad.abs().sum() > 0
    assert torch.isfinite(depth.grad).all()
    assert poses.grad is not None and poses.grad[..., :3, 3].abs().sum() > 0


def test_sparse_depth_loss_hand_example() -> None:
    depth = torch.tensor([[[[1.0, 2.0], [3.0, 4.0]]], [[[5.0, 5.0], [5.0, 5.0]]]], requires_grad=True)
    sparse = torch.tensor([[[[0.0, 2.5], [0.0, 3.0]]], [[[0.0, 0.0], [0.0, 0.0]]]])
    loss = sparse_depth_loss(depth, sparse)
    # Image 0: (|2 - 2.5| + |4 - 3|) / 2; image 1 has no point and is left out of the mean.
    assert loss.item() == pytest.approx(0.75)
    loss.backward()
    expected = torch.tensor([[[[0.0, -0.5], [0.0, 0.5]]], [[[0.0, 0.0], [0.0, 0.0]]]])
    torch.testing.assert_close(depth.grad, expected)


def test_inverse_depth_loss_hand_example_weighs_near_pixels_more() -> None:
    depth = torch.tensor([[[[2.0, 40.0], [5.0, 5.0]]]], requires_grad=True)
    reference = torch.tensor([[[[1.0, 50.0], [0.0, 0.0]]]])
    loss = inverse_depth_loss(depth, reference)
    # (|1000/2 - 1000/1| + |1000/40 - 1000/50|) / 2 = (500 + 5) / 2 1/km: the 1 m error near
    # the camera costs 100 times the 10 m error far away; empty reference pixels are left out.
    assert loss.item() == pytest.approx(252.5)
    loss.backward()
    assert depth.grad[0, 0, 1, 0] == 0 and depth.grad[0, 0, 1, 1] == 0
    assert abs(depth.grad[0, 0, 0, 0]) > 100 * abs(depth.grad[0, 0, 0, 1])


def test_sparse_depth_loss_is_zero_not_nan_without_points() -> None:
    depth = torch.rand(2, 1, 4, 4, requires_grad=True)
    loss = sparse_depth_loss(depth, torch.zeros(2, 1, 4, 4))
    assert loss.item() == 0.0
    loss.backward()
    assert torch.equal(depth.grad, torch.zeros_like(depth))


def test_smoothness_zero_for_constant_depth() -> None:
    torch.manual_seed(0)
    assert smoothness_loss(torch.full((2, 1, 8, 8), 3.0), torch.rand(2, 3, 8, 8)).item() == 0.0


def test_smoothness_hand_example_with_an_image_edge() -> None:
    depth = torch.tensor([[[[0.0, 1.0], [0.0, 3.0]]]], requires_grad=True)
    image = torch.zeros(1, 3, 2, 2)
    image[0, :2, 1, 1] = 0.9  # edge between the bottom pixels in 2 of 3 channels: mean |dI| = 0.6
    loss = smoothness_loss(depth, image)
    # x: mean(1 * |1 - 0|, exp(-0.6) * |3 - 0|); y: mean(1 * 0, exp(-0.6) * |3 - 1|).
    expected = (1 + 3 * math.exp(-0.6)) / 2 + (0 + 2 * math.exp(-0.6)) / 2
    assert loss.item() == pytest.approx(expected, rel=1e-6)
    loss.backward()
    assert depth.grad.abs().sum() > 0


def _scene_with_points() -> tuple[torch.Tensor, ...]:
    """`_scene` and every sixth pixel's true depth as the sparse input; torch seeded for a net."""
    image_t, neighbours, poses, true_depth = _scene()
    sparse = torch.zeros_like(true_depth)
    sparse[..., ::6, ::6] = true_depth[..., ::6, ::6]
    torch.manual_seed(0)
    return image_t, neighbours, poses, true_depth, sparse


def test_unsupervised_loss_combines_its_terms_and_reaches_every_parameter() -> None:
    image_t, neighbours, poses, true_depth, sparse = _scene_with_points()
    net = torch.nn.Sequential(torch.nn.Conv2d(4, 8, 3, padding=1), torch.nn.ReLU(), torch.nn.Conv2d(8, 1, 3, padding=1))
    depth = 1 + torch.nn.functional.softplus(net(torch.cat([image_t, sparse], dim=1)))
    weights = LossWeights.for_dataset("void")
    total, terms = UnsupervisedLoss(weights)(image_t, neighbours, poses, depth, sparse, _K())
    assert set(terms) == {"photometric", "color", "ssim", "sparse", "smoothness", "total"}
    assert all(not t.requires_grad for t in terms.values())
    assert terms["photometric"].item() == pytest.approx(0.15 * terms["color"].item() + 0.95 * terms["ssim"].item(), rel=1e-5)
    expected = terms["photometric"] + 1.0 * terms["sparse"] + 0.6 * terms["smoothness"]
    assert total.item() == pytest.approx(expected.item(), rel=1e-5)
    total.backward()
    for name, p in net.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, name


def test_unsupervised_loss_trains_a_tiny_network_toward_the_true_depth() -> None:
    image_t, neighbours, poses, true_depth, sparse = _scene_with_points()
    net = torch.nn.Sequential(torch.nn.Conv2d(4, 16, 3, padding=1), torch.nn.ReLU(), torch.nn.Conv2d(16, 1, 3, padding=1))
    loss = UnsupervisedLoss(LossWeights.for_dataset("void"))
    optimiser = torch.optim.Adam(net.parameters(), lr=1e-2)
    history, errors = [], []
    for _ in range(STEPS_OF_TRAINING):
        depth = 1 + torch.nn.functional.softplus(net(torch.cat([image_t, sparse], dim=1)))
        total, _ = loss(image_t, neighbours, poses, depth, sparse, _K())
        optimiser.zero_grad()
        total.backward()
        optimiser.step()
        history.append(total.item())
        errors.append((depth.detach() - true_depth).abs().mean().item())
    assert history[-1] < 0.5 * history[0], history
    assert errors[-1] < 0.5 * errors[0], errors


@pytest.mark.parametrize("term", ["photometric", "sparse", "smoothness"])
def test_each_weighted_term_alone_reaches_depth(term: str) -> None:
    image_t, neighbours, poses, true_depth = _scene()
    sparse = torch.zeros_like(true_depth)
    sparse[..., ::6, ::6] = true_depth[..., ::6, ::6]
    depth = (true_depth * 1.1).requires_grad_()
    only = {name: 0.0 for name in ("photometric", "sparse", "smoothness")} | {term: 1.0}
    weights = LossWeights.for_dataset("kitti", **only)
    total, _ = UnsupervisedLoss(weights)(image_t, neighbours, poses, depth, sparse, _K())
    total.backward()
    assert depth.grad.abs().sum() > 0


def test_loss_weight_presets_follow_the_paper() -> None:
    kitti = LossWeights.for_dataset("kitti")
    assert (kitti.photometric, kitti.color, kitti.ssim, kitti.sparse, kitti.smoothness) == (1.0, 0.15, 0.95, 0.60, 0.06)
    for name in ("void", "nyuv2", "synthetic-room"):
        w = LossWeights.for_dataset(name)
        assert (w.photometric, w.color, w.ssim, w.sparse, w.smoothness) == (1.0, 0.15, 0.95, 1.0, 0.6)
    assert LossWeights.for_dataset("synthetic-street") == kitti
    assert LossWeights.for_dataset("kitti", sparse=2.0).sparse == 2.0
    with pytest.raises(ValueError, match="known: kitti"):
        LossWeights.for_dataset("cityscapes")
    with pytest.raises(ValueError, match="smoothness"):
        LossWeights.for_dataset("kitti", smoothness=-1.0)


def test_unsupervised_loss_rejects_mismatched_shapes() -> None:
    image_t, neighbours, poses, depth = _scene()
    loss = UnsupervisedLoss(LossWeights.for_dataset("kitti"))
    with pytest.raises(ValueError, match="poses"):
        loss(image_t, neighbours, poses[:, :1], depth, torch.zeros_like(depth), _K())
    with pytest.raises(ValueError, match="neighbours"):
        loss(image_t, neighbours[0], poses, depth, torch.zeros_like(depth), _K())


def test_backproject_of_rendered_depth_lies_on_the_plane() -> None:
    # Guards the test scene itself: the analytic depth must put every pixel on the plane.
    _, _, _, depth = _scene()
    points = backproject(depth, _K()).reshape(3, -1)
    torch.testing.assert_close(PLANE_N @ points, torch.full((H * W,), PLANE_D))


def test_pose_regression_loss_is_relative_to_how_far_the_true_motion_moves_the_points() -> None:
    from chadet_core.training.losses import pose_regression_loss

    depth = torch.full((1, 1, H, W), 4.0)
    points = backproject(depth, _K()).flatten(2)
    valid = torch.ones(1, 1, H * W, dtype=torch.bool)
    for scale in (0.02, 1.0):       # a room's step and a street's: the same relative errors
        true = torch.stack([_pose(0.5, 3.0, (scale, 0.0, 2 * scale)), _pose(-1.0, 0.0, (0.0, scale, scale))])[None]
        assert pose_regression_loss(true, true, points, valid) == 0
        still = torch.eye(4).expand(1, 2, 4, 4)
        assert pose_regression_loss(still, true, points, valid) == pytest.approx(1.0)
    # Half a metre wrong on a metre's step: 0.5; a point left out of the mask does not count.
    true = torch.stack([_pose(0.0, 0.0, (1.0, 0.0, 0.0))] * 2)[None]
    wrong = true.clone()
    wrong[..., 0, 3] = 1.5
    assert pose_regression_loss(wrong, true, points, valid) == pytest.approx(0.5)
    far = torch.cat([points[..., :1] * 100, points[..., 1:]], dim=2)     # one point 400 m away
    rotated = torch.stack([_pose(0.0, 2.0, (1.0, 0.0, 0.0))] * 2)[None]
    masked = valid.clone()
    masked[..., 0] = False
    assert pose_regression_loss(rotated, true, far, masked) == pytest.approx(
        float(pose_regression_loss(rotated, true, points[..., 1:], valid[..., 1:])))
    assert torch.isfinite(pose_regression_loss(still, still, points, valid))
    with pytest.raises(ValueError, match="expected poses"):
        pose_regression_loss(torch.eye(4), torch.eye(4), points, valid)
