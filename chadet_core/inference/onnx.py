"""CHADET as ONNX: export (K an input; dynamic batch, height and width, or one fixed size) and
`OnnxDepthModel`, which runs the file with ONNX Runtime behind the network's call signature.

The graph takes image (B, 3, H, W) in [0, 1], sparse (B, 1, H, W) metres and K (B, 3, 3), and
returns depth (B, 1, H, W) metres; it pads to a multiple of 16 and crops back inside, like the
network. Value checks (NaN, range) cannot live in a graph: `OnnxDepthModel` runs them on the host.
"""
from __future__ import annotations

import contextlib
import json
import logging
import warnings
from pathlib import Path

import numpy as np
import torch
from torch import nn

from chadet_core.atomic import atomic_write
from chadet_core.errors import CheckpointError, UserInputError
from chadet_core.model import Chadet, ChadetConfig
from chadet_core.model.inputs import synthetic_inputs, validate_inputs

ONNX_FORMAT = "chadet-onnx-v1"
INPUT_NAMES = ("image", "sparse", "K")
OUTPUT_NAME = "depth"
#: Example size traced for a dynamic export: it pads at the two coarse stages, has at least two
#: windows per axis everywhere and differs per axis, so no size is mistaken for a constant
#: (sizes 0 / 1 and equal sizes are specialised by torch.export).
_EXAMPLE_BATCH, _EXAMPLE_SIZE = 2, (75, 110)


@contextlib.contextmanager
def _quiet_exporter():
    """Silence the exporter's internal chatter (missing torchvision ops, its own deprecations)."""
    logger = logging.getLogger("torch.onnx")
    level = logger.level
    logger.setLevel(logging.ERROR)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            yield
    finally:
        logger.setLevel(level)


def export_onnx(
    model: Chadet,
    path: str | Path,
    *,
    size: tuple[int, int] | None = None,
    opset: int | None = None,
    optimize: bool = True,
    overwrite: bool = False,
    info: dict | None = None,
) -> Path:
    """Write `model` as a self-contained .onnx file (weights inside), atomically.

    Args:
        size: (height, width) for a fixed-size graph; None exports dynamic height and width.
            The batch is dynamic either way.
        opset: ONNX opset; None takes the exporter's default (20 with torch 2.13).
        optimize: run the ONNX graph optimiser (constant folding and clean-up leave about a
            third of the nodes); ONNX Runtime is as fast without it, other runtimes may not be.
        info: free-form provenance stored in the file's metadata (e.g. the source weights).
    Raises:
        FileExistsError: `path` exists and not `overwrite` (checked before the slow export).
    """
    path = Path(path)
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path} already exists (pass overwrite=True to replace it)")
    if size is not None and min(size) < 1:
        raise UserInputError(f"export size must be positive, got {size}")
    height, width = size or _EXAMPLE_SIZE
    inputs = synthetic_inputs(_EXAMPLE_BATCH, height, width)
    dynamic = torch.export.Dim.DYNAMIC
    spatial = {0: dynamic} if size else {0: dynamic, 2: dynamic, 3: dynamic}
    dynamic_shapes = {"image": spatial, "sparse": spatial, "K": {0: dynamic}}
    model = model.eval()
    with _quiet_exporter():
        program = torch.onnx.export(model, inputs, dynamo=True, dynamic_shapes=dynamic_shapes,
                                    input_names=list(INPUT_NAMES), output_names=[OUTPUT_NAME],
                                    opset_version=opset, optimize=optimize, verbose=False)
    _name_dimensions(program.model, size)
    program.model.metadata_props.update({
        "format": ONNX_FORMAT,
        "config": json.dumps(model.config.to_dict()),
        "params": str(sum(p.numel() for p in model.parameters())),
        "size": json.dumps(list(size) if size else None),
        "info": json.dumps(info or {}),
    })
    # One file: the 4 MB of weights do not need ONNX's external-data side file.
    atomic_write(path, lambda tmp: program.save(tmp, external_data=False), overwrite)
    return path


def _name_dimensions(model, size: tuple[int, int] | None) -> None:
    """Readable dimension names (batch, height, width) instead of the tracer's s35, s38, ...,
    for runtimes that build optimisation profiles per named dimension (TensorRT)."""
    import onnx_ir as ir

    h, w = size or ("height", "width")
    shapes = {"image": ["batch", 3, h, w], "sparse": ["batch", 1, h, w], "K": ["batch", 3, 3], OUTPUT_NAME: ["batch", 1, h, w]}
    for value in [*model.graph.inputs, *model.graph.outputs]:
        value.shape = ir.Shape(shapes[value.name])


#: Beside an ONNX file of another network: how its inputs and output map to CHADET's.
SIDECAR_SUFFIX = ".json"


def onnx_session(path: Path, threads: int = 0, spin: bool = False):
    """An ONNX Runtime CPU session of `path` (see `OnnxDepthModel` for `threads` and `spin`)."""
    import onnxruntime as ort

    if not path.is_file():
        raise CheckpointError(f"{path}: ONNX model not found")
    options = ort.SessionOptions()
    options.intra_op_num_threads = threads
    options.add_session_config_entry("session.intra_op.allow_spinning", "1" if spin else "0")
    try:
        return ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
    except Exception as exc:  # onnxruntime raises its own types for unreadable / invalid files
        raise CheckpointError(f"{path}: not a loadable ONNX model ({exc})") from exc


class OnnxDepthModel(nn.Module):
    """An exported CHADET run by ONNX Runtime (CPU), called like the network.

    Shapes: image (B, 3, H, W) in [0, 1], sparse (B, 1, H, W) metres, K (B, 3, 3) or (3, 3)
        -> depth (B, 1, H, W) metres, on the image's device and dtype.
    Inputs are checked with the network's own `validate_inputs`, so a wrong shape raises the same
    ValueError as PyTorch would, before ONNX Runtime sees it.

    Attributes:
        config: the exported network's ChadetConfig.
        num_parameters: its parameter count (this module holds no torch parameters).
        size: (height, width) of a fixed-size export, None if dynamic.
    """

    def __init__(self, path: str | Path, threads: int = 0, spin: bool = False, max_batch: int = 1) -> None:
        """
        Args:
            threads: intra-op threads; 0 = ONNX Runtime's default (one per core).
            spin: let idle worker threads busy-wait (ONNX Runtime's own default). Off, like the
                app's OMP_WAIT_POLICY=PASSIVE for torch: on a busy 2-core machine spinning made a
                1216x352 frame take 1.3 s instead of 0.85 s; on an idle one it gains little.
            max_batch: larger batches run as sub-batches of this many samples: the network is
                memory-bound on a CPU, so one sample at a time is as fast as a whole batch and
                needs a fraction of its memory (docs/experiments.md).
        """
        super().__init__()
        path = Path(path)
        self.session = onnx_session(path, threads, spin)
        meta = self.session.get_modelmeta().custom_metadata_map
        if meta.get("format") != ONNX_FORMAT:
            raise CheckpointError(f"{path}: not a CHADET ONNX export (no '{ONNX_FORMAT}' in its metadata; write one "
                                  f"with `chadet-viz export`, or describe another network's inputs in "
                                  f"{path.name}{SIDECAR_SUFFIX}: see chadet_core/inference/external.py)")
        if max_batch < 1:
            raise UserInputError(f"max_batch must be at least 1, got {max_batch}")
        self.path, self.max_batch = path, max_batch
        self.config = ChadetConfig.from_dict(json.loads(meta["config"]))
        self.num_parameters = int(meta["params"])
        size = json.loads(meta["size"])
        self.size = tuple(size) if size else None

    def forward(self, image: torch.Tensor, sparse: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
        image, sparse, K = validate_inputs(image, sparse, K)
        if self.size is not None and tuple(image.shape[-2:]) != self.size:
            raise UserInputError(f"{self.path.name} was exported for {self.size[0]}x{self.size[1]} (HxW) inputs, "
                             f"got {tuple(image.shape[-2:])}; export with dynamic size to run any size")
        feeds = {name: _to_numpy(t) for name, t in zip(INPUT_NAMES, (image, sparse, K))}
        parts = [self.session.run([OUTPUT_NAME], {name: array[start:start + self.max_batch] for name, array in feeds.items()})[0]
                 for start in range(0, image.shape[0], self.max_batch)]
        depth = parts[0] if len(parts) == 1 else np.concatenate(parts)
        return torch.from_numpy(depth).to(device=image.device, dtype=image.dtype)


def _to_numpy(t: torch.Tensor) -> np.ndarray:
    return t.detach().to("cpu", torch.float32).contiguous().numpy()


def max_difference(model: Chadet, onnx_model: OnnxDepthModel, height: int, width: int, batch: int = 1) -> float:
    """Largest |PyTorch - ONNX Runtime| depth in metres on a synthetic frame."""
    inputs = synthetic_inputs(batch, height, width, seed=1)
    with torch.inference_mode():
        reference = model.eval()(*inputs)
        return (onnx_model(*inputs) - reference).abs().max().item()
