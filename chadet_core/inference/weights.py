"""Release weights (safetensors + config) and training checkpoints, both written atomically."""
from __future__ import annotations

import json
import pickle
from pathlib import Path
from typing import Any, Sequence

import torch
from safetensors import safe_open
from safetensors.torch import load_file, save_file

from chadet_core.atomic import atomic_write
from chadet_core.errors import CheckpointError, UserInputError
from chadet_core.model import Chadet, ChadetConfig, PoseNet, network_name

#: v3: the complete config (every field) and the network's registered name. v2 files (releases
#: 4-9) stored only the fields that existed when they were written, the rest taken from the
#: defaults of the day: they are converted on loading (`_config_from_v2`). v1 files hold the
#: un-normalised network of releases 1-3, whose layers no longer exist.
WEIGHTS_FORMAT = "chadet-weights-v3"
RETIRED_WEIGHTS_FORMATS = {"chadet-weights-v1": "releases 1-3, whose network had no normalisation"}
POSE_FORMAT = "chadet-posenet-v1"
#: Fields of v2 configs that no longer exist, with the value of the network this version builds:
#: a v2 file that stored another value holds a network variant that is gone.
V2_RETIRED_FIELDS = {
    "encoder_expansion": 1, "encoder_excite": "hidden", "encoder_stem": False, "position_to": "rgbd",
    "depth_in_rgbd": False, "depth_in_skip": False, "stage_fuse": "conv", "upsample": "paper",
    "attention_norm": False, "depth_input": "sparse_to_dense", "refine_kernel": 3, "residual_prior": "quasi_dense",
    "full_resolution_width": 0, "full_resolution_merge": "pointwise", "candidate_selection": False,
    "normalization": "batch",
}


def save_weights(path: str | Path, model: Chadet, info: dict[str, Any] | None = None, overwrite: bool = False) -> None:
    """Write the model's weights and config (without training-only settings, see
    `ChadetConfig.for_inference`; `info` keeps the training config) and free-form `info` as one
    .safetensors file."""
    config = model.config.for_inference
    metadata = {"format": WEIGHTS_FORMAT, "network": network_name(config) or "custom",
                "config": json.dumps(config.to_dict()), "info": json.dumps(info or {})}
    state = {k: v.detach().contiguous().cpu() for k, v in model.state_dict().items()}
    atomic_write(Path(path), lambda tmp: save_file(state, tmp, metadata=metadata), overwrite)


def read_weights_metadata(path: str | Path) -> dict[str, Any]:
    """The network name, complete config and info stored in a weights file (v2 files converted)."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: weights file not found")
    try:
        with safe_open(str(path), framework="pt") as f:
            metadata = f.metadata() or {}
    except Exception as exc:  # safetensors raises its own error types for corrupt headers
        raise CheckpointError(f"{path}: not a readable .safetensors file ({exc})") from exc
    if metadata.get("format") in RETIRED_WEIGHTS_FORMATS:
        raise CheckpointError(f"{path}: weights of CHADET-Viz {RETIRED_WEIGHTS_FORMATS[metadata['format']]} "
                              f"({metadata['format']}); this version reads {WEIGHTS_FORMAT}: retrain them "
                              f"(chadet-viz train) or use the shipped weights")
    fmt = metadata.get("format")
    if fmt not in (WEIGHTS_FORMAT, "chadet-weights-v2") or "config" not in metadata:
        raise CheckpointError(f"{path}: not a CHADET weights file (format {fmt!r}; this version reads "
                              f"{WEIGHTS_FORMAT} and converts chadet-weights-v2)")
    try:
        config, info = json.loads(metadata["config"]), json.loads(metadata.get("info", "{}"))
    except json.JSONDecodeError as exc:
        raise CheckpointError(f"{path}: its {fmt} metadata is not valid JSON ({exc})") from exc
    if fmt == "chadet-weights-v2":
        config = _config_from_v2(config, path)
    try:
        network = ChadetConfig.from_dict(config)
    except (TypeError, ValueError) as exc:
        raise CheckpointError(f"{path}: stored {fmt} config is invalid ({exc})") from exc
    return {"format": fmt, "network": network_name(network) or "custom", "config": config, "info": info}


def _config_from_v2(stored: dict[str, Any], path: Path) -> dict[str, Any]:
    """A v2 file's config in this version's fields. Its retired fields must hold the value of the
    network this version builds; a field it did not store was filled from the dataclass default
    of its day, which for every remaining field is the outdoor default of today."""
    variant = {k: v for k, v in stored.items() if k in V2_RETIRED_FIELDS and v != V2_RETIRED_FIELDS[k]}
    if variant:
        listed = ", ".join(f"{k}={v!r}" for k, v in variant.items())
        raise CheckpointError(f"{path}: chadet-weights-v2 file of a network variant this version no longer builds "
                              f"({listed}); load it with CHADET-Viz 0.x or retrain it (chadet-viz train)")
    kept = {k: v for k, v in stored.items() if k not in V2_RETIRED_FIELDS}
    defaults = ChadetConfig().to_dict()
    return {**{k: v for k, v in defaults.items() if k not in kept}, **kept}


def load_weights(path: str | Path, map_location: str | torch.device = "cpu") -> Chadet:
    """Build the network from the stored config and load its weights (strictly)."""
    path = Path(path)
    model = Chadet(ChadetConfig.from_dict(read_weights_metadata(path)["config"]))
    state = load_file(str(path), device=str(map_location))
    _load_state_strict(model, state, path)
    return model.eval()


def average_weights(paths: Sequence[str | Path]) -> tuple[Chadet, dict[str, Any]]:
    """The uniform average of two or more weights files of one network, tensor by tensor with the
    BatchNorm statistics: a model soup (Wortsman et al. 2022). Networks fine-tuned from one start
    stay in one basin of the loss, so their average is a working network, often better than a
    typical one of them but not always than the best (the model card's room runs); networks
    trained apart do not average (the mean of unrelated weights is noise).

    Returns the averaged network and the info for its file: the last file's info (the newest
    fine-tune, by convention) with `averaged_from` listing every file's name and info.
    """
    if len(paths) < 2:
        raise UserInputError(f"averaging needs two or more weights files, got {len(paths)}")
    models = [load_weights(p) for p in paths]
    for path, model in zip(paths[1:], models[1:]):
        if not model.config.same_network(models[0].config):
            raise CheckpointError(f"{path}: a different network from {paths[0]} (its ChadetConfig differs); "
                                  f"only weights of one network can be averaged")
    states = [m.state_dict() for m in models]
    # Integer buffers (BatchNorm's step counters) are counts, not weights: the last file's stay.
    averaged = {k: torch.stack([s[k] for s in states]).mean(dim=0) if v.is_floating_point() else v
                for k, v in states[-1].items()}
    result = models[-1]
    result.load_state_dict(averaged)
    infos = [read_weights_metadata(p)["info"] for p in paths]
    info = {**infos[-1], "averaged_from": [{"file": Path(p).name, **i} for p, i in zip(paths, infos)]}
    return result.eval(), info


def _load_state_strict(model: torch.nn.Module, state: dict[str, torch.Tensor], path: Path) -> None:
    expected = model.state_dict()
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    wrong = [f"{k}: file {tuple(state[k].shape)} vs model {tuple(v.shape)}"
             for k, v in expected.items() if k in state and state[k].shape != v.shape]
    if missing or unexpected or wrong:
        parts = []
        if missing:
            parts.append(f"missing {len(missing)} tensors (e.g. {missing[0]})")
        if unexpected:
            parts.append(f"{len(unexpected)} unexpected tensors (e.g. {unexpected[0]})")
        if wrong:
            parts.append(f"{len(wrong)} shape mismatches (e.g. {wrong[0]})")
        raise CheckpointError(f"{path}: weights do not match the model: " + "; ".join(parts))
    model.load_state_dict(state)


def save_pose_weights(path: str | Path, pose_net: PoseNet, overwrite: bool = False,
                      info: dict[str, Any] | None = None) -> None:
    """Write the pose network (used to accumulate a trajectory when a dataset has no poses) and
    free-form `info` (how it was trained), its tensors in float16: half the size of float32 for
    a network whose motions are far less exact than float16's 3 digits (`load_pose_weights`
    returns float32)."""
    state = {k: v.detach().to(torch.float16).contiguous().cpu() for k, v in pose_net.state_dict().items()}
    metadata = {"format": POSE_FORMAT, "info": json.dumps(info or {})}
    atomic_write(Path(path), lambda tmp: save_file(state, tmp, metadata=metadata), overwrite)


def _pose_metadata(path: Path) -> dict[str, str]:
    """The header of a pose-network file, or a CheckpointError naming the file and the problem."""
    if not path.is_file():
        raise CheckpointError(f"{path}: pose network weights not found")
    try:
        with safe_open(str(path), framework="pt") as f:
            metadata = f.metadata() or {}
    except Exception as exc:  # safetensors raises its own error types for corrupt headers
        raise CheckpointError(f"{path}: not a readable .safetensors file ({exc})") from exc
    if metadata.get("format") != POSE_FORMAT:
        raise CheckpointError(f"{path}: not a CHADET pose-network file (format {metadata.get('format')!r}, "
                              f"expected {POSE_FORMAT!r})")
    return metadata


def read_pose_metadata(path: str | Path) -> dict[str, Any]:
    """How a pose-network file was trained (`info` of `save_pose_weights`; {} for older files)."""
    return json.loads(_pose_metadata(Path(path)).get("info", "{}"))


def load_pose_weights(path: str | Path) -> PoseNet:
    """The pose network of a `save_pose_weights` file, in float32 and eval mode."""
    path = Path(path)
    _pose_metadata(path)
    net = PoseNet()
    _load_state_strict(net, {k: v.float() for k, v in load_file(str(path)).items()}, path)
    return net.eval()


def save_training_checkpoint(path: str | Path, state: dict[str, Any]) -> None:
    """torch.save `state` atomically (replacing the previous checkpoint of the same run)."""
    atomic_write(Path(path), lambda tmp: torch.save(state, tmp), overwrite=True)


def load_training_checkpoint(path: str | Path) -> dict[str, Any]:
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: training checkpoint not found")
    try:
        # weights_only: tensors, lists, dicts and numbers only. A checkpoint someone sent you
        # cannot run code when it is loaded; one that holds anything else is refused.
        return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise CheckpointError(f"{path}: refused: the checkpoint holds objects other than tensors, lists, dicts "
                              f"and numbers, which could run code when loaded ({first})") from exc
    except Exception as exc:  # torch raises many types for truncated / foreign files
        raise CheckpointError(f"{path}: cannot read training checkpoint ({exc})") from exc
