"""Any depth-completion network beside CHADET: a Python entry point (`package.module:factory`), a
local torch.hub directory (`hubconf.py`), or an ONNX file with a sidecar, scored and shown as
CHADET is.

The contract: the factory (or hub entry) returns a `torch.nn.Module` whose
`forward(image, sparse, K)` takes image (B, 3, H, W) in [0, 1], sparse depth (B, 1, H, W) in
metres (0 = missing) and intrinsics K (B, 3, 3), and returns metric depth (B, 1, H, W), finite and
non-negative. A model that breaks it is refused in one line naming it.

An ONNX file of another network (`model.onnx`) is described by `model.onnx.json`:

    {"inputs": {"image": "rgb", "sparse": "lidar", "K": "intrinsics"},
     "output": "depth", "image_scale": 255.0, "image_mean": [0.485, 0.456, 0.406],
     "image_std": [0.229, 0.224, 0.225], "depth_scale": 0.001}

`inputs` names the graph input fed with each of ours (leave out those it does not take, e.g. K);
`output` the graph output (default: its first); the image is fed as
(image * image_scale - mean) / std (defaults 1, 0, 1) and the output times `depth_scale` is metres.
"""
from __future__ import annotations

import importlib
import json
import re
from pathlib import Path

import numpy as np
import torch
from torch import nn

from chadet_core.errors import UserInputError
from chadet_core.model.inputs import synthetic_inputs

#: `package.module:factory`: dotted module, then the callable's name.
_ENTRY_POINT = re.compile(r"^[A-Za-z_][\w.]*:[A-Za-z_]\w*$")
#: The input a model is checked on when it loads: small, with every size a network may need.
_CHECK_SIZE = (64, 224)


class ModelContractError(UserInputError):
    """A model's output is not (B, 1, H, W) finite, non-negative metric depth."""


def is_entry_point(spec: str) -> bool:
    return bool(_ENTRY_POINT.match(spec)) and not Path(spec).exists()


def hub_directory(spec: str) -> tuple[Path, str | None] | None:
    """(folder, entry name) when `spec` is `DIR` or `DIR:NAME` with DIR holding a hubconf.py."""
    folder, _, name = spec.rpartition(":") if ":" in spec and not Path(spec).exists() else (spec, "", "")
    path = Path(folder)
    if (path / "hubconf.py").is_file():
        return path, name or None
    return None


class ExternalDepthModel(nn.Module):
    """A user's network called as CHADET is, its every output checked against the contract."""

    def __init__(self, network: nn.Module, name: str) -> None:
        super().__init__()
        self.network, self.name = network, name

    def forward(self, image: torch.Tensor, sparse: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
        depth = self.network(image, sparse, K)
        check_depth(depth, image.shape, self.name)
        return depth


def check_depth(depth: object, image_shape: torch.Size, name: str) -> None:
    """Refuse (one line naming the model) an output that is not finite, non-negative (B, 1, H, W)."""
    b, _, h, w = image_shape
    if not isinstance(depth, torch.Tensor):
        raise ModelContractError(f"{name}: forward returned {type(depth).__name__}, expected a depth tensor (B, 1, H, W)")
    if tuple(depth.shape) != (b, 1, h, w):
        raise ModelContractError(f"{name}: returned depth of shape {tuple(depth.shape)} for a {b}x3x{h}x{w} image, "
                                 f"expected ({b}, 1, {h}, {w})")
    if not torch.isfinite(depth).all():
        raise ModelContractError(f"{name}: returned NaN or infinite depth")
    if (depth < 0).any():
        raise ModelContractError(f"{name}: returned negative depth (min {depth.min().item():.3g} m); "
                                 "the contract is metric depth in metres")


def load_external(spec: str) -> tuple[ExternalDepthModel, str]:
    """The model an entry point or a hub directory names, checked once on a small synthetic frame."""
    hub = hub_directory(spec)
    if hub is not None:
        folder, entry = hub
        entries = _hub_entries(folder)
        if entry is None:
            if len(entries) != 1:
                raise UserInputError(f"{folder}/hubconf.py has the entries {', '.join(entries) or 'none'}: "
                                     f"name one as {folder}:NAME")
            entry = entries[0]
        if entry not in entries:
            raise UserInputError(f"{folder}/hubconf.py has no entry {entry!r}; it has {', '.join(entries) or 'none'}")
        name = f"{folder.name}:{entry}"
        network = _built(lambda: torch.hub.load(str(folder), entry, source="local"), name)
    else:
        module_name, _, factory_name = spec.partition(":")
        name = spec
        try:
            module = importlib.import_module(module_name)
        except ImportError as exc:
            raise UserInputError(f"{spec}: cannot import {module_name} ({exc})") from exc
        factory = getattr(module, factory_name, None)
        if not callable(factory):
            raise UserInputError(f"{spec}: {module_name} has no callable {factory_name}")
        network = _built(factory, name)
    model = ExternalDepthModel(network.eval(), name)
    inputs = synthetic_inputs(1, *_CHECK_SIZE)
    try:
        with torch.inference_mode():
            model(*inputs)
    except ModelContractError:
        raise
    except Exception as exc:    # the user's forward: its failure is theirs to see, in one line
        raise UserInputError(f"{name}: forward failed on a 1x3x{_CHECK_SIZE[0]}x{_CHECK_SIZE[1]} frame "
                             f"({type(exc).__name__}: {exc})") from exc
    return model, name


def _hub_entries(folder: Path) -> list[str]:
    """The entry points of `folder`/hubconf.py, by torch.hub's rule (its public callables);
    `torch.hub.list` reads GitHub repositories only."""
    import importlib.util
    import sys

    spec = importlib.util.spec_from_file_location(f"_hubconf_{abs(hash(folder.resolve()))}", folder / "hubconf.py")
    module = importlib.util.module_from_spec(spec)
    sys.path.insert(0, str(folder))         # as torch.hub.load does: hubconf imports its neighbours
    try:
        spec.loader.exec_module(module)
    except Exception as exc:
        raise UserInputError(f"{folder}/hubconf.py: cannot be imported ({type(exc).__name__}: {exc})") from exc
    finally:
        sys.path.remove(str(folder))
    return sorted(name for name in dir(module) if callable(getattr(module, name)) and not name.startswith("_"))


def _built(factory, name: str) -> nn.Module:
    try:
        network = factory()
    except Exception as exc:    # the user's code: any failure is theirs to see, in one line
        raise UserInputError(f"{name}: building the model failed ({type(exc).__name__}: {exc})") from exc
    if not isinstance(network, nn.Module):
        raise UserInputError(f"{name}: returned {type(network).__name__}, expected a torch.nn.Module")
    return network


#: The keys a sidecar may hold, and their defaults.
_SIDECAR_DEFAULTS = {"inputs": None, "output": None, "image_scale": 1.0, "image_mean": [0.0, 0.0, 0.0],
                     "image_std": [1.0, 1.0, 1.0], "depth_scale": 1.0}
_OUR_INPUTS = ("image", "sparse", "K")


def sidecar_of(path: Path) -> Path:
    from chadet_core.inference.onnx import SIDECAR_SUFFIX

    return path.with_name(path.name + SIDECAR_SUFFIX)


class ForeignOnnxModel(nn.Module):
    """Another network's ONNX file run by ONNX Runtime, fed and read as its sidecar says, its
    every output checked against the contract. Shapes as `ExternalDepthModel`."""

    def __init__(self, path: str | Path, threads: int = 0, max_batch: int = 1) -> None:
        import onnx

        from chadet_core.inference.onnx import onnx_session

        super().__init__()
        self.path = Path(path)
        self.name = f"onnx ({self.path.name})"
        settings = _read_sidecar(sidecar_of(self.path))
        self.session = onnx_session(self.path, threads)
        graph_inputs = {i.name for i in self.session.get_inputs()}
        self.feeds = settings["inputs"]
        wrong = sorted(set(self.feeds.values()) - graph_inputs)
        unfed = sorted(graph_inputs - set(self.feeds.values()))
        if wrong or unfed:
            raise UserInputError(f"{sidecar_of(self.path)}: the graph's inputs are {', '.join(sorted(graph_inputs))}"
                                 + (f"; no input named {', '.join(wrong)}" if wrong else "")
                                 + (f"; nothing feeds {', '.join(unfed)}" if unfed else ""))
        outputs = [o.name for o in self.session.get_outputs()]
        self.output = settings["output"] or outputs[0]
        if self.output not in outputs:
            raise UserInputError(f"{sidecar_of(self.path)}: the graph has no output {self.output!r}; "
                                 f"it has {', '.join(outputs)}")
        self.image_scale = float(settings["image_scale"])
        self.image_mean = np.asarray(settings["image_mean"], np.float32).reshape(1, 3, 1, 1)
        self.image_std = np.asarray(settings["image_std"], np.float32).reshape(1, 3, 1, 1)
        self.depth_scale = float(settings["depth_scale"])
        self.max_batch = max_batch
        graph = onnx.load(str(self.path), load_external_data=False).graph
        self.num_parameters = int(sum(np.prod(tensor.dims) for tensor in graph.initializer))

    def forward(self, image: torch.Tensor, sparse: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
        from chadet_core.model.inputs import validate_inputs

        image, sparse, K = validate_inputs(image, sparse, K)
        ours = {"image": (image.float().cpu().numpy() * self.image_scale - self.image_mean) / self.image_std,
                "sparse": sparse.float().cpu().numpy(), "K": K.float().cpu().numpy()}
        arrays = {graph: np.ascontiguousarray(ours[mine], dtype=np.float32) for mine, graph in self.feeds.items()}
        parts = [self.session.run([self.output], {n: a[i:i + self.max_batch] for n, a in arrays.items()})[0]
                 for i in range(0, image.shape[0], self.max_batch)]
        depth = torch.from_numpy(np.concatenate(parts) * self.depth_scale).to(image.device, torch.float32)
        check_depth(depth, image.shape, self.name)
        return depth


def _read_sidecar(path: Path) -> dict:
    if not path.is_file():
        raise UserInputError(f"{path}: not found; an ONNX file of a network other than CHADET needs it, to say "
                             f"which graph inputs take the image, the sparse depth and K (see "
                             f"chadet_core/inference/external.py)")
    try:
        given = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise UserInputError(f"{path}: not valid JSON ({exc})") from exc
    if not isinstance(given, dict):
        raise UserInputError(f"{path}: expected a JSON object")
    unknown = sorted(set(given) - set(_SIDECAR_DEFAULTS))
    if unknown:
        raise UserInputError(f"{path}: unknown key(s) {', '.join(unknown)}; accepted: {', '.join(_SIDECAR_DEFAULTS)}")
    settings = {**_SIDECAR_DEFAULTS, **given}
    inputs = settings["inputs"]
    if not isinstance(inputs, dict) or not inputs or set(inputs) - set(_OUR_INPUTS):
        raise UserInputError(f"{path}: \"inputs\" must map some of {', '.join(_OUR_INPUTS)} to the graph's input names")
    if len(settings["image_mean"]) != 3 or len(settings["image_std"]) != 3 or 0 in settings["image_std"]:
        raise UserInputError(f"{path}: image_mean and image_std take 3 numbers each (std non-zero)")
    return settings
