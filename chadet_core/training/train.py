"""Training of CHADET (paper section IV-A).

Three signals (`TrainConfig.supervision`):
- `unsupervised`: the paper's photometric + sparse-depth + smoothness loss;
- `holdout` (default): the same, plus an L1 on sparse points hidden from the network's input.
  The sparse loss alone is met by any interpolation that passes through its input points; the
  hidden points ask the network to predict depth where it has none, from the image and the
  points around, and need nothing but the sparse input (any dataset);
- `gt`: L1 on dense ground truth (the synthetic worlds), for pretraining.

Batches are drawn by a generator seeded with (seed, step, rank), so a resumed run continues
exactly and every process of a distributed run sees different samples without a sampler state.
"""
from __future__ import annotations

import gc
import math
import random
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import torch
import torch.distributed as dist

from chadet_core.data.frame import Frame
from chadet_core.errors import UserInputError
from chadet_core.geometry.camera import backproject, relative_pose
from chadet_core.inference.predictor import memory_format_for
from chadet_core.inference.weights import (
    load_pose_weights,
    load_training_checkpoint,
    load_weights,
    read_weights_metadata,
    save_pose_weights,
    save_training_checkpoint,
    save_weights,
)
from chadet_core.model import NETWORKS, Chadet, ChadetConfig, PoseNet, network_config
from chadet_core.model.positional import downsample_valid_mean
from chadet_core.training.augment import PhotometricAugment, drop_points, split_points
from chadet_core.training.losses import (
    LossWeights,
    UnsupervisedLoss,
    boundary_mask,
    depth_rmse_loss,
    inverse_depth_loss,
    pose_regression_loss,
    sparse_depth_loss,
)
from chadet_core.training.precise_bn import recalibrate_batchnorm

#: The paper's schedules as (first epoch, learning rate); KITTI over 60 epochs, indoor over 35.
PAPER_SCHEDULES: dict[str, list[tuple[int, float]]] = {
    "kitti": [(0, 5e-5), (3, 1e-4), (9, 1.5e-4), (21, 1e-4), (31, 5e-5), (46, 2e-5)],
    "indoor": [(0, 1e-4), (21, 1.5e-4)],
}
SUPERVISION = ("unsupervised", "holdout", "gt")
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
        scale: (low, high) range of a per-sample resize factor, drawn log-uniformly: the crop
            then covers crop / factor pixels of the frame, resized to `crop` (`Frame.resize`:
            K, sparse points and ground truth follow), so the network sees the same scene at
            other resolutions and focal lengths in pixels. (1, 1) = off.
        known_poses: use the dataset's camera poses instead of the pose network.
        stage_weight: weight of the sparse-depth loss on each decoder stage's own estimate
            (deep supervision that makes the per-stage maps meaningful for inspection).
        supervision: `unsupervised`, `holdout` or `gt` (see the module docstring).
        hidden_fraction: share of the sparse points hidden from the input under `holdout`.
        hidden_weight: weight of the hidden-point L1 (metres) under `holdout`.
        augment: photometric augmentation of the input image and sparse-point dropout (each
            point kept with a probability drawn from `keep_points` per sample).
        network: a registered network name (`chadet_core.model.NETWORKS`): `chadet` (the shipped
            network) or `chadet-paper` (the paper's).
        precision: `bf16` runs the depth network under bfloat16 autocast (the depth maps
            and heads stay float32, see `chadet.full_precision`), for CPUs with AMX or
            AVX512-BF16. On this project's 2-core Xeon it sped up the network's forward and
            backward alone by up to 1.5x but a whole step by little (`benchmarks/train_step.py`);
            `fp32` everywhere else.
        init_weights: release weights (.safetensors) the depth network starts from instead of
            a random initialisation: fine-tuning shipped weights on your own data. The run
            trains the network stored in the file (`model_config`), unless `init_partial`.
        init_partial: with `init_weights` of another network (e.g. other widths, or weights
            of an earlier release's layers), copy every tensor whose name and shape match and
            keep the random initialisation for the rest (network surgery, as timm loads
            pretrained weights into a changed head).
        lr_scale: factor on every learning rate of the schedule (fine-tuning usually wants
            less than a run from scratch, e.g. 0.3).
        inverse_weight: under `gt`, weight of an L1 on inverse depth in 1/km
            (`inverse_depth_loss`) beside the L1 in metres: near pixels, which iMAE / iRMSE
            measure and a metres loss all but ignores outdoors. 0 = the metres L1 alone.
        rmse_weight: under `gt`, weight of a per-image RMSE in metres (`depth_rmse_loss`) beside
            the L1: an L1 is minimised by committing to one side of a depth jump, and RMSE
            punishes a wrong commitment by its square. 0 = off.
        boundary_weight: under `gt`, weight of the same metres terms (L1, and RMSE with
            `rmse_weight`) again on the ground truth's object-boundary pixels alone
            (`boundary_mask`, the evaluation's boundary definition), which are a few percent of
            a frame and otherwise count for little. 0 = off.
        pose_only: train the pose network alone. Under `gt`, it regresses the frames' known
            relative poses (`pose_regression_loss`; the synthetic worlds'), with no depth network;
            otherwise the photometric loss trains it against the depth of the `init_weights`
            network, frozen in eval mode (its BatchNorm statistics untouched). Pose networks for
            depth weights trained on ground truth, which train none.
        pose_init: a pose-network file (`posenet_*.safetensors`) the pose network starts from
            instead of the identity; the command line gives the shipped one of the world when
            it fine-tunes `--init` weights with a pose network.
    """

    dataset: str = "synthetic-street"
    domain: str = "outdoor"
    steps: int = 1000
    batch_size: int = 4
    crop: tuple[int, int] = (224, 768)
    scale: tuple[float, float] = (1.0, 1.0)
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
    supervision: str = "holdout"
    hidden_fraction: float = 0.3
    hidden_weight: float = 1.0
    augment: bool = True
    keep_points: tuple[float, float] = (0.6, 1.0)
    network: str = "chadet"
    precision: str = "fp32"
    init_weights: str | None = None
    init_partial: bool = False
    lr_scale: float = 1.0
    inverse_weight: float = 0.0
    rmse_weight: float = 0.0
    boundary_weight: float = 0.0
    pose_only: bool = False
    pose_init: str | None = None

    def __post_init__(self) -> None:
        self.crop = tuple(self.crop)
        self.scale = tuple(self.scale)
        self.keep_points = tuple(self.keep_points)
        if self.supervision not in SUPERVISION:
            raise UserInputError(f"supervision must be one of {', '.join(SUPERVISION)}, got {self.supervision!r}")
        if self.network not in NETWORKS:
            raise UserInputError(f"network must be one of {', '.join(NETWORKS)}, got {self.network!r}")
        if self.precision not in ("fp32", "bf16"):
            raise UserInputError(f"precision must be 'fp32' or 'bf16', got {self.precision!r}")
        if not 0.0 <= self.hidden_fraction < 1.0:
            raise UserInputError(f"hidden_fraction must be in [0, 1), got {self.hidden_fraction}")
        if not 0.0 < self.keep_points[0] <= self.keep_points[1] <= 1.0:
            raise UserInputError(f"keep_points must satisfy 0 < low <= high <= 1, got {self.keep_points}")
        if not 0.0 < self.scale[0] <= self.scale[1]:
            raise UserInputError(f"scale must satisfy 0 < low <= high, got {self.scale}")
        if not self.lr_scale > 0:
            raise UserInputError(f"lr_scale must be > 0, got {self.lr_scale}")
        for name in ("inverse_weight", "rmse_weight", "boundary_weight"):
            if not getattr(self, name) >= 0:
                raise UserInputError(f"{name} must be >= 0, got {getattr(self, name)}")
        if (self.rmse_weight or self.boundary_weight) and self.supervision != "gt":
            raise UserInputError("rmse_weight and boundary_weight weigh the loss on dense ground truth: "
                                 "they need supervision='gt'")
        if self.pose_only and (self.known_poses or (self.photometric and self.init_weights is None)):
            raise UserInputError("pose_only trains the pose network, on known poses under supervision='gt' or "
                                 "against the depth of init_weights otherwise: it needs no known_poses, and "
                                 "init_weights unless supervision='gt'")

    @classmethod
    def paper(cls, dataset: str, domain: str, **overrides) -> "TrainConfig":
        """The paper's recipe: its network (ChadetConfig.paper), its unsupervised loss and
        weights, its schedule by epoch (kitti / indoor) and crop, no augmentation."""
        schedule = "kitti" if domain == "outdoor" else "indoor"
        crop = (224, 768) if domain == "outdoor" else (480, 640)
        return cls(**{"dataset": dataset, "domain": domain, "network": "chadet-paper", "supervision": "unsupervised",
                      "augment": False, "schedule": schedule, "crop": crop, "stage_weight": 0.0, **overrides})

    @property
    def photometric(self) -> bool:
        """Whether the loss warps the neighbours (needs t-1, t+1 and a pose)."""
        return self.supervision != "gt"

    @property
    def uses_neighbours(self) -> bool:
        """Whether batches carry t-1 and t+1: for the photometric loss or the pose network."""
        return self.photometric or self.pose_only

    @property
    def uses_known_poses(self) -> bool:
        """Whether batches carry the true T_{t->s}: for the warp, or as the pose network's target."""
        return (self.photometric and self.known_poses) or (self.pose_only and not self.photometric)

    def loss_weights(self) -> LossWeights:
        return LossWeights.for_dataset(self.dataset, **self.loss_overrides)

    def model_config(self) -> ChadetConfig:
        """The network this run trains, with `model_overrides` on top: with `init_weights` (and
        not `init_partial`) the network stored in that file, so that fine-tuning release
        weights, whichever release wrote them, needs no network options; otherwise the registered
        network `network` for the domain."""
        if self.init_weights is not None and not self.init_partial:
            stored = ChadetConfig.from_dict(read_weights_metadata(self.init_weights)["config"])
            return replace(stored, **self.model_overrides)
        return network_config(self.network, self.domain, **self.model_overrides)


def learning_rate(config: TrainConfig, step: int) -> float:
    """The learning rate at `step` under the configured schedule."""
    if config.schedule == "short":
        table = [(math.floor(f * config.steps), lr) for f, lr in SHORT_SCHEDULE]
        position = step
    elif config.schedule in PAPER_SCHEDULES:
        if config.steps_per_epoch <= 0:
            raise UserInputError("the paper's schedules are by epoch: set steps_per_epoch")
        table, position = PAPER_SCHEDULES[config.schedule], step // config.steps_per_epoch
    else:
        raise UserInputError(f"unknown schedule {config.schedule!r} (short, {', '.join(PAPER_SCHEDULES)})")
    lr = table[0][1]
    for start, value in table:
        if position >= start:
            lr = value
    return lr * config.lr_scale


def _frame_arrays(frame: Frame) -> tuple[np.ndarray, np.ndarray]:
    return frame.rgb.transpose(2, 0, 1).astype(np.float32) / 255.0, frame.sparse_depth[None]


def make_batch(frames: Sequence[Frame], config: TrainConfig, step: int, rank: int = 0) -> dict[str, torch.Tensor]:
    """Sample, crop, augment and stack a batch, reproducibly from (seed, step, rank).

    Returns tensors:
        image (B,3,h,w): the network's input (augmented when `config.augment`);
        sparse (B,1,h,w): the network's sparse input (after dropout, without the hidden points);
        K (B,3,3);
        with the photometric loss or `pose_only`: target (B,3,h,w) frame t un-augmented,
            neighbours (B,2,3,h,w) and, with known poses (`uses_known_poses`), poses
            (B,2,4,4) = T_{t->s};
        under `holdout`: hidden (B,1,h,w) the points hidden from the input;
        under `gt`: gt (B,1,h,w) dense ground truth (0 = invalid).
    """
    rng = np.random.default_rng([config.seed, step, rank])
    crop_h, crop_w = config.crop
    augment = PhotometricAugment()
    columns: dict[str, list[np.ndarray]] = {}

    def add(name: str, value: np.ndarray) -> None:
        columns.setdefault(name, []).append(np.ascontiguousarray(value))

    for index in rng.integers(0, len(frames), size=config.batch_size):
        frame = frames[int(index)]
        if config.uses_neighbours and len(frame.neighbours) < 2:
            raise UserInputError(f"{frame.id}: the photometric loss and the pose network need the neighbours "
                                 f"t-1 and t+1")
        depth_targets = config.supervision == "gt" and not config.pose_only
        if depth_targets and frame.gt_depth is None:
            raise UserInputError(f"{frame.id}: --supervision gt needs ground truth depth")
        h, w = frame.size
        if crop_h > h or crop_w > w:
            raise UserInputError(f"{frame.id}: crop {crop_h}x{crop_w} larger than the {h}x{w} frame")
        if config.scale == (1.0, 1.0):
            top = int(rng.integers(0, h - crop_h + 1))
            left = int(rng.integers(0, w - crop_w + 1))
            frame = frame.crop(top, left, crop_h, crop_w)
        else:
            factor = float(np.exp(rng.uniform(*np.log(config.scale))))
            # A factor below what the frame allows clamps to the whole height or width.
            source_h, source_w = min(h, round(crop_h / factor)), min(w, round(crop_w / factor))
            top = int(rng.integers(0, h - source_h + 1))
            left = int(rng.integers(0, w - source_w + 1))
            frame = frame.crop(top, left, source_h, source_w).resize(crop_h, crop_w)
        image, sparse = _frame_arrays(frame)
        maps = {"target": image, "sparse": sparse}
        if depth_targets:
            maps["gt"] = frame.gt_depth[None]
        if config.uses_neighbours:
            maps["neighbours"] = np.stack([_frame_arrays(n)[0] for n in frame.neighbours[:2]])
        K = frame.K.copy()
        rel = None
        if config.uses_known_poses:
            if frame.pose is None or any(n.pose is None for n in frame.neighbours[:2]):
                option = "--known-poses" if config.known_poses else "--pose-only --supervision gt"
                raise UserInputError(f"{frame.id}: {option} needs camera poses for t-1, t, t+1")
            rel = [relative_pose(frame.pose, n.pose) for n in frame.neighbours[:2]]
        if config.flip and rng.random() < 0.5:
            # A horizontal flip mirrors the principal point and the x axis of the motion.
            maps = {name: value[..., ::-1] for name, value in maps.items()}
            K[0, 2] = crop_w - 1 - K[0, 2]
            if rel is not None:
                mirror = np.diag([-1.0, 1.0, 1.0, 1.0])
                rel = [mirror @ r @ mirror for r in rel]
        sparse = maps["sparse"]
        if config.augment:
            sparse = drop_points(sparse, rng.uniform(*config.keep_points), rng)
        if config.supervision == "holdout":
            sparse, hidden = split_points(sparse, config.hidden_fraction, rng)
            add("hidden", hidden)
        add("sparse", sparse)
        add("image", augment(np.ascontiguousarray(maps["target"]), rng) if config.augment else maps["target"])
        for name in ("target", "neighbours", "gt"):
            if name in maps and (name != "target" or config.uses_neighbours):
                add(name, maps[name])
        add("K", K)
        if rel is not None:
            add("poses", np.stack(rel))
    batch = {name: torch.from_numpy(np.stack(values)) for name, values in columns.items()}
    batch["K"] = batch["K"].float()
    if "poses" in batch:
        batch["poses"] = batch["poses"].float()
    return batch


def _rng_state() -> dict:
    """The global RNG states as tensors, lists and numbers only, so a checkpoint loads with
    `torch.load(weights_only=True)` (no unpickling of arbitrary objects)."""
    name, keys, position, has_gauss, gauss = np.random.get_state()
    version, internal, python_gauss = random.getstate()
    return {"torch": torch.get_rng_state(),
            "numpy": {"name": name, "keys": torch.from_numpy(keys.astype(np.int64)), "position": int(position),
                      "has_gauss": int(has_gauss), "gauss": float(gauss)},
            "python": {"version": version, "internal": list(internal), "gauss": python_gauss}}


def _set_rng_state(state: dict) -> None:
    torch.set_rng_state(state["torch"])
    numpy = state["numpy"]
    np.random.set_state((numpy["name"], numpy["keys"].numpy().astype(np.uint32), numpy["position"],
                         numpy["has_gauss"], numpy["gauss"]))
    python = state["python"]
    random.setstate((python["version"], tuple(python["internal"]), python["gauss"]))


@dataclass
class StepLog:
    step: int
    lr: float
    terms: dict[str, float]
    samples_per_s: float


class _WithStages(torch.nn.Module):
    """Routes `forward_intermediates` through `forward`, which DistributedDataParallel hooks:
    returns (depth, stage depths)."""

    def __init__(self, model: Chadet) -> None:
        super().__init__()
        self.model = model

    def forward(self, image, sparse, K):
        out = self.model.forward_intermediates(image, sparse, K)
        return out.depth, out.stage_depths


@dataclass(frozen=True)
class PartialStart:
    """What `TrainConfig.init_partial` copied: the number of tensors taken from the file, the
    names that kept their random initialisation, and how the two networks' configs differ."""

    copied: int
    fresh: list[str]
    differ: str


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
        # Channels-last on the CPU, as at inference: oneDNN's depthwise and transposed convolutions
        # run several times faster in it, forward and backward.
        self._layout = memory_format_for(self.device)
        self.model = Chadet(config.model_config()).to(self.device, memory_format=self._layout)
        self.partial_start: PartialStart | None = None
        if config.init_weights is not None:
            self._start_from(Path(config.init_weights))
        needs_pose_net = config.pose_only or (config.photometric and not config.known_poses)
        self.pose_net = PoseNet().to(self.device, memory_format=self._layout) if needs_pose_net else None
        if self.pose_net is not None and config.pose_init is not None:
            self.pose_net.load_state_dict(load_pose_weights(config.pose_init).state_dict())
        if config.pose_only:
            self.model.requires_grad_(False)
        params = [] if config.pose_only else list(self.model.parameters())
        params += [] if self.pose_net is None else list(self.pose_net.parameters())
        self.optimizer = torch.optim.Adam(params, lr=learning_rate(config, 0), betas=(0.9, 0.99))
        self.loss = UnsupervisedLoss(config.loss_weights())
        self.step = 0
        self._forward: torch.nn.Module = _WithStages(self.model)
        self._pose = self.pose_net
        if self.distributed:
            from torch.nn.parallel import DistributedDataParallel as DDP
            # Without the stage loss the per-stage heads get no gradient, which DDP must be told.
            if not config.pose_only:        # a frozen network has no gradient to average
                self._forward = DDP(self._forward, find_unused_parameters=config.stage_weight == 0)
            if self.pose_net is not None:
                self._pose = DDP(self.pose_net)

    def _start_from(self, path: Path) -> None:
        """Copy release weights into the depth network (fine-tuning); with `init_partial`, the
        tensors whose names and shapes match."""
        start = load_weights(path)
        if start.config.same_network(self.model.config):
            self.model.load_state_dict(start.state_dict())
            return
        built, stored = self.model.config.for_inference.to_dict(), start.config.for_inference.to_dict()
        differ = ", ".join(f"{k}: file {v} vs this run {built[k]}" for k, v in stored.items() if built[k] != v)
        if not self.config.init_partial:
            raise UserInputError(f"{path}: holds a different network than this run builds ({differ}); "
                                 f"--init-partial copies the tensors that match")
        own, theirs = self.model.state_dict(), start.state_dict()
        matching = {k: v for k, v in theirs.items() if k in own and own[k].shape == v.shape}
        self.model.load_state_dict(matching, strict=False)
        self.partial_start = PartialStart(copied=len(matching), fresh=sorted(set(own) - set(matching)), differ=differ)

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
        if "scale" in stored:
            stored["scale"] = tuple(stored["scale"])
        changed = sorted(k for k in stored if k != "steps" and stored[k] != current.get(k))
        if changed:
            raise UserInputError(f"{path}: checkpoint was written with a different training config "
                             f"(differs in: {', '.join(changed)})")
        if state["step"] > self.config.steps:
            raise UserInputError(f"{path}: checkpoint is at step {state['step']}, past --steps {self.config.steps}")
        stored_model = ChadetConfig.from_dict(state["model_config"])
        if stored_model != self.model.config:
            built = self.model.config.to_dict()
            differ = ", ".join(f"{k}: checkpoint {v} vs this run {built[k]}" for k, v in stored_model.to_dict().items()
                               if built[k] != v)
            raise UserInputError(f"{path}: checkpoint holds a different network than this run builds ({differ})")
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
        batch = {k: self._to_device(v) for k, v in make_batch(self.frames, cfg, self.step, self.rank).items()}
        if cfg.pose_only and not cfg.photometric:
            return self._pose_regression_step(batch, lr)
        self._forward.train(not cfg.pose_only)
        if self._pose is not None:
            self._pose.train()
        with torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=cfg.precision == "bf16"), \
                torch.set_grad_enabled(not cfg.pose_only):
            depth, stage_depths = self._forward(batch["image"], batch["sparse"], batch["K"])
        # Losses and the pose network in float32: warping needs sub-pixel coordinates.
        total, terms = self._loss(batch, depth)
        if cfg.stage_weight > 0 and not cfg.pose_only:
            # Every stage's estimate against all the depth known for this sample.
            reference = batch.get("gt")
            if reference is None:
                reference = batch["sparse"] + batch["hidden"] if "hidden" in batch else batch["sparse"]
            stage = self._stage_loss(stage_depths, reference)
            total = total + cfg.stage_weight * stage
            terms["stages"] = stage.detach()
        self.optimizer.zero_grad(set_to_none=True)
        total.backward()
        self.optimizer.step()
        self.step += 1
        terms["lr"] = torch.tensor(lr)
        return terms

    def _pose_regression_step(self, batch: dict[str, torch.Tensor], lr: float) -> dict[str, torch.Tensor]:
        """`pose_only` under `gt`: the pose network against the known T_{t->s}, judged on the
        frame's sparse points (`pose_regression_loss`); no depth network."""
        self._pose.train()
        b, s = batch["neighbours"].shape[:2]
        target = batch["target"].repeat_interleave(s, dim=0)
        predicted = self._pose(target, batch["neighbours"].flatten(0, 1)).reshape(b, s, 4, 4)
        # Every 4th row and column of the sparse points is enough to weigh the motion, at a 16th of the cost.
        sparse = batch["sparse"].float()
        points = backproject(sparse, batch["K"])[..., ::4, ::4].flatten(2)
        loss = pose_regression_loss(predicted, batch["poses"], points, (sparse[..., ::4, ::4] > 0).flatten(2))
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        self.step += 1
        return {"pose": loss.detach(), "total": loss.detach(), "lr": torch.tensor(lr)}

    def _to_device(self, tensor: torch.Tensor) -> torch.Tensor:
        tensor = tensor.to(self.device)
        return tensor.contiguous(memory_format=self._layout) if tensor.ndim == 4 else tensor

    def _loss(self, batch: dict[str, torch.Tensor], depth: torch.Tensor) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """The configured signal on the final depth: total and detached terms."""
        if self.config.supervision == "gt":
            gt = batch["gt"]
            l_gt = self._metres_loss(depth, gt)
            terms = {"gt": l_gt.detach()}
            if self.config.boundary_weight > 0:
                l_boundary = self._metres_loss(depth, gt * boundary_mask(gt))
                l_gt = l_gt + self.config.boundary_weight * l_boundary
                terms["boundary"] = l_boundary.detach()
            if self.config.inverse_weight > 0:
                l_inverse = inverse_depth_loss(depth, batch["gt"])
                l_gt = l_gt + self.config.inverse_weight * l_inverse
                terms["inverse"] = l_inverse.detach()
            return l_gt, {**terms, "total": l_gt.detach()}
        if "poses" in batch:
            poses = batch["poses"]
        else:
            b, s = batch["neighbours"].shape[:2]
            target = batch["target"].repeat_interleave(s, dim=0)
            poses = self._pose(target, batch["neighbours"].flatten(0, 1)).reshape(b, s, 4, 4)
        total, terms = self.loss(batch["target"], batch["neighbours"], poses, depth, batch["sparse"], batch["K"])
        if "hidden" in batch:
            l_hidden = sparse_depth_loss(depth, batch["hidden"])
            total = total + self.config.hidden_weight * l_hidden
            terms["hidden"] = l_hidden.detach()
            terms["total"] = total.detach()
        return total, terms

    def _metres_loss(self, depth: torch.Tensor, reference: torch.Tensor) -> torch.Tensor:
        """L1 and, with `rmse_weight`, the per-image RMSE, in metres, on the reference's points."""
        loss = sparse_depth_loss(depth, reference)
        if self.config.rmse_weight > 0:
            loss = loss + self.config.rmse_weight * depth_rmse_loss(depth, reference)
        return loss

    @staticmethod
    def _stage_loss(stage_depths: list[torch.Tensor], reference: torch.Tensor) -> torch.Tensor:
        """Mean over stages of the L1 between each stage's depth and the mean known depth of
        each of its cells."""
        losses = []
        h, w = reference.shape[-2:]
        for depth in stage_depths:
            stride = (h + depth.shape[-2] - 1) // depth.shape[-2]
            pad_h, pad_w = depth.shape[-2] * stride - h, depth.shape[-1] * stride - w
            padded = torch.nn.functional.pad(reference, (0, pad_w, 0, pad_h))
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

    def close(self) -> None:
        """End a distributed run: all ranks wait for each other, drop the DistributedDataParallel
        wrappers, then destroy the process group. A no-op without torch.distributed.

        The wrappers' reducers hold the gloo process group; left to interpreter shutdown, it is
        freed with its pair threads still running, and the rank aborts (SIGABRT, "terminate
        called without an active exception"), more often on a loaded machine."""
        if not self.distributed:
            return
        dist.barrier()
        self._forward, self._pose = _WithStages(self.model), self.pose_net
        gc.collect()
        dist.destroy_process_group()
        self.distributed = False

    def recalibrated_model(self, batches: int) -> Chadet:
        """A copy of the depth network whose BatchNorm statistics are recomputed under its final
        weights over `batches` training batches (PreciseBN, `recalibrate_batchnorm`), in eval
        mode. The run's own network, its checkpoint and a resume are untouched.

        The batches are drawn as training draws them (crops, augmentation, hidden points),
        from the steps after the last one, so they are the distribution the weights were fit
        to; drop-path is off in the copy, as at inference. Training's running statistics are
        an exponential average of about the last 10 steps, taken while the weights moved.
        """
        if batches < 1:
            raise UserInputError(f"BatchNorm recalibration needs at least one batch, got {batches}")
        copy = Chadet(self.model.config.for_inference).to(self.device, memory_format=self._layout)
        copy.load_state_dict(self.model.state_dict())
        drawn = (make_batch(self.frames, self.config, self.step + i, self.rank) for i in range(batches))
        recalibrate_batchnorm(copy, (tuple(self._to_device(b[k]) for k in ("image", "sparse", "K")) for b in drawn))
        return copy

    def export(self, weights_path: str | Path, info: dict, overwrite: bool = False,
               recalibrate_batches: int = 0) -> None:
        """Release weights (safetensors + config); the pose network beside it when trained
        (with `pose_only`, the pose network alone, at `weights_path`).
        `recalibrate_batches` > 0 writes the network with its BatchNorm statistics recomputed
        over that many training batches (`recalibrated_model`); 0 writes training's running
        averages."""
        if self.rank != 0:
            return
        weights_path = Path(weights_path)
        if self.config.pose_only:
            save_pose_weights(weights_path, self.pose_net, overwrite,
                              {"train_config": asdict(self.config), "step": self.step, **info})
            return
        model = self.model
        if recalibrate_batches:
            model = self.recalibrated_model(recalibrate_batches)
            info = {**info, "batchnorm_recalibrated_batches": recalibrate_batches}
        save_weights(weights_path, model, {"train_config": asdict(self.config), "step": self.step, **info}, overwrite)
        if self.pose_net is not None:
            pose_path = weights_path.with_name(weights_path.name.replace("chadet_", "posenet_", 1))
            if pose_path == weights_path:
                pose_path = weights_path.with_suffix(".posenet.safetensors")
            save_pose_weights(pose_path, self.pose_net, overwrite,
                              {"train_config": asdict(self.config), "step": self.step, **info})
