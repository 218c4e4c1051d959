"""Unsupervised training of CHADET (paper section IV-A): photometric + sparse + smoothness.

Batches are drawn by a generator seeded with (seed, step, rank), so a resumed run continues
exactly and every process of a distributed run sees different samples without a sampler state.
"""
from __future__ import annotations

import math
import random
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import torch
import torch.distributed as dist

from chadet_core.checkpoint import (load_training_checkpoint, save_pose_weights, save_training_checkpoint, save_weights,
                                   with_config_defaults_of_old_files)
from chadet_core.data.frame import Frame
from chadet_core.losses import LossWeights, UnsupervisedLoss
from chadet_core.model import Chadet, ChadetConfig, PoseNet

#: The paper's schedules as (first epoch, learning rate); KITTI over 60 epochs, indoor over 35.
PAPER_SCHEDULES: dict[str, list[tuple[int, float]]] = {
    "kitti": [(0, 5e-5), (3, 1e-4), (9, 1.5e-4), (21, 1e-4), (31, 5e-5), (46, 2e-5)],
    "indoor": [(0, 1e-4), (21, 1.5e-4)],
}
PAPER_EPOCHS = {"kitti": 60, "indoor": 35}
#: For short CPU runs on the synthetic worlds: (fraction of the run, learning rate).
SHORT_SCHEDULE: list[tuple[float, float]] = [(0.0, 2e-4), (0.05, 6e-4), (0.6, 3e-4), (0.85, 1e-4)]


@dataclass
class TrainConfig:
    """Everything that defines a run (stored in every checkpoint).

    Attributes:
        dataset: loss-weight and eval-range preset name (kitti, void, nyuv2, synthetic-street, ...).
        domain: model preset ('outdoor' or 'indoor'), see ChadetConfig.for_domain.
        steps: optimisation steps.
        schedule: 'kitti' / 'indoor' (the paper's, by epoch) or 'short' (by fraction of steps).
        crop: (height, width) random training crop; K follows the crop.
        known_poses: use the dataset's camera poses instead of the pose network.
        stage_weight: weight of the sparse-depth loss on each decoder stage's own estimate
            (deep supervision that makes the per-stage maps meaningful for inspection).
    """

    dataset: str = "synthetic-street"
    domain: str = "outdoor"
    steps: int = 1000
    batch_size: int = 4
    crop: tuple[int, int] = (224, 768)
    schedule: str = "short"
    steps_per_epoch: int = 0
    seed: int = 0
    known_poses: bool = False
    stage_weight: float = 0.1
    flip: bool = True
    checkpoint_every: int = 100
    log_every: int = 10
    loss_overrides: dict[str, float] = field(default_factory=dict)
    model_overrides: dict = field(default_factory=dict)

    def loss_weights(self) -> LossWeights:
        return LossWeights.for_dataset(self.dataset, **self.loss_overrides)

    def model_config(self) -> ChadetConfig:
        return ChadetConfig.for_domain(self.domain, **self.model_overrides)


def learning_rate(config: TrainConfig, step: int) -> float:
    """The learning rate at `step` under the configured schedule."""
    if config.schedule == "short":
        table = [(math.floor(f * config.steps), lr) for f, lr in SHORT_SCHEDULE]
        position = step
    elif config.schedule in PAPER_SCHEDULES:
        if config.steps_per_epoch <= 0:
            raise ValueError("the paper's schedules are by epoch: set steps_per_epoch")
        table, position = PAPER_SCHEDULES[config.schedule], step // config.steps_per_epoch
    else:
        raise ValueError(f"unknown schedule {config.schedule!r} (short, {', '.join(PAPER_SCHEDULES)})")
    lr = table[0][1]
    for start, value in table:
        if position >= start:
            lr = value
    return lr


def relative_pose(pose_t: np.ndarray, pose_s: np.ndarray) -> np.ndarray:
    """T_{t->s} = inv(P_s) P_t for camera-to-world poses: maps camera-t points into camera s."""
    return np.linalg.inv(pose_s) @ pose_t


def _frame_arrays(frame: Frame) -> tuple[np.ndarray, np.ndarray]:
    return frame.rgb.transpose(2, 0, 1).astype(np.float32) / 255.0, frame.sparse_depth[None]


def make_batch(frames: Sequence[Frame], config: TrainConfig, step: int, rank: int = 0) -> dict[str, torch.Tensor]:
    """Sample, crop and stack a batch, reproducibly from (seed, step, rank).

    Returns tensors: image (B,3,h,w), sparse (B,1,h,w), K (B,3,3), neighbours (B,2,3,h,w) and,
    with known poses, poses (B,2,4,4) = T_{t->s}.
    """
    rng = np.random.default_rng([config.seed, step, rank])
    crop_h, crop_w = config.crop
    images, sparses, Ks, neighbours, poses = [], [], [], [], []
    for index in rng.integers(0, len(frames), size=config.batch_size):
        frame = frames[int(index)]
        if len(frame.neighbours) < 2:
            raise ValueError(f"{frame.id}: training needs the neighbours t-1 and t+1")
        h, w = frame.size
        if crop_h > h or crop_w > w:
            raise ValueError(f"{frame.id}: crop {crop_h}x{crop_w} larger than the {h}x{w} frame")
        # Depth-completion crops keep the bottom (where the LiDAR is) more often than the sky.
        top = int(rng.integers(0, h - crop_h + 1))
        left = int(rng.integers(0, w - crop_w + 1))
        frame = frame.crop(top, left, crop_h, crop_w)
        image, sparse = _frame_arrays(frame)
        sources = [_frame_arrays(n)[0] for n in frame.neighbours[:2]]
        K = frame.K.copy()
        if config.known_poses:
            if frame.pose is None or any(n.pose is None for n in frame.neighbours[:2]):
                raise ValueError(f"{frame.id}: --known-poses needs camera poses for t-1, t, t+1")
            rel = [relative_pose(frame.pose, n.pose) for n in frame.neighbours[:2]]
        if config.flip and rng.random() < 0.5:
            # A horizontal flip mirrors the principal point and the x axis of the motion.
            image, sparse = image[..., ::-1], sparse[..., ::-1]
            sources = [s[..., ::-1] for s in sources]
            K[0, 2] = crop_w - 1 - K[0, 2]
            if config.known_poses:
                mirror = np.diag([-1.0, 1.0, 1.0, 1.0])
                rel = [mirror @ r @ mirror for r in rel]
        images.append(image.copy())
        sparses.append(sparse.copy())
        neighbours.append(np.stack([s.copy() for s in sources]))
        Ks.append(K)
        if config.known_poses:
            poses.append(np.stack(rel))
    batch = {
        "image": torch.from_numpy(np.stack(images)),
        "sparse": torch.from_numpy(np.stack(sparses)),
        "K": torch.from_numpy(np.stack(Ks)).float(),
        "neighbours": torch.from_numpy(np.stack(neighbours)),
    }
    if config.known_poses:
        batch["poses"] = torch.from_numpy(np.stack(poses)).float()
    return batch


def _rng_state() -> dict:
    return {"torch": torch.get_rng_state(), "numpy": np.random.get_state(), "python": random.getstate()}


def _set_rng_state(state: dict) -> None:
    torch.set_rng_state(state["torch"])
    np.random.set_state(state["numpy"])
    random.setstate(state["python"])


@dataclass
class StepLog:
    step: int
    lr: float
    terms: dict[str, float]
    samples_per_s: float


class _WithStages(torch.nn.Module):
    """Routes `forward_with_stages` through `forward`, which DistributedDataParallel hooks."""

    def __init__(self, model: Chadet) -> None:
        super().__init__()
        self.model = model

    def forward(self, image, sparse, K):
        return self.model.forward_with_stages(image, sparse, K)


class Trainer:
    """Trains the depth network (and the pose network unless poses are known).

    With torch.distributed initialised (torchrun), gradients are averaged across processes by
    DistributedDataParallel; only rank 0 writes files.
    """

    def __init__(self, config: TrainConfig, frames: Sequence[Frame], out_dir: str | Path, device: str = "cpu") -> None:
        self.config, self.frames, self.device = config, frames, torch.device(device)
        self.out_dir = Path(out_dir)
        self.distributed = dist.is_available() and dist.is_initialized()
        self.rank = dist.get_rank() if self.distributed else 0
        torch.manual_seed(config.seed)
        self.model = Chadet(config.model_config()).to(self.device)
        self.pose_net = None if config.known_poses else PoseNet().to(self.device)
        params = list(self.model.parameters()) + ([] if self.pose_net is None else list(self.pose_net.parameters()))
        self.optimizer = torch.optim.Adam(params, lr=learning_rate(config, 0), betas=(0.9, 0.99))
        self.loss = UnsupervisedLoss(config.loss_weights())
        self.step = 0
        self._forward: torch.nn.Module = _WithStages(self.model)
        self._pose = self.pose_net
        if self.distributed:
            from torch.nn.parallel import DistributedDataParallel as DDP
            # Without the stage loss the per-stage heads get no gradient, which DDP must be told.
            self._forward = DDP(self._forward, find_unused_parameters=config.stage_weight == 0)
            if self.pose_net is not None:
                self._pose = DDP(self.pose_net)

    @property
    def checkpoint_path(self) -> Path:
        return self.out_dir / "checkpoint.pt"

    def state(self) -> dict:
        return {
            "step": self.step,
            "train_config": asdict(self.config),
            "model_config": self.model.config.to_dict(),
            "model": self.model.state_dict(),
            "pose_net": None if self.pose_net is None else self.pose_net.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "rng": _rng_state(),
        }

    def save_checkpoint(self) -> None:
        if self.rank == 0:
            save_training_checkpoint(self.checkpoint_path, self.state())

    def resume(self, path: str | Path | None = None) -> None:
        """Continue from a checkpoint written by `save_checkpoint`.

        The training config must match, except `steps`: a run may be lengthened or cut short
        (the 'short' schedule then stretches to the new length from the step reached).
        """
        path = Path(path or self.checkpoint_path)
        state = load_training_checkpoint(path)
        stored = {**state["train_config"], "crop": tuple(state["train_config"]["crop"])}
        current = {**asdict(self.config), "crop": tuple(self.config.crop)}
        changed = sorted(k for k in stored if k != "steps" and stored[k] != current.get(k))
        if changed:
            raise ValueError(f"{path}: checkpoint was written with a different training config "
                             f"(differs in: {', '.join(changed)})")
        if state["step"] > self.config.steps:
            raise ValueError(f"{path}: checkpoint is at step {state['step']}, past --steps {self.config.steps}")
        stored_model = ChadetConfig.from_dict(with_config_defaults_of_old_files(state["model_config"]))
        if stored_model != self.model.config:
            built = self.model.config.to_dict()
            differ = ", ".join(f"{k}: checkpoint {v} vs this run {built[k]}" for k, v in stored_model.to_dict().items()
                               if built[k] != v)
            raise ValueError(f"{path}: checkpoint holds a different network than this run builds ({differ})")
        self.model.load_state_dict(state["model"])
        if self.pose_net is not None:
            self.pose_net.load_state_dict(state["pose_net"])
        self.optimizer.load_state_dict(state["optimizer"])
        _set_rng_state(state["rng"])
        self.step = state["step"]

    def train_step(self) -> dict[str, torch.Tensor]:
        cfg = self.config
        lr = learning_rate(cfg, self.step)
        for group in self.optimizer.param_groups:
            group["lr"] = lr
        batch = {k: v.to(self.device) for k, v in make_batch(self.frames, cfg, self.step, self.rank).items()}
        self._forward.train()
        if self._pose is not None:
            self._pose.train()
        depth, stage_depths = self._forward(batch["image"], batch["sparse"], batch["K"])
        if "poses" in batch:
            poses = batch["poses"]
        else:
            b, s = batch["neighbours"].shape[:2]
            target = batch["image"].repeat_interleave(s, dim=0)
            poses = self._pose(target, batch["neighbours"].flatten(0, 1)).reshape(b, s, 4, 4)
        total, terms = self.loss(batch["image"], batch["neighbours"], poses, depth, batch["sparse"], batch["K"])
        if cfg.stage_weight > 0:
            stage = self._stage_sparse_loss(stage_depths, batch["sparse"])
            total = total + cfg.stage_weight * stage
            terms["stages"] = stage.detach()
        self.optimizer.zero_grad(set_to_none=True)
        total.backward()
        self.optimizer.step()
        self.step += 1
        terms["lr"] = torch.tensor(lr)
        return terms

    @staticmethod
    def _stage_sparse_loss(stage_depths: list[torch.Tensor], sparse: torch.Tensor) -> torch.Tensor:
        from chadet_core.losses import sparse_depth_loss
        from chadet_core.model.positional import downsample_valid_mean

        losses = []
        h, w = sparse.shape[-2:]
        for depth in stage_depths:
            stride = (h + depth.shape[-2] - 1) // depth.shape[-2]
            pad_h, pad_w = depth.shape[-2] * stride - h, depth.shape[-1] * stride - w
            padded = torch.nn.functional.pad(sparse, (0, pad_w, 0, pad_h))
            losses.append(sparse_depth_loss(depth, downsample_valid_mean(padded, stride)))
        return torch.stack(losses).mean()

    def fit(self, on_log: Callable[[StepLog], None] | None = None,
            on_checkpoint: Callable[["Trainer"], None] | None = None) -> None:
        """Train until `config.steps`, checkpointing every `checkpoint_every` steps and at the end
        (`on_checkpoint(trainer)` runs after each, e.g. to log validation predictions)."""
        cfg = self.config
        window_start, window_samples = time.perf_counter(), 0
        while self.step < cfg.steps:
            terms = self.train_step()
            window_samples += cfg.batch_size
            if on_log is not None and (self.step % cfg.log_every == 0 or self.step == cfg.steps):
                elapsed = time.perf_counter() - window_start
                values = {k: float(v) for k, v in terms.items()}
                on_log(StepLog(self.step, values.pop("lr"), values, window_samples / max(elapsed, 1e-9)))
                window_start, window_samples = time.perf_counter(), 0
            if self.step % cfg.checkpoint_every == 0 or self.step == cfg.steps:
                self.save_checkpoint()
                if on_checkpoint is not None:
                    on_checkpoint(self)

    def export(self, weights_path: str | Path, info: dict, overwrite: bool = False) -> None:
        """Release weights (safetensors + config); the pose network beside it when trained."""
        if self.rank != 0:
            return
        weights_path = Path(weights_path)
        save_weights(weights_path, self.model, {"train_config": asdict(self.config), "step": self.step, **info}, overwrite)
        if self.pose_net is not None:
            pose_path = weights_path.with_name(weights_path.name.replace("chadet_", "posenet_", 1))
            if pose_path == weights_path:
                pose_path = weights_path.with_suffix(".posenet.safetensors")
            save_pose_weights(pose_path, self.pose_net, overwrite)
