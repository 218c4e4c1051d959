"""The app's own resource use, sampled per frame so a recording shows whether a long run grows."""
from __future__ import annotations

from dataclasses import dataclass

import psutil


@dataclass(frozen=True)
class ProcessSample:
    """Resident memory (MB) and open file descriptors (None where the OS does not say) now."""

    rss_mb: float
    open_files: int | None


def sample_process() -> ProcessSample:
    """This process's current resident set and open descriptors (psutil; no descriptor count on
    Windows, which has none)."""
    process = psutil.Process()
    with process.oneshot():
        rss_mb = process.memory_info().rss / 2**20
        open_files = process.num_fds() if hasattr(process, "num_fds") else None
    return ProcessSample(rss_mb, open_files)


def read_diagnostics(path) -> dict[str, dict[int, float]]:
    """{name: {frame: value}} of a recording's `diagnostics/*` series (frame_ms, rss_mb,
    open_files), read without decoding its images."""
    from rerun.chunk import RrdReader

    series: dict[str, dict[int, float]] = {}
    for chunk in RrdReader(path).stream().filter(content="/diagnostics/**").to_chunks():
        batch = chunk.to_record_batch()
        name = chunk.entity_path.rsplit("/", 1)[-1]
        for frame, value in zip(batch.column("frame").to_pylist(), batch.column("Scalars:scalars").to_pylist()):
            series.setdefault(name, {})[frame] = value[0]
    return series
