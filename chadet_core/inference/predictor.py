"""From a `Frame` to a `Prediction`: load a model (CHADET weights or a classical baseline), run
it, and optionally record its internals."""
from __future__ import annotations

import copy
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import torch
import torch.nn.functional as F

from chadet_core.baselines import BASELINES, make_baseline
from chadet_core.data.frame import Frame
from chadet_core.devices import check_device, timed
from chadet_core.errors import CheckpointError, UserInputError
from chadet_core.inference.external import hub_directory, is_entry_point, load_external
from chadet_core.inference.inspection import StageSummary, direct_contributions, summarize_trace
from chadet_core.inference.weights import load_weights
from chadet_core.model import Chadet, HeadAblation
from chadet_core.model.blocks import fold_batchnorm_

WEIGHTS_DIR = Path(__file__).parents[1] / "weights"


def shipped_weights(domain: str) -> Path:
    """Path of the weights the project ships for `domain` ('street' or 'room')."""
    if domain not in ("street", "room"):
        raise UserInputError(f"domain must be 'street' or 'room', got {domain!r}")
    return WEIGHTS_DIR / f"chadet_{domain}.safetensors"


def load_depth_model(spec: str | Path | None, domain: str = "street", dataset: str | None = None) -> tuple[torch.nn.Module, str]:
    """A depth-completion model and a display name.

    Args:
        spec: None (the shipped weights for `domain`), a baseline name (nearest, linear,
            morphological), a path to a .safetensors weights file, a path to an .onnx export
            (`chadet-viz export`), which then runs through ONNX Runtime, or any other network
            (`chadet_core.inference.external`): a `package.module:factory` entry point, a
            torch.hub directory (`DIR` or `DIR:NAME`, DIR holding hubconf.py), or an ONNX file
            with its `.onnx.json` sidecar.
        dataset: tunes baselines' parameters to the dataset (outdoor / indoor).
    """

    if spec is None:
        path = shipped_weights(domain)
        if not path.is_file():
            raise CheckpointError(f"{path}: shipped weights for '{domain}' are missing (pass --ckpt)")
        return load_weights(path), f"chadet ({path.name})"
    if str(spec) in BASELINES:
        return make_baseline(str(spec), dataset), str(spec)
    if is_entry_point(str(spec)) or hub_directory(str(spec)) is not None:
        return load_external(str(spec))
    path = Path(spec)
    if not path.exists():
        raise CheckpointError(f"{path}: no such checkpoint, and not a baseline name ({', '.join(BASELINES)})")
    if path.suffix.lower() == ".onnx":
        from chadet_core.inference.external import ForeignOnnxModel, sidecar_of
        from chadet_core.inference.onnx import OnnxDepthModel

        if sidecar_of(path).is_file():      # another network, described beside its file
            model = ForeignOnnxModel(path)
            return model, model.name
        return OnnxDepthModel(path), f"chadet-onnx ({path.name})"
    return load_weights(path), f"chadet ({path.name})"


def parameter_count(model: torch.nn.Module) -> int:
    """Learned parameters of a depth model; an ONNX Runtime model reports its graph's."""
    counted = getattr(model, "num_parameters", None)
    return int(counted) if counted is not None else sum(p.numel() for p in model.parameters())


def memory_format_for(device: torch.device | str) -> torch.memory_format:
    """Channels-last on the CPU: oneDNN's transposed and depthwise convolutions run up to several
    times faster on it (the last upsample's transposed conv: 13 -> 2.3 ms), which made CHADET's
    1216x352 forward 20-32 % faster on 2 cores (395 -> 270 and 552 -> 442 ms in two A/B runs of
    benchmarks/profile_forward.py). Elsewhere the default layout."""
    return torch.channels_last if torch.device(device).type == "cpu" else torch.contiguous_format


def prepare_for_inference(model: torch.nn.Module, device: torch.device | str = "cpu") -> torch.nn.Module:
    """`model` on `device`, in eval mode, its BatchNorms folded into the convolutions before
    them, and in the device's fastest memory format (in place: pass a copy of a model that is
    still to be trained)."""
    return fold_batchnorm_(model.eval()).to(device, memory_format=memory_format_for(device))


def frame_tensors(frame: Frame, device: torch.device | str = "cpu") -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """image (1, 3, H, W) [0, 1], sparse (1, 1, H, W) metres, K (1, 3, 3) float32, the images in
    the device's fastest memory format (values are the same in any)."""
    layout = memory_format_for(device)
    image = torch.from_numpy(frame.rgb).permute(2, 0, 1).unsqueeze(0).to(device, torch.float32) / 255.0
    sparse = torch.from_numpy(frame.sparse_depth).unsqueeze(0).unsqueeze(0).to(device)
    K = torch.from_numpy(frame.K).to(device, torch.float32).unsqueeze(0)
    return image.contiguous(memory_format=layout), sparse.contiguous(memory_format=layout), K


#: Chooses a frame's query pixels (u, v) once its prediction is made (depth and, with
#: `stage_depths`, the stages' maps are set; `stages` not yet).
QueryChooser = Callable[[Frame, "Prediction"], Sequence[tuple[int, int]]]


@dataclass
class Prediction:
    """What one model made of one frame.

    Attributes:
        depth: (H, W) float32 metres.
        latency_s: model time (excluding reading and logging; on a GPU, waited for).
        quasi_dense: (H, W) sparse-to-dense map (CHADET with inspection only).
        stages: per decoder stage summaries (CHADET with inspection only).
        query_pixels: the (u, v) whose attention weights `stages` hold.
        contributions: {(stage, head): (H, W) change of the stage's depth without the head's
            own term} (`direct_contributions`; CHADET with inspection only).
        knockouts: {(stage, head): (H, W) depth change when that head is dropped}.
        chain_cut: (H, W) depth change when no head feeds the next (`HeadAblation(hierarchical=False)`).
        knockout_s: model time of the knock-outs and the chain cut.
        stage_depths: (stride, (H, W) metres) of each decoder stage's own depth map, bilinearly
            upsampled to the image, coarsest first (CHADET with `stage_depths` or inspection).
    """

    frame: Frame
    model_name: str
    depth: np.ndarray
    latency_s: float
    quasi_dense: np.ndarray | None = None
    stages: list[StageSummary] = field(default_factory=list)
    query_pixels: list[tuple[int, int]] = field(default_factory=list)
    contributions: dict[tuple[int, int], np.ndarray] = field(default_factory=dict)
    knockouts: dict[tuple[int, int], np.ndarray] = field(default_factory=dict)
    chain_cut: np.ndarray | None = None
    knockout_s: float = 0.0
    stage_depths: list[tuple[int, np.ndarray]] = field(default_factory=list)


class Predictor:
    """Runs a model on frames.

    Args:
        inspect: record attention, head outputs, stage depths and each head's direct
            contribution (CHADET only; no extra forward).
        knockouts: also compute each head's knock-out depth change and the chain cut's (one
            extra forward per head, and one).
        query_pixels: (u, v) whose attention weights are extracted, or a `QueryChooser` that
            picks them per frame; default the image centre.
        stage_depths: also return each decoder stage's depth map at the image's size (CHADET
            only; the stage heads are 1x1 convolutions, so it costs no extra forward).
    """

    def __init__(self, model: torch.nn.Module, name: str, device: str = "cpu", inspect: bool = False,
                 knockouts: bool = False, query_pixels: Sequence[tuple[int, int]] | QueryChooser | None = None,
                 stage_depths: bool = False) -> None:
        # A copy of any network with weights: folding and converting the caller's in place would
        # change a model still being trained (train --rerun validates the training model this
        # way) and the parameter count reported for it.
        check_device(device)
        has_weights = next(model.parameters(), None) is not None
        self.model = prepare_for_inference(copy.deepcopy(model) if has_weights else model, device)
        self.name, self.device = name, device
        self.is_chadet = isinstance(model, Chadet)
        self.inspect = inspect and self.is_chadet
        self.knockouts = knockouts and self.is_chadet
        self.query_pixels = query_pixels
        self.stage_depths = (stage_depths or inspect) and self.is_chadet

    def _queries(self, frame: Frame, prediction: Prediction) -> list[tuple[int, int]]:
        if callable(self.query_pixels):
            return list(self.query_pixels(frame, prediction))
        if self.query_pixels is not None:
            return list(self.query_pixels)
        h, w = frame.size
        return [(w // 2, h // 2)]

    @torch.inference_mode()
    def predict(self, frame: Frame) -> Prediction:
        image, sparse, K = frame_tensors(frame, self.device)
        stage_maps: list[torch.Tensor] = []
        with timed(self.device) as clock:
            if self.inspect:
                trace = self.model.inspect(image, sparse, K)
                depth = trace.depth
            elif self.stage_depths:
                out = self.model.forward_intermediates(image, sparse, K, stage_depths=True)
                depth, stage_maps = out.depth, out.stage_depths
            else:
                depth = self.model(image, sparse, K)
        prediction = Prediction(frame, self.name, depth[0, 0].float().cpu().numpy(), clock.seconds)
        if self.stage_depths:
            maps = [stage.depth for stage in trace.stages] if self.inspect else [
                _to_image(m, frame.size, spec.stride) for m, spec in zip(stage_maps, self.model.config.decoder_stages)]
            prediction.stage_depths = [(spec.stride, m[0, 0].float().cpu().numpy())
                                       for m, spec in zip(maps, self.model.config.decoder_stages)]
        if self.inspect:
            prediction.quasi_dense = trace.quasi_dense[0, 0].float().cpu().numpy()
            prediction.contributions = direct_contributions(self.model, trace)
            prediction.query_pixels = self._queries(frame, prediction)
            prediction.stages = summarize_trace(trace, prediction.query_pixels)
        if self.knockouts:
            with timed(self.device) as clock:
                for stage in self.model.config.decoder_stages:
                    for head in range(stage.heads):
                        dropped = self.model(image, sparse, K, HeadAblation(dropped=frozenset({(stage.index, head)})))
                        prediction.knockouts[(stage.index, head)] = (dropped - depth)[0, 0].float().cpu().numpy()
                cut = self.model(image, sparse, K, HeadAblation(hierarchical=False))
                prediction.chain_cut = (cut - depth)[0, 0].float().cpu().numpy()
            prediction.knockout_s = clock.seconds
        return prediction


def _to_image(stage_depth: torch.Tensor, size: tuple[int, int], stride: int) -> torch.Tensor:
    """A decoder stage's depth (B, 1, H_pad / stride, W_pad / stride) upsampled bilinearly to the
    padded input and cropped to the image (H, W), as `Chadet.inspect` records it."""
    padded = (stage_depth.shape[-2] * stride, stage_depth.shape[-1] * stride)
    full = F.interpolate(stage_depth.float(), size=padded, mode="bilinear", align_corners=False)
    return full[..., : size[0], : size[1]]
