"""CHADET: the network, its data readers, training, evaluation and inference."""
from __future__ import annotations

from importlib import metadata


def installed_version(package: str) -> str | None:
    """Version of an installed distribution (e.g. `torch`, `rerun-sdk`), None when absent."""
    try:
        return metadata.version(package)
    except metadata.PackageNotFoundError:
        return None
