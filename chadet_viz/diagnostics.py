"""The app's own resource use, sampled per frame so a recording shows whether a long run grows."""
from __future__ import annotations

import os
import resource
import sys
from dataclasses import dataclass


@dataclass(frozen=True)
class ProcessSample:
    """Resident memory (MB) and open file descriptors (None where the OS does not say) now."""

    rss_mb: float
    open_files: int | None


def sample_process() -> ProcessSample:
    """This process's current resident set and descriptor count (Linux: /proc; elsewhere the
    peak resident set and no descriptor count)."""
    try:
        with open("/proc/self/statm", "rb") as statm:
            resident_pages = int(statm.read().split()[1])
        rss_mb = resident_pages * os.sysconf("SC_PAGE_SIZE") / 2**20
        open_files = len(os.listdir("/proc/self/fd")) - 1   # minus the listing's own descriptor
    except OSError:
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        rss_mb = peak / 2**20 if sys.platform == "darwin" else peak / 2**10   # bytes vs KiB
        open_files = None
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
