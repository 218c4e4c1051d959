"""Loss curves of a training run, streamed into a Rerun recording."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import rerun as rr

from chadet_core.atomic import publish, temporary_beside
from chadet_core.errors import UserInputError


class TrainingRecorder:
    """Logs each StepLog's terms under `train/<term>` on a `step` timeline; the file is written
    to a temporary name and renamed on close, so it is never half-written."""

    def __init__(self, path: Path, overwrite: bool = False) -> None:
        if path.exists() and not overwrite:
            raise UserInputError(f"{path} already exists (pass --overwrite to replace it)")
        self.path, self.overwrite = path, overwrite
        self.tmp = temporary_beside(path, ".rrd")
        self.rec = rr.RecordingStream("chadet-train")
        self.rec.save(str(self.tmp))

    def log_step(self, log) -> None:
        self.rec.set_time("step", sequence=log.step)
        for name, value in log.terms.items():
            self.rec.log(f"train/{name}", rr.Scalars(value))
        self.rec.log("train/lr", rr.Scalars(log.lr))
        self.rec.log("train/samples_per_s", rr.Scalars(log.samples_per_s))

    def log_gradients(self, step: int, report: dict[str, float]) -> None:
        """Gradient RMS per module group (`chadet_core.training.health`) under `gradients/<group>`."""
        self.rec.set_time("step", sequence=step)
        for group, rms in report.items():
            self.rec.log(f"gradients/{group}", rr.Scalars(rms))

    def log_validation(self, step: int, name: str, rgb: np.ndarray, depth: np.ndarray, max_depth: float) -> None:
        """One held-out frame's RGB and predicted depth (metres) under `validation/<name>`."""
        self.rec.set_time("step", sequence=step)
        self.rec.log(f"validation/{name}/rgb", rr.Image(rgb).compress(jpeg_quality=85))
        self.rec.log(f"validation/{name}/depth", rr.DepthImage(depth, meter=1.0, depth_range=(0.0, max_depth)))

    def close(self) -> None:
        self.rec.disconnect()
        publish(self.tmp, self.path, self.overwrite)
