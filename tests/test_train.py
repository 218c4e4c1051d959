"""Trainer: the loss goes down, resume is exact, batches follow the crop, distributed replicas agree."""
from __future__ import annotations

import os
from dataclasses import replace

import numpy as np
import pytest
import torch
import torch.multiprocessing as mp

from chadet_core.data import Frame, FrameId
from chadet_core.errors import UserInputError
from chadet_core.model import Chadet, ChadetConfig
from chadet_core.training.train import TrainConfig, Trainer, learning_rate, make_batch, relative_pose

H, W = 64, 96
K = np.array([[60.0, 0.0, 47.5], [0.0, 60.0, 31.5], [0.0, 0.0, 1.0]])


def _render_plane(cam_x: float, depth: float = 8.0, seed: int = 0) -> Frame:
    """A camera at (cam_x, 0, 0) looking down +z at a textured plane z = depth: exact images."""
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    X = (u - K[0, 2]) / K[0, 0] * depth + cam_x
    Y = (v - K[1, 2]) / K[1, 1] * depth
    texture = 0.5 + 0.25 * np.sin(3.1 * X) * np.cos(2.3 * Y) + 0.2 * np.sin(7.0 * X + 1.3 * Y)
    rgb = (np.clip(np.stack([texture, texture ** 2, 1 - texture], -1), 0, 1) * 255).astype(np.uint8)
    rng = np.random.default_rng(seed)
    sparse = np.where(rng.random((H, W)) < 0.05, depth, 0.0).astype(np.float32)
    pose = np.eye(4)
    pose[0, 3] = cam_x
    return Frame(rgb, sparse, K.copy(), FrameId("test", "plane", f"{cam_x:+.2f}"),
                 gt_depth=np.full((H, W), depth, np.float32), pose=pose)


def _frames() -> list[Frame]:
    views = [_render_plane(x, seed=i) for i, x in enumerate(np.linspace(-0.6, 0.6, 5))]
    frames = []
    for i in range(1, 4):
        frames.append(replace(views[i], neighbours=[views[i - 1], views[i + 1]]))
    return frames


def _config(**kw) -> TrainConfig:
    base = dict(dataset="synthetic-street", domain="outdoor", steps=40, batch_size=2, crop=(48, 80),
                checkpoint_every=1000, log_every=1, known_poses=True)
    return TrainConfig(**{**base, **kw})


def test_relative_pose_maps_camera_t_points_into_camera_s():
    t, s = np.eye(4), np.eye(4)
    s[0, 3] = 1.0                         # camera s is 1 m to the right
    point_in_t = np.array([0.0, 0.0, 5.0, 1.0])
    assert np.allclose(relative_pose(t, s) @ point_in_t, [-1.0, 0.0, 5.0, 1.0])


def test_batches_are_reproducible_and_cropped_with_k():
    frames = _frames()
    a, b = make_batch(frames, _config(), 3), make_batch(frames, _config(), 3)
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert a["image"].shape == (2, 3, 48, 80) and a["neighbours"].shape == (2, 2, 3, 48, 80)
    assert a["poses"].shape == (2, 2, 4, 4)
    # Whatever the crop and flip, K keeps the principal point inside the crop.
    assert ((a["K"][:, 0, 2] > 0) & (a["K"][:, 0, 2] < 80)).all()
    assert not torch.equal(a["image"], make_batch(frames, _config(), 4)["image"])


def test_loss_goes_down(tmp_path):
    # The paper's network: the default one starts at the quasi-dense map, whose loss on these
    # tiny frames is already near its floor. The hidden-point term is the one the paper lacks.
    trainer = Trainer(_config(network="chadet-paper", supervision="holdout"), _frames(), tmp_path)
    totals, hidden = [], []
    trainer.fit(lambda log: (totals.append(log.terms["total"]), hidden.append(log.terms["hidden"])))
    assert len(totals) == 40
    assert np.mean(totals[-5:]) < 0.5 * np.mean(totals[:5]), totals
    assert np.mean(hidden[-5:]) < 0.5 * np.mean(hidden[:5]), hidden


def test_ground_truth_supervision_needs_no_neighbours_and_learns(tmp_path):
    frames = [replace(f, neighbours=[]) for f in _frames()]
    trainer = Trainer(_config(network="chadet-paper", supervision="gt", known_poses=False), frames, tmp_path)
    assert trainer.pose_net is None
    losses = []
    trainer.fit(lambda log: losses.append(log.terms["gt"]))
    assert np.mean(losses[-5:]) < 0.5 * np.mean(losses[:5]), losses
    with pytest.raises(ValueError, match="needs ground truth"):
        make_batch([replace(f, gt_depth=None) for f in frames], _config(supervision="gt"), 0)
    with pytest.raises(ValueError, match="inverse_weight must be >= 0"):
        _config(supervision="gt", inverse_weight=-1.0)
    with pytest.raises(ValueError, match=r"neighbours t-1 and t\+1"):
        make_batch(frames, _config(supervision="holdout"), 0)


def test_the_inverse_depth_term_is_added_to_the_gt_loss_and_goes_down(tmp_path):
    frames = [replace(f, neighbours=[]) for f in _frames()]
    config = _config(network="chadet-paper", supervision="gt", known_poses=False, inverse_weight=0.5)
    trainer = Trainer(config, frames, tmp_path)
    logs = []
    trainer.fit(lambda log: logs.append(log.terms))
    first = logs[0]
    assert float(first["total"]) == pytest.approx(float(first["gt"]) + 0.5 * float(first["inverse"]), rel=1e-5)
    inverse = [float(t["inverse"]) for t in logs]
    assert np.mean(inverse[-5:]) < 0.5 * np.mean(inverse[:5]), inverse


def test_holdout_batches_hide_points_from_the_input_and_augment_only_the_input():
    frames = _frames()
    config = _config(supervision="holdout", hidden_fraction=0.5, flip=False)
    batch = make_batch(frames, config, 5)
    sparse, hidden = batch["sparse"], batch["hidden"]
    assert not ((sparse > 0) & (hidden > 0)).any()                  # disjoint
    assert (hidden > 0).sum() > 0.3 * ((sparse > 0) | (hidden > 0)).sum()
    assert torch.all((sparse[sparse > 0] == 8.0)) and torch.all(hidden[hidden > 0] == 8.0)
    # The photometric loss sees frame t as it is; the network an augmented copy of it.
    assert not torch.equal(batch["image"], batch["target"])
    plain = make_batch(frames, replace(config, augment=False), 5)
    assert torch.equal(plain["image"], plain["target"])
    # The first sample is cropped before any augmentation draw, so both batches show the same view.
    assert torch.equal(plain["target"][0], batch["target"][0])


def test_paper_recipe():
    config = TrainConfig.paper("kitti", "outdoor", steps_per_epoch=10, steps=20)
    assert (config.supervision, config.augment, config.schedule, config.crop) == ("unsupervised", False, "kitti", (224, 768))
    assert config.network == "chadet-paper" and config.model_config() == ChadetConfig.paper("outdoor")
    assert TrainConfig.paper("void", "indoor").crop == (480, 640)
    with pytest.raises(ValueError, match="supervision must be one of"):
        TrainConfig(supervision="magic")
    with pytest.raises(ValueError, match="network must be one of chadet, chadet-paper, got 'resnet'"):
        TrainConfig(network="resnet")


def test_a_default_run_builds_the_shipped_network_of_its_domain():
    for domain in ("outdoor", "indoor"):
        assert TrainConfig(domain=domain).model_config() == ChadetConfig.for_domain(domain)
    tuned = TrainConfig(model_overrides={"drop_path": 0.2}).model_config()
    assert tuned == replace(ChadetConfig.for_domain("outdoor"), drop_path=0.2)


def test_pose_network_path_trains(tmp_path):
    from chadet_core.inference.weights import load_pose_weights

    trainer = Trainer(_config(steps=3, known_poses=False), _frames(), tmp_path)
    assert trainer.pose_net is not None
    start = {name: tensor.clone() for name, tensor in trainer.pose_net.state_dict().items()}
    trainer.fit()
    assert trainer.step == 3
    changed = [name for name, tensor in trainer.pose_net.state_dict().items()
               if tensor.is_floating_point() and not torch.equal(tensor, start[name])]
    assert len(changed) > len(start) // 2, changed            # the optimiser moved the pose network
    trainer.export(tmp_path / "chadet_x.safetensors", {})
    written = load_pose_weights(tmp_path / "posenet_x.safetensors").state_dict()
    for name, tensor in trainer.pose_net.state_dict().items():
        assert torch.equal(written[name], tensor.half().float()), name     # stored in float16


def test_pose_only_trains_the_pose_network_against_a_frozen_depth_network(tmp_path):
    from chadet_core.inference.weights import load_pose_weights, read_pose_metadata, save_weights

    torch.manual_seed(2)
    release = Chadet(_config().model_config())
    release.train()
    with torch.no_grad():       # BatchNorm statistics other than the initial ones, to see them kept
        release(*(torch.rand(2, 3, 48, 80), torch.rand(2, 1, 48, 80) * 10, torch.tensor(K, dtype=torch.float32)))
        # The output head zeroed leaves the pull-push prior, exact on these planes (one depth):
        # a depth network that is right, so the photometric loss can only fall by the motion.
        release.output_head.weight.zero_()
        release.output_head.bias.zero_()
    save_weights(tmp_path / "release.safetensors", release.eval())
    config = _config(steps=60, known_poses=False, supervision="unsupervised", augment=False, pose_only=True,
                     init_weights=str(tmp_path / "release.safetensors"), flip=False)
    trainer = Trainer(config, _frames(), tmp_path / "run")
    pose_start = {name: tensor.clone() for name, tensor in trainer.pose_net.state_dict().items()}
    photometric = []
    trainer.fit(on_log=lambda log: photometric.append(log.terms["photometric"]))
    for name, tensor in release.state_dict().items():       # weights and BatchNorm buffers alike
        assert torch.equal(trainer.model.state_dict()[name], tensor), name
    assert all(not p.requires_grad for p in trainer.model.parameters())
    assert not torch.equal(trainer.pose_net.to_pose.weight, pose_start["to_pose.weight"])
    assert np.mean(photometric[-10:]) < 0.8 * np.mean(photometric[:10]), photometric
    (tmp_path / "out").mkdir()
    trainer.export(tmp_path / "out" / "posenet_x.safetensors", {"note": "test"})
    assert [p.name for p in (tmp_path / "out").iterdir()] == ["posenet_x.safetensors"]   # no depth file
    written = load_pose_weights(tmp_path / "out" / "posenet_x.safetensors").state_dict()
    assert all(torch.equal(written[k], v.half().float()) for k, v in trainer.pose_net.state_dict().items())
    info = read_pose_metadata(tmp_path / "out" / "posenet_x.safetensors")
    assert info["step"] == 60 and info["train_config"]["pose_only"] and info["note"] == "test"
    for refused in (dict(init_weights=None), dict(known_poses=True)):
        with pytest.raises(UserInputError, match="pose_only"):
            replace(config, **refused)


def test_export_can_recompute_the_batchnorm_statistics_and_leaves_the_run_alone(tmp_path):
    from chadet_core.inference.weights import load_weights, read_weights_metadata
    from chadet_core.training.precise_bn import recalibrate_batchnorm

    frames = [replace(f, neighbours=[]) for f in _frames()]
    trainer = Trainer(_config(steps=4, supervision="gt", known_poses=False, model_overrides={"drop_path": 0.2}),
                      frames, tmp_path)
    trainer.fit()
    trained = {k: v.clone() for k, v in trainer.model.state_dict().items()}
    trainer.export(tmp_path / "chadet_plain.safetensors", {})
    trainer.export(tmp_path / "chadet_recal.safetensors", {}, recalibrate_batches=3)
    assert all(torch.equal(v, trainer.model.state_dict()[k]) for k, v in trained.items())    # the run's net untouched
    plain, recal = (load_weights(tmp_path / f"chadet_{n}.safetensors").state_dict() for n in ("plain", "recal"))
    stats = [k for k in plain if k.endswith("running_mean")]
    assert stats and all(torch.equal(plain[k], trained[k]) for k in plain)
    assert all(torch.equal(plain[k], recal[k]) for k in plain if "running" not in k and "num_batches" not in k)
    assert sum(not torch.equal(plain[k], recal[k]) for k in stats) > len(stats) // 2
    assert read_weights_metadata(tmp_path / "chadet_recal.safetensors")["info"]["batchnorm_recalibrated_batches"] == 3
    # The statistics are the plain mean over the batches training would draw next, without drop-path.
    expected = Chadet(trainer.model.config.for_inference)
    expected.load_state_dict(trained)
    batches = [make_batch(frames, trainer.config, 4 + i) for i in range(3)]
    recalibrate_batchnorm(expected, ((b["image"], b["sparse"], b["K"]) for b in batches))
    for k in stats:
        # Up to float rounding: the trainer's copy runs channels-last (on one thread the two
        # layouts' sums differed by up to 1.3e-4 in one running mean).
        torch.testing.assert_close(recal[k], expected.state_dict()[k], rtol=1e-3, atol=1e-3, msg=k)
    with pytest.raises(UserInputError, match="at least one batch"):
        trainer.recalibrated_model(0)


def test_resume_continues_exactly(tmp_path):
    straight = Trainer(_config(steps=6), _frames(), tmp_path / "a")
    straight.fit()
    first = Trainer(_config(steps=6, checkpoint_every=3), _frames(), tmp_path / "b")
    for _ in range(3):
        first.train_step()
    first.save_checkpoint()
    resumed = Trainer(_config(steps=6, checkpoint_every=3), _frames(), tmp_path / "b")
    resumed.resume()
    assert resumed.step == 3
    resumed.fit()
    for (name, a), b in zip(straight.model.state_dict().items(), resumed.model.state_dict().values()):
        torch.testing.assert_close(a, b, rtol=0, atol=0, msg=name)


def test_a_run_with_scale_augmentation_resumes_and_refuses_another_range(tmp_path):
    config = _config(steps=2, crop=(32, 48), scale=(0.5, 1.0))
    Trainer(config, _frames(), tmp_path).fit()
    resumed = Trainer(replace(config, steps=3), _frames(), tmp_path)
    resumed.resume()
    assert resumed.step == 2
    with pytest.raises(ValueError, match="scale"):
        Trainer(replace(config, scale=(0.7, 1.0)), _frames(), tmp_path).resume()


def test_resume_refuses_a_different_config(tmp_path):
    t = Trainer(_config(steps=2), _frames(), tmp_path)
    t.fit()
    other = Trainer(_config(steps=2, batch_size=3), _frames(), tmp_path)
    with pytest.raises(ValueError, match="batch_size"):
        other.resume()


def test_resume_refuses_a_checkpoint_of_another_network(tmp_path):
    from chadet_core.inference.weights import load_training_checkpoint, save_training_checkpoint

    Trainer(_config(steps=2), _frames(), tmp_path).fit()
    state = load_training_checkpoint(tmp_path / "checkpoint.pt")
    state["model_config"]["qk_ratio"] = 0.5
    save_training_checkpoint(tmp_path / "checkpoint.pt", state)
    with pytest.raises(ValueError, match="different network.*qk_ratio: checkpoint 0.5"):
        Trainer(_config(steps=4), _frames(), tmp_path).resume()


def test_learning_rate_schedules_follow_the_paper():
    kitti = TrainConfig(schedule="kitti", steps_per_epoch=10, steps=600)
    assert [learning_rate(kitti, e * 10) for e in (0, 3, 9, 21, 31, 46, 59)] == [5e-5, 1e-4, 1.5e-4, 1e-4, 5e-5, 2e-5, 2e-5]
    indoor = TrainConfig(schedule="indoor", steps_per_epoch=10, steps=350)
    assert learning_rate(indoor, 200) == 1e-4 and learning_rate(indoor, 210) == 1.5e-4


def test_the_short_schedule_follows_the_fractions_of_the_run():
    run = TrainConfig(schedule="short", steps=1000)
    assert [learning_rate(run, s) for s in (0, 49, 50, 599, 600, 849, 850, 999)] == [
        2e-4, 2e-4, 6e-4, 6e-4, 3e-4, 3e-4, 1e-4, 1e-4]
    # Stretched to a longer run, the same fractions fall on later steps.
    assert learning_rate(replace(run, steps=2000), 600) == 6e-4


def test_a_flip_mirrors_the_images_the_principal_point_and_the_motion():
    frames = _frames()
    config = _config(augment=False, supervision="holdout", hidden_fraction=0.0)
    # The first sample's crop is drawn before its flip: with and without flips it is the same view.
    for step in range(40):
        flipped, plain = make_batch(frames, config, step), make_batch(frames, replace(config, flip=False), step)
        if not torch.equal(flipped["image"][0], plain["image"][0]):
            break
    else:
        pytest.fail("no flip in 40 batches")
    assert torch.equal(flipped["image"][0], plain["image"][0].flip(-1))
    assert torch.equal(flipped["sparse"][0], plain["sparse"][0].flip(-1))
    assert torch.equal(flipped["neighbours"][0], plain["neighbours"][0].flip(-1))
    width = config.crop[1]
    assert flipped["K"][0, 0, 2] == pytest.approx(width - 1 - float(plain["K"][0, 0, 2]))
    mirror = torch.diag(torch.tensor([-1.0, 1.0, 1.0, 1.0]))
    torch.testing.assert_close(flipped["poses"][0], mirror @ plain["poses"][0] @ mirror)
    # The cameras move along x here (t-1 and t+1 at -0.3 and +0.3 m): the flip reverses that.
    assert torch.sign(flipped["poses"][0, :, 0, 3]).tolist() == (-torch.sign(plain["poses"][0, :, 0, 3])).tolist()


def _ddp_worker(rank: int, world: int, init_file: str, out_dir: str) -> None:
    import torch.distributed as dist

    torch.set_num_threads(1)
    dist.init_process_group("gloo", init_method=f"file://{init_file}", rank=rank, world_size=world)
    trainer = Trainer(_config(steps=3), _frames(), out_dir)
    start = torch.cat([p.detach().flatten() for p in trainer.model.parameters()])
    trainer.fit()
    flat = torch.cat([p.detach().flatten() for p in trainer.model.parameters()])
    gathered = [torch.zeros_like(flat) for _ in range(world)]
    dist.all_gather(gathered, flat)
    if rank == 0:
        torch.save({"replicas": gathered, "start": start}, os.path.join(out_dir, "replicas.pt"))
    trainer.close()
    assert not dist.is_initialized()


def test_two_process_training_keeps_replicas_identical(tmp_path):
    mp.spawn(_ddp_worker, args=(2, str(tmp_path / "init"), str(tmp_path)), nprocs=2, join=True)
    result = torch.load(tmp_path / "replicas.pt")
    a, b = result["replicas"]
    assert torch.equal(a, b)
    assert not torch.equal(a, result["start"])          # they did train
    assert (tmp_path / "checkpoint.pt").is_file()


def test_resume_may_change_the_length_of_the_run(tmp_path):
    Trainer(_config(steps=4), _frames(), tmp_path).fit()
    longer = Trainer(_config(steps=6), _frames(), tmp_path)
    longer.resume()
    assert longer.step == 4
    longer.fit()
    assert longer.step == 6
    with pytest.raises(ValueError, match="past --steps"):
        Trainer(_config(steps=3), _frames(), tmp_path).resume()


def test_fine_tuning_starts_from_release_weights_at_a_scaled_learning_rate(tmp_path):
    from chadet_core.inference.weights import load_weights, save_weights
    from chadet_core.model import Chadet

    torch.manual_seed(1)
    release = Chadet(_config().model_config())
    save_weights(tmp_path / "release.safetensors", release)
    tuned = Trainer(_config(steps=2, init_weights=str(tmp_path / "release.safetensors"), lr_scale=0.25),
                    _frames(), tmp_path / "run")
    for name, tensor in release.state_dict().items():
        assert torch.equal(tuned.model.state_dict()[name], tensor), name
    assert learning_rate(tuned.config, 0) == pytest.approx(0.25 * learning_rate(_config(steps=2), 0))
    tuned.fit()
    assert not torch.equal(tuned.model.output_head.weight, release.output_head.weight)
    # Fine-tuning trains the network stored in the file (an earlier release's, other widths) ...
    small = replace(_config().model_config(), channels=(8, 16, 32, 64))
    save_weights(tmp_path / "small.safetensors", Chadet(small))
    assert Trainer(_config(init_weights=str(tmp_path / "small.safetensors")), _frames(),
                   tmp_path / "run2").model.config == small
    # ... and a run that asks for another network is refused with what differs.
    with pytest.raises(ValueError, match=r"small.safetensors: holds a different network .*channels.*--init-partial"):
        Trainer(_config(init_weights=str(tmp_path / "small.safetensors"),
                        model_overrides={"channels": (16, 32, 64, 128)}), _frames(), tmp_path / "run2b")
    # --init-partial: network surgery from the narrow file into the default widths.
    grafted = Trainer(_config(steps=2, init_weights=str(tmp_path / "small.safetensors"), init_partial=True),
                      _frames(), tmp_path / "run4")
    assert grafted.model.config == _config().model_config()
    start = grafted.partial_start
    assert "channels" in start.differ
    small_state = Chadet(small).state_dict()
    for name, tensor in grafted.model.state_dict().items():
        if name not in start.fresh:
            assert small_state[name].shape == tensor.shape, name
    assert start.fresh and start.copied == len(grafted.model.state_dict()) - len(start.fresh)
    # Drop-path is a training setting: release weights fine-tune with it.
    dropping = Trainer(_config(steps=2, init_weights=str(tmp_path / "release.safetensors"),
                               model_overrides={"drop_path": 0.3}), _frames(), tmp_path / "run3")
    assert dropping.model.config.drop_path == 0.3
    assert [stage.drop_path.rate for stage in dropping.model.stages][-1] == pytest.approx(0.3)   # the finest
    # Its release weights describe the network for inference, without the training setting.
    save_weights(tmp_path / "tuned.safetensors", dropping.model)
    assert load_weights(tmp_path / "tuned.safetensors").config == _config().model_config()


def test_resized_sparse_depth_moves_points_and_keeps_the_nearest():
    from chadet_core.data.frame import resize_sparse_depth

    sparse = np.zeros((4, 6), np.float32)
    sparse[0, 0], sparse[1, 1] = 5.0, 3.0      # one 2x2 cell at half size: the nearer one wins
    sparse[3, 5] = 7.0
    half = resize_sparse_depth(sparse, 2, 3)
    assert half.tolist() == [[3.0, 0.0, 0.0], [0.0, 0.0, 7.0]]
    # Enlarging never invents points: each moves to the pixel holding its centre.
    double = resize_sparse_depth(sparse, 8, 12)
    assert np.count_nonzero(double) == 3 and double[1, 1] == 5.0 and double[3, 3] == 3.0 and double[7, 11] == 7.0


def test_a_resized_frame_keeps_each_point_on_its_ray():
    frame = _frames()[0]
    small = frame.resize(32, 48)
    assert small.rgb.shape == (32, 48, 3) and small.gt_depth.shape == (32, 48)
    assert all(n.rgb.shape == (32, 48, 3) for n in small.neighbours)
    np.testing.assert_allclose(small.K[[0, 1], [0, 1]], frame.K[[0, 1], [0, 1]] / 2)
    # The ray through an old pixel centre lands inside the new pixel its point moved to.
    rows, cols = np.nonzero(frame.sparse_depth)
    rays = np.linalg.inv(frame.K) @ np.stack([cols, rows, np.ones_like(cols)]).astype(np.float64)
    projected = small.K @ rays
    new_cols, new_rows = np.rint(projected[0]).astype(int), np.rint(projected[1]).astype(int)
    assert (small.sparse_depth[new_rows, new_cols] > 0).all()
    assert set(np.unique(small.gt_depth)) == {8.0} and set(np.unique(small.sparse_depth)) == {0.0, 8.0}


def test_scale_augmentation_resizes_the_crop_and_its_intrinsics():
    frames = _frames()
    config = _config(crop=(32, 48), scale=(0.5, 0.5), flip=False, augment=False, supervision="gt")
    batch = make_batch(frames, config, 0)
    # A factor of 0.5 makes the 32x48 crop cover the whole 64x96 frame: focal lengths halve.
    assert batch["image"].shape == (2, 3, 32, 48) and batch["gt"].shape == (2, 1, 32, 48)
    torch.testing.assert_close(batch["K"][:, 0, 0], torch.full((2,), 30.0))
    torch.testing.assert_close(batch["K"][:, 1, 2], torch.full((2,), (31.5 + 0.5) / 2 - 0.5))
    assert ((batch["sparse"] == 0) | (batch["sparse"] == 8.0)).all() and (batch["sparse"] > 0).any()
    # Drawn per sample within the range, and reproducible.
    varied = _config(crop=(32, 48), scale=(0.5, 1.5), flip=False)
    focals = torch.cat([make_batch(frames, varied, step)["K"][:, 0, 0] for step in range(6)])
    assert focals.min() >= 30.0 - 1e-4 and focals.max() <= 90.0 + 1e-4 and focals.unique().numel() > 3
    assert torch.equal(make_batch(frames, varied, 3)["image"], make_batch(frames, varied, 3)["image"])
    with pytest.raises(UserInputError, match="scale"):
        _config(scale=(1.0, 0.5))


def test_pose_only_under_gt_regresses_the_known_poses_without_a_depth_network(tmp_path):
    from chadet_core.evaluation.poses import score_motion
    from chadet_core.inference.poses import frame_motion

    # Frames with known poses and no ground-truth depth (a folder with poses.txt): no depth is needed.
    frames = [replace(f, gt_depth=None, neighbours=[replace(n, gt_depth=None) for n in f.neighbours]) for f in _frames()]
    config = _config(steps=120, known_poses=False, supervision="gt", pose_only=True, lr_scale=3.0)
    trainer = Trainer(config, frames, tmp_path / "run")
    depth_start = {k: v.clone() for k, v in trainer.model.state_dict().items()}
    losses = []
    trainer.fit(on_log=lambda log: losses.append(log.terms["pose"]))
    assert all(torch.equal(v, depth_start[k]) for k, v in trainer.model.state_dict().items())
    assert np.mean(losses[-10:]) < 0.3 * np.mean(losses[:10]), losses
    # The views 0.3 m apart sideways: the learned motion is close to the truth, a still camera is not.
    views = [_render_plane(x, seed=i) for i, x in enumerate(np.linspace(-0.6, 0.6, 5))]
    learned = score_motion(views, lambda f, p: frame_motion(trainer.pose_net.eval(), f, p))
    assert np.mean([r["translation_m"] for r in learned]) < 0.1          # a still camera: 0.3
    with pytest.raises(UserInputError, match="pose_only"):
        replace(config, supervision="holdout")          # the photometric way needs a depth network


def test_a_pose_network_file_starts_the_pose_network(tmp_path):
    from chadet_core.inference.weights import save_pose_weights
    from chadet_core.model import PoseNet

    torch.manual_seed(3)
    start = PoseNet()
    torch.nn.init.normal_(start.to_pose.weight, std=0.01)
    save_pose_weights(tmp_path / "posenet_x.safetensors", start)
    trainer = Trainer(_config(steps=1, known_poses=False, pose_init=str(tmp_path / "posenet_x.safetensors")),
                      _frames(), tmp_path / "run")
    assert all(torch.equal(v, start.state_dict()[k].half().float()) for k, v in trainer.pose_net.state_dict().items())

