"""One entry point from a dataset name and a path to a reader (what the CLI calls)."""
from __future__ import annotations

import inspect
from pathlib import Path
from typing import Any

from chadet_core.data.base import Reader
from chadet_core.data.folder import FolderReader
from chadet_core.data.kitti import KittiReader, KittiValSelectionReader, kitti_drives
from chadet_core.data.nyuv2 import NyuH5Reader, NyuLabeledReader
from chadet_core.data.void import VoidReader
from chadet_core.errors import DataError

DATASETS = ("kitti", "kitti-val-selection", "void", "nyuv2", "folder")


def open_reader(dataset: str, root: str | Path, sequence: str | None = None, **opts: Any) -> Reader:
    """A reader for `dataset` at `root`; `opts` are the reader's keyword options.

    - kitti: `KittiReader(root, sequence)`; sequence is a drive (`0005` or the full name).
    - kitti-val-selection: `KittiValSelectionReader(root, sequence)`; sequence keeps one drive.
    - void: `VoidReader(root, density=1500, split="test")`; a sequence reads that sequence instead.
    - nyuv2: a `.mat` file -> `NyuLabeledReader`, sequence (if given) is the split (test/train/all);
      a folder -> `NyuH5Reader` of `root/sequence` (or `root`).
    - folder: `FolderReader` of `root/sequence` (or `root`).

    Unknown names and options raise DataError listing the accepted ones.
    """
    root = Path(root)
    if dataset == "kitti":
        return _build(KittiReader, dataset, root, sequence, **opts)
    if dataset == "kitti-val-selection":
        return _build(KittiValSelectionReader, dataset, root, sequence, **opts)
    if dataset == "void":
        return _build(VoidReader, dataset, root, sequence=sequence, **opts)
    if dataset == "nyuv2":
        if not root.exists():
            raise DataError(f"{root}: not found (expected the labeled .mat file or a folder of .h5 files)")
        if root.is_file():
            return _build(NyuLabeledReader, dataset, root, **({"split": sequence} if sequence else {}), **opts)
        return _build(NyuH5Reader, dataset, _subfolder(root, sequence), **opts)
    if dataset == "folder":
        return _build(FolderReader, dataset, _subfolder(root, sequence), **opts)
    raise DataError(f"unknown dataset {dataset!r}: expected one of {', '.join(DATASETS)}")


def sequences_of(dataset: str, root: str | Path, camera: str = "image_02") -> list[str | None]:
    """What a run given no sequence goes over: every KITTI drive with raw images and sparse depth
    (a KITTI reader reads one drive); for the other datasets [None], since their readers read the
    whole split or folder when given no sequence."""
    if dataset == "kitti":
        return list(kitti_drives(root, camera))
    return [None]


def _subfolder(root: Path, sequence: str | None) -> Path:
    if sequence is None:
        return root
    if not (root / sequence).is_dir():
        found = sorted(p.name for p in root.iterdir() if p.is_dir()) if root.is_dir() else []
        raise DataError(f"{root / sequence}: sequence folder not found; folders found: {', '.join(found) or 'none'}")
    return root / sequence


def _build(cls: type[Reader], dataset: str, *args: Any, **kwargs: Any) -> Reader:
    # Checked here, not by catching TypeError, so a TypeError inside a reader is never masked.
    parameters = inspect.signature(cls).parameters
    unknown = sorted(set(kwargs) - set(parameters))
    if unknown:
        accepted = [name for name, p in parameters.items() if p.kind is p.KEYWORD_ONLY or p.default is not p.empty]
        raise DataError(f"{dataset}: unknown option(s) {', '.join(unknown)}; accepted: {', '.join(accepted)}")
    return cls(*args, **kwargs)
