"""`chadet-viz train`: unsupervised training on a real dataset or the synthetic world."""
from __future__ import annotations

import os
import sys
import time
from enum import Enum
from pathlib import Path
from typing import Optional

import typer

from chadet_core.errors import UserInputError
from chadet_viz.commands.common import parse_hw, parse_int_range, parse_scale_range
from chadet_viz.errors import user_errors


class TrainDataset(str, Enum):
    kitti = "kitti"
    void = "void"
    nyuv2 = "nyuv2"
    synthetic_street = "synthetic-street"
    synthetic_room = "synthetic-room"
    folder = "folder"


def _init_distributed() -> None:
    import torch
    import torch.distributed as dist

    if int(os.environ.get("WORLD_SIZE", "1")) > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")


def _validation_logger(recorder, frames, trainer, count: int = 2):
    """A callback logging predictions on a few fixed frames at every checkpoint. Synthetic runs
    validate on held-out worlds; real datasets on spread-out training frames (no labels used)."""
    from chadet_core.inference.predictor import Predictor
    from chadet_core.training.health import gradient_rms

    name = trainer.config.dataset
    if name.startswith("synthetic-"):
        from chadet_core.data.sources import synthetic_frames
        from chadet_core.data.synthetic import HELD_OUT_SEEDS

        validation = synthetic_frames(name, [HELD_OUT_SEEDS[0]], count, with_neighbours=False, crop_for_eval=True)
    else:
        validation = [frames[i] for i in range(0, len(frames), max(1, len(frames) // count))][:count]

    def log(trainer) -> None:
        # The last step's gradients are still on the parameters (cleared at the next step).
        recorder.log_gradients(trainer.step, gradient_rms(trainer.model))
        predictor = Predictor(trainer.model, "chadet", str(trainer.device))
        for i, frame in enumerate(validation):
            recorder.log_validation(trainer.step, f"frame_{i}", frame.rgb, predictor.predict(frame).depth,
                                    trainer.model.config.max_depth)

    return log


def _loss_overrides(items: list[str]) -> dict[str, float]:
    from dataclasses import fields

    from chadet_core.training.losses import LossWeights

    known = {f.name for f in fields(LossWeights)}
    overrides = {}
    for item in items:
        name, _, value = item.partition("=")
        if name not in known:
            raise UserInputError(f"--loss {item!r}: expected NAME=VALUE with NAME one of {', '.join(sorted(known))}")
        try:
            overrides[name] = float(value)
        except ValueError as exc:
            raise UserInputError(f"--loss {item!r}: {value!r} is not a number") from exc
    return overrides


def _folder_like(like: Optional[str], init: Optional[Path]) -> str:
    """The dataset that folder data is trained as: --like, else the one --init's weights were trained on."""
    if like is not None:
        if like not in FOLDER_LIKE:
            raise UserInputError(f"--like must be one of {', '.join(FOLDER_LIKE)}, got {like!r}")
        return like
    if init is None:
        raise UserInputError("--dataset folder needs --like kitti or --like void (or --init weights, whose world it takes)")
    from chadet_core.datasets import dataset_spec
    from chadet_core.inference.weights import read_weights_metadata

    trained_on = read_weights_metadata(init)["info"].get("train_config", {}).get("dataset")
    world = dataset_spec(trained_on).world if trained_on else None
    if world is None:
        raise UserInputError(f"{init}: its weights do not say what they were trained on: pass --like kitti or --like void")
    return {"street": "kitti", "room": "void"}[world]


#: What folder data may be trained as (`--like`).
FOLDER_LIKE = ("kitti", "void")


@user_errors
def train(
    dataset: TrainDataset = typer.Option(..., help="What to train on; folder: your own frames at --root, in the "
                                         "layout `chadet-viz folder` reads (see chadet_core/data/folder.py)."),
    like: Optional[str] = typer.Option(None, "--like", help="For --dataset folder: kitti (street: LiDAR, 0-100 m) "
                                       "or void (room: indoor, up to 10 m), which sets the network's depth range, "
                                       "the crop and the loss weights. Default: the world of the --init weights."),
    root: Optional[Path] = typer.Option(None, help="Dataset root (real datasets)."),
    seq: list[str] = typer.Option([], help="Sequence(s) to train on (real datasets); repeat the option. Default: all "
                                  "of them (every KITTI drive under --root)."),
    seeds: str = typer.Option("0:16", help="Synthetic worlds to render (A:B or a list); held-out seeds are refused."),
    frames_per_seed: int = typer.Option(24, min=3, help="Frames rendered per synthetic world."),
    steps: int = typer.Option(1000, min=1, help="Optimisation steps."),
    batch_size: int = typer.Option(4, min=1, help="Batch size per process."),
    crop: Optional[str] = typer.Option(None, help="Random crop HEIGHTxWIDTH (default: the paper's for the dataset)."),
    scale: Optional[str] = typer.Option(None, help="Random resize before the crop, LOW:HIGH (e.g. 0.5:1.0, drawn "
                                        "log-uniformly per sample; K, sparse points and ground truth follow): "
                                        "robustness to other resolutions. Default: off."),
    schedule: str = typer.Option("short", help="Learning rates: short (fractions of --steps), kitti or indoor (paper, by epoch)."),
    steps_per_epoch: int = typer.Option(0, min=0, help="Steps per epoch for the paper's schedules (0: one pass over the frames)."),
    known_poses: bool = typer.Option(False, help="Use the dataset's camera poses instead of the pose network."),
    supervision: str = typer.Option("holdout", help="Training signal: holdout (photometric + sparse + smoothness, and an "
                                    "L1 on sparse points hidden from the input), unsupervised (the paper's loss alone) "
                                    "or gt (L1 on dense ground truth, e.g. the synthetic worlds)."),
    hidden_fraction: float = typer.Option(0.3, min=0.0, max=0.95, help="Share of sparse points hidden under holdout."),
    loss: list[str] = typer.Option([], help="Override one loss weight, NAME=VALUE (photometric, color, ssim, sparse, "
                                   "smoothness); repeat the option. Default: the paper's weights for the dataset."),
    augment: bool = typer.Option(True, help="Photometric augmentation of the input image and sparse-point dropout."),
    precision: str = typer.Option("auto", help="fp32, bf16 (the depth network under bfloat16 autocast; depth maps, "
                                  "heads and losses stay float32) or auto (bf16 where the device computes it "
                                  "natively: a CUDA GPU of compute capability 8+, a CPU with AMX or AVX512-BF16; "
                                  "fp32 elsewhere)."),
    paper: bool = typer.Option(False, help="The paper's recipe: its network (no pull-push, no residual to the "
                               "quasi-dense map), unsupervised loss, schedule by epoch and crop; overrides "
                               "--supervision, --augment and --schedule."),
    network: str = typer.Option("chadet", help="The network to train, by its registered name: chadet (the shipped "
                                "network; BatchNorm, so export with --recalibrate-batchnorm) or chadet-paper (as "
                                "--paper). With --init, the file's network unless --init-partial."),
    init: Optional[Path] = typer.Option(None, help="Start the depth network from these weights (.safetensors), e.g. "
                                        "the shipped ones, to fine-tune them on your data. Default: random init."),
    init_partial: bool = typer.Option(False, "--init-partial",
                                      help="With --init of another network (other widths, an earlier release): copy "
                                           "the tensors whose names and shapes match, initialise the rest at random."),
    pose_only: bool = typer.Option(False, "--pose-only", help="Train the pose network alone (for the app's maps of "
                                   "pose-less data): with --supervision gt on the data's known poses (synthetic "
                                   "worlds, a folder's poses.txt), else by the photometric loss against the depth "
                                   "of the --init weights (frozen). --export then names the pose network's file."),
    lr_scale: float = typer.Option(1.0, min=1e-6, help="Factor on the schedule's learning rates (fine-tuning: e.g. 0.3)."),
    drop_path: float = typer.Option(0.0, "--drop-path", min=0.0, max=0.95,
                                    help="Stochastic depth on the decoder stages' attention branches (training only): "
                                         "P at the finest stage, linearly less toward the coarsest (timm's rule)."),
    inverse_weight: float = typer.Option(0.0, "--inverse-weight", min=0.0,
                                         help="With --supervision gt: weight of an L1 on inverse depth (1/km) beside "
                                              "the metres L1, for near pixels (iMAE / iRMSE). 0 = off."),
    rmse_weight: float = typer.Option(0.0, "--rmse-weight", min=0.0,
                                      help="With --supervision gt: weight of a per-image RMSE (metres) beside the L1, "
                                           "so the network hedges at depth jumps where an L1 commits. 0 = off."),
    boundary_weight: float = typer.Option(0.0, "--boundary-weight", min=0.0,
                                          help="With --supervision gt: weight of the metres terms again on the ground "
                                               "truth's object-boundary pixels alone. 0 = off."),
    seed: int = typer.Option(0, help="Seed of weights init and batch sampling."),
    out: Path = typer.Option(Path("runs/train"), help="Run folder: checkpoint.pt is written (atomically) here."),
    resume: bool = typer.Option(False, help="Continue the run in --out from its checkpoint."),
    checkpoint_every: int = typer.Option(100, min=1, help="Steps between checkpoints."),
    export: Optional[Path] = typer.Option(None, help="Write release weights (.safetensors) here at the end."),
    overwrite: bool = typer.Option(False, help="Allow --export to replace an existing file."),
    recalibrate_batchnorm: int = typer.Option(0, "--recalibrate-batchnorm", min=0, metavar="BATCHES",
                                              help="With --export: recompute the BatchNorm statistics under the final "
                                                   "weights over this many training batches before writing "
                                                   "(PreciseBN); 0 = keep training's running averages."),
    rerun: Optional[Path] = typer.Option(None, help="Also stream loss curves into this .rrd recording."),
    threads: int = typer.Option(0, min=0, help="torch intra-op threads (0 = default)."),
    device: str = typer.Option("cpu", help="torch device, e.g. cpu or cuda."),
) -> None:
    """Train CHADET: without ground truth by default (photometric + sparse + smoothness + hidden points)."""
    import torch
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    from chadet_core.data.sources import SYNTHETIC, dataset_frames, synthetic_frames
    from chadet_core.datasets import dataset_spec
    from chadet_core.devices import check_device, resolve_precision
    from chadet_core.model import NETWORKS
    from chadet_core.training.train import SUPERVISION, TrainConfig, Trainer

    if threads:
        torch.set_num_threads(threads)
    _init_distributed()
    name = dataset.value
    # Folder data is trained as the dataset it is like: its world's network, crop and losses.
    trained_as = _folder_like(like, init) if name == "folder" else name
    if like is not None and name != "folder":
        raise UserInputError(f"--like is for --dataset folder, not {name}")
    spec = dataset_spec(trained_as)
    if supervision not in SUPERVISION:
        raise UserInputError(f"--supervision must be one of {', '.join(SUPERVISION)}, got {supervision!r}")
    if network not in NETWORKS:
        raise UserInputError(f"--network must be one of {', '.join(NETWORKS)}, got {network!r}")
    if paper:
        supervision = "unsupervised"
    photometric = supervision != "gt"
    if precision not in ("auto", "fp32", "bf16"):
        raise UserInputError(f"--precision must be auto, fp32 or bf16, got {precision!r}")
    precision = resolve_precision(precision, check_device(device))
    # Malformed options fail before the (minutes of) rendering.
    crop_hw = None if crop is None else parse_hw(crop, "--crop")
    scale_range = None if scale is None else parse_scale_range(scale)
    if init is not None:
        from chadet_core.inference.weights import read_weights_metadata

        read_weights_metadata(init)     # a missing or unreadable file fails before the rendering
    if pose_only and ((photometric and init is None) or known_poses or recalibrate_batchnorm):
        raise UserInputError("--pose-only trains a pose network: on the data's known poses with --supervision gt, "
                             "else by the photometric loss against the depth of --init weights; it needs --init "
                             "unless --supervision gt, and no --known-poses or --recalibrate-batchnorm (the depth "
                             "network is not trained)")
    if recalibrate_batchnorm and export is None:
        raise UserInputError("--recalibrate-batchnorm recomputes the statistics of the --export file: pass --export")
    if export is not None and export.exists() and not overwrite:
        raise UserInputError(f"{export} already exists (pass --overwrite to replace it)")
    if name in SYNTHETIC:
        from chadet_core.data.synthetic import is_held_out

        seed_list = parse_int_range(seeds, "--seeds")
        held = [s for s in seed_list if is_held_out(s)]
        if held:
            raise UserInputError(f"seeds {held[:3]} are held out for evaluation and never used for training")
        typer.echo(f"rendering {len(seed_list)} x {frames_per_seed} frames of {name} ...")
        frames = synthetic_frames(name, seed_list, frames_per_seed, with_neighbours=photometric or pose_only)
    else:
        frames = dataset_frames(name, root, seq, with_neighbours=photometric or pose_only)
    if len(frames) == 0:
        raise UserInputError(f"{name}: no training frame with both neighbours found")
    if name == "folder" and crop is None:
        # The world's crop, within the folder's frames (a multiple of the network's 16).
        h, w = frames[0].size
        crop_hw = (min(spec.train_crop[0], h // 16 * 16), min(spec.train_crop[1], w // 16 * 16))
        typer.echo(f"{root}: {len(frames)} frames with both neighbours, trained as {trained_as} data "
                   f"({spec.world}), crop {crop_hw[0]}x{crop_hw[1]}")
    # Fine-tuning trains the pose network from the world's shipped one, not from the identity.
    pose_init = None
    if init is not None and photometric and not known_poses:
        from chadet_core.inference.poses import shipped_pose_weights

        shipped = shipped_pose_weights(spec.world)
        if shipped.is_file():
            pose_init = str(shipped)
            typer.echo(f"the pose network starts from {shipped.name}")
    run = dict(steps=steps, batch_size=batch_size, steps_per_epoch=steps_per_epoch or max(1, len(frames) // batch_size),
               seed=seed, known_poses=known_poses, checkpoint_every=checkpoint_every, precision=precision,
               init_weights=None if init is None else str(init), init_partial=init_partial, lr_scale=lr_scale,
               inverse_weight=inverse_weight, rmse_weight=rmse_weight, boundary_weight=boundary_weight,
               pose_only=pose_only, pose_init=pose_init)
    if crop_hw is not None:
        run["crop"] = crop_hw
    if scale is not None:
        run["scale"] = scale_range
    run["loss_overrides"] = _loss_overrides(loss)
    if drop_path > 0:
        run["model_overrides"] = {"drop_path": drop_path}
    if paper:
        config = TrainConfig.paper(trained_as, spec.domain, **run)
    else:
        config = TrainConfig(dataset=trained_as, domain=spec.domain, crop=run.pop("crop", spec.train_crop),
                             schedule=schedule, supervision=supervision, hidden_fraction=hidden_fraction,
                             augment=augment, network=network, **run)
    trainer = Trainer(config, frames, out, device)
    if trainer.partial_start is not None:
        start = trainer.partial_start
        typer.echo(f"{init}: copied {start.copied} tensors; {len(start.fresh)} start at random "
                   f"({', '.join(start.fresh[:4])}{', ...' if len(start.fresh) > 4 else ''}); "
                   f"the networks differ in {start.differ}")
    if resume:
        trainer.resume()
        typer.echo(f"resumed {trainer.checkpoint_path} at step {trainer.step}")
    elif trainer.checkpoint_path.exists():
        raise UserInputError(f"{trainer.checkpoint_path} exists: pass --resume to continue it, or choose another --out")

    recorder, on_checkpoint = None, None
    if rerun is not None and trainer.rank == 0:
        from chadet_viz.rrd_files import left_behind_notice
        from chadet_viz.train_recording import TrainingRecorder

        recorder = TrainingRecorder(rerun, overwrite=overwrite, resumed_at=trainer.step if resume else None)
        if recorder.left_behind:
            typer.secho(left_behind_notice(recorder.left_behind), fg=typer.colors.YELLOW, err=True)
        if recorder.earlier:
            typer.echo(f"{rerun}: continues the recording of the earlier attempts "
                       f"({', '.join(p.name for p in recorder.earlier)})")
        on_checkpoint = _validation_logger(recorder, frames, trainer)

    started = time.perf_counter()
    with Progress(TextColumn("{task.description}"), BarColumn(), TextColumn("{task.completed}/{task.total}"),
                  TimeRemainingColumn(), TextColumn("{task.fields[status]}"), disable=trainer.rank != 0) as bar:
        task = bar.add_task("train", total=steps, completed=trainer.step, status="")

        def on_log(log) -> None:
            status = " ".join(f"{k} {v:.4f}" for k, v in log.terms.items()) + f" | lr {log.lr:.1e} | {log.samples_per_s:.1f} samples/s"
            bar.update(task, completed=log.step, status=status)
            if not sys.stdout.isatty() and log.step % (10 * config.log_every) == 0:
                # Logs redirected to a file get a plain line now and then instead of a live bar.
                typer.echo(f"step {log.step}/{steps} {status}")
            if recorder is not None:
                recorder.log_step(log)

        try:
            trainer.fit(on_log, on_checkpoint)
        except BaseException as exc:
            # After Ctrl-C the curves so far are a complete recording; after a failure (a full
            # disk) they stay in the partial file, which `--resume` continues.
            if recorder is not None:
                recorder.close() if isinstance(exc, KeyboardInterrupt) else recorder.abandon()
            raise
        if recorder is not None:
            recorder.close()
    wall = time.perf_counter() - started
    # Every rank of a torchrun run gets here; only rank 0 wrote the files.
    say = typer.echo if trainer.rank == 0 else (lambda message: None)
    say(f"trained {trainer.step} steps in {wall / 60:.1f} min; checkpoint {trainer.checkpoint_path}")
    if export is not None:
        trainer.export(export, {"wall_time_s": wall, "frames": len(frames), "seeds": seeds if name in SYNTHETIC else None,
                                "device": device, "torch": torch.__version__}, overwrite, recalibrate_batchnorm)
        say(f"{'pose network' if pose_only else 'weights'} written to {export}")
    trainer.close()
