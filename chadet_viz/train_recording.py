"""Loss curves of a training run, streamed into a Rerun recording."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import rerun as rr

from chadet_core.atomic import publish, temporary_beside
from chadet_core.errors import UserInputError
from chadet_viz.rrd_files import PartialRecording, RecordingError, continue_runs, incomplete, left_behind


class TrainingRecorder:
    """Logs each StepLog's terms under `train/<term>` on a `step` timeline.

    The file streams into a locked partial beside `path` (`rrd_files`) and takes its name on
    `close` once verified. A run resumed after `resumed_at` continues the recording of its earlier
    attempts (a finished `path`, or partials that killed attempts left): `close` joins them into one
    recording whose curves run from step 0. `left_behind` lists other runs' partials there.
    """

    def __init__(self, path: Path, overwrite: bool = False, resumed_at: int | None = None) -> None:
        self.path, self.resumed_at = path, resumed_at
        self.earlier: list[Path] = []
        if resumed_at is not None:
            self.earlier = ([path] if path.exists() else []) + left_behind(path)
        elif path.exists() and not overwrite:
            raise UserInputError(f"{path} already exists (pass --overwrite to replace it)")
        # The joined file keeps everything the earlier one held, so it may take its place.
        self.overwrite = overwrite or path in self.earlier
        self.left_behind = [] if resumed_at is not None else left_behind(path)
        self.partial = PartialRecording(path)
        self.rec = rr.RecordingStream("chadet-train")
        self.rec.set_sinks(rr.FileSink(self.partial.path))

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

    def abandon(self) -> None:
        """Stop writing and leave the partial file as a killed run would (`--resume` continues it)."""
        self.rec.disconnect()
        self.partial.release()

    def close(self) -> None:
        """Finish the file and give it `path`; a failed write is a RecordingError and keeps the partial."""
        self.rec.disconnect()
        try:
            problem = incomplete(self.partial.path, footer=True)
            if problem is not None:
                raise RecordingError(f"{self.path}: the training recording could not be written ({problem}); "
                                     f"the steps logged before are in {self.partial.path}: "
                                     f"`chadet-viz recover {self.partial.path}` once that is fixed")
            if not self.earlier:
                publish(self.partial.path, self.path, self.overwrite)
                return
            joined = temporary_beside(self.path, ".rrd")
            try:
                continue_runs(self.earlier, self.partial.path, self.resumed_at, self.rec.get_recording_id(), joined)
                publish(joined, self.path, self.overwrite)
            except BaseException:
                joined.unlink(missing_ok=True)
                raise
            for piece in [*self.earlier, self.partial.path]:
                if piece != self.path:
                    piece.unlink(missing_ok=True)
        except FileExistsError as exc:
            raise RecordingError(str(exc)) from exc
        finally:
            self.partial.release()
