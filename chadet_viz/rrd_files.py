"""The .rrd files this app writes, checked, recovered and joined with Rerun's own `rerun rrd` tools.

A recording streams into `NAME.PID.partial` beside its target `NAME`, locked (flock) while its
writer lives. When it closes, `rerun rrd verify` must accept the file before it takes the
target's name: Rerun's file sink reports a failed write (a full disk, a file-size limit) only as a
log line. A partial whose lock is free was left by a killed run (SIGKILL, the OOM killer, a power
cut); `rerun rrd merge` turns the chunks in it into a complete recording (`recover`).
"""
from __future__ import annotations

import fcntl
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from chadet_core.atomic import publish, temporary_beside, write_failure
from chadet_core.errors import ChadetError

#: RUST_LOG for the app (set before rerun loads; the user's own wins): the file sink logs a failed
#: write and goes on, and `incomplete` reports it in one line instead, so its lines are silenced.
RERUN_LOG = "warn,re_log_encoding::rrd=off,re_sdk::recording_stream=off"
PARTIAL_SUFFIX = ".partial"
RECOVERED_SUFFIX = ".recovered.rrd"
#: In-progress names: this version's, and the hidden ones earlier versions left.
_PARTIAL_NAME = re.compile(r"^(?P<name>.+\.rrd)\.\d+(?:-\d+)?\.partial$")
_LEGACY_NAMES = (re.compile(r"^\.(?P<name>.+\.rrd)\.\d+\.partial$"), re.compile(r"^\.(?P<name>.+\.rrd)\.\w+\.tmp\.rrd$"))


class RecordingError(ChadetError):
    """The recording cannot be written or streamed where asked."""


def rerun_executable() -> str:
    """The `rerun` next to this Python (the venv's), else the one on PATH."""
    beside = Path(sys.executable).with_name("rerun")
    found = str(beside) if beside.is_file() else shutil.which("rerun")
    if found is None:
        raise RecordingError("the `rerun` viewer executable is not installed (pip install rerun-sdk)")
    return found


def _rrd(*args: str) -> subprocess.CompletedProcess:
    """`rerun rrd ARGS`, its INFO lines silenced."""
    env = {**os.environ, "RUST_LOG": "error"}
    return subprocess.run([rerun_executable(), "rrd", *args], capture_output=True, text=True, env=env)


def _last_line(process: subprocess.CompletedProcess) -> str:
    lines = [line.strip() for line in (process.stderr + process.stdout).splitlines() if line.strip()]
    return lines[-1] if lines else f"exit code {process.returncode}"


class PartialRecording:
    """The in-progress file of a recording of `target`: `target.PID.partial`, created now and
    locked until `release` (or the process's end, however it ends)."""

    def __init__(self, target: Path) -> None:
        target.parent.mkdir(parents=True, exist_ok=True)
        number = 0
        while True:
            tail = f"{os.getpid()}" + (f"-{number}" if number else "")
            self.path = target.with_name(f"{target.name}.{tail}{PARTIAL_SUFFIX}")
            try:
                self._fd: int | None = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY | os.O_CLOEXEC, 0o666)
                break
            except FileExistsError:
                number += 1
        fcntl.flock(self._fd, fcntl.LOCK_EX | fcntl.LOCK_NB)

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


def target_of(partial: Path) -> Path | None:
    """The recording a partial file was being written for, or None for any other file."""
    for pattern in (_PARTIAL_NAME, *_LEGACY_NAMES):
        match = pattern.match(partial.name)
        if match:
            return partial.with_name(match["name"])
    return None


def _abandoned(partial: Path) -> bool:
    """No live writer holds the file (its run was killed, or was an earlier version's)."""
    try:
        fd = os.open(partial, os.O_RDONLY | os.O_CLOEXEC)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        return True
    except BlockingIOError:
        return False
    finally:
        os.close(fd)


def left_behind(target: Path) -> list[Path]:
    """Partial recordings of `target` whose runs were killed, oldest first."""
    if not target.parent.is_dir():
        return []
    found = [p for p in target.parent.iterdir() if target_of(p) == target and p.is_file() and _abandoned(p)]
    return sorted(found, key=lambda p: p.stat().st_mtime)


def left_behind_in(folder: Path) -> list[Path]:
    """Every abandoned partial recording in `folder`, oldest first."""
    found = [p for p in folder.iterdir() if target_of(p) is not None and p.is_file() and _abandoned(p)]
    return sorted(found, key=lambda p: p.stat().st_mtime)


def left_behind_notice(partials: list[Path]) -> str:
    """One line about partial recordings of killed runs, with the command that recovers them."""
    where = partials[0] if len(partials) == 1 else partials[0].parent
    what = "a partial recording" if len(partials) == 1 else f"{len(partials)} partial recordings"
    return f"{what} of a killed run at {where}: `chadet-viz recover {where}` turns it into a recording"


def verify(path: Path, footer: bool = True) -> str | None:
    """What `rerun rrd verify` finds wrong with `path` (footer required unless not `footer`), or None."""
    process = _rrd("verify", *([] if footer else ["--check-footers", "false"]), str(path))
    return None if process.returncode == 0 else _last_line(process)


def incomplete(path: Path, footer: bool) -> str | None:
    """Why the recording just written to `path` is not complete, or None when it is.

    A file without a footer that decodes may still have stopped at a message boundary: it is
    complete only if the file system shows no failed write either.
    """
    problem = verify(path, footer)
    cause = write_failure(path)
    if problem is None and (footer or cause is None):
        return None
    if cause is not None:
        return cause.strerror
    return f"`rerun rrd verify` rejects it: {problem}"


def _merge(inputs: list[Path], out: Path) -> None:
    """`rerun rrd merge` of `inputs` (complete or not) into the complete recording `out`."""
    process = _rrd("merge", "--continue-on-error", *map(str, inputs), "-o", str(out))
    problem = verify(out) if process.returncode == 0 else _last_line(process)
    if problem is not None:
        cause = write_failure(out)
        raise RecordingError(f"{out}: cannot write the merged recording "
                             f"({cause.strerror if cause else problem})")


def timeline_values(path: Path, timeline: str) -> list[int]:
    """The distinct times of `timeline` in the complete recording `path`, sorted."""
    from rerun.chunk import RrdReader

    values: set[int] = set()
    try:
        chunks = RrdReader(path).stream().to_chunks()
    except ValueError:          # no recording in the file: a run killed before its first chunk
        return []
    for chunk in chunks:
        batch = chunk.to_record_batch()
        if timeline in batch.schema.names:
            values.update(v for v in batch.column(timeline).to_pylist() if v is not None)
    return sorted(values)


def frames_in(path: Path) -> tuple[str, int]:
    """The recording's main timeline (`frame` for the app, `step` for training) and how many
    times it holds."""
    for timeline in ("frame", "step"):
        values = timeline_values(path, timeline)
        if values:
            return timeline, len(values)
    return "frame", 0


def recover(partial: Path, out: Path) -> tuple[str, int]:
    """Write the chunks of the abandoned `partial` as the complete recording `out` (never
    replaced), remove the partial, and return its main timeline and how many frames (or steps)
    it holds. A partial without a single frame is removed and nothing is written."""
    tmp = temporary_beside(out, ".rrd")
    try:
        _merge([partial], tmp)
        timeline, count = frames_in(tmp)
        if count:
            publish(tmp, out)
    finally:
        tmp.unlink(missing_ok=True)
    partial.unlink()
    return timeline, count


def _until(path: Path, timeline: str, times: list[int], stop: int, folder: Path) -> Path | None:
    """The part of the complete recording `path` (holding `times` on `timeline`) before `stop`
    (None if empty)."""
    if not times or times[0] >= stop:
        return None
    if times[-1] < stop:
        return path
    parts = folder / f"split-{path.stem}"
    parts.mkdir()
    process = _rrd("split", "--timeline", timeline, "-t", str(stop), "-o", str(parts), str(path))
    if process.returncode != 0:
        raise RecordingError(f"{path}: cannot split at {timeline} {stop} ({_last_line(process)})")
    first = [p for p in parts.iterdir() if p.name.endswith(f"_{times[0]}__{stop}.rrd")]
    if len(first) != 1:
        raise RecordingError(f"{path}: `rerun rrd split` wrote {sorted(p.name for p in parts.iterdir())}")
    return first[0]


def continue_runs(earlier: list[Path], current: Path, resumed_at: int, recording_id: str, out: Path) -> None:
    """Join the recordings of one training run's earlier attempts (oldest first, complete or
    left by a kill) and the `current` attempt, resumed after step `resumed_at`, into the complete
    recording `out`: one recording (`recording_id`) whose curves run from step 0.

    Each attempt redid the steps after its checkpoint, so each piece is kept only up to the step
    where the next one took over.
    """
    with tempfile.TemporaryDirectory(prefix=".join-", dir=out.parent) as scratch:
        folder = Path(scratch)
        complete = []
        for number, piece in enumerate(earlier):
            whole = folder / f"piece{number}.rrd"
            _merge([piece], whole)
            complete.append(whole)
        times = [timeline_values(p, "step") for p in complete]
        kept = []
        for number, piece in enumerate(complete):
            later = [t[0] for t in times[number + 1:] if t]
            part = _until(piece, "step", times[number], min([*later, resumed_at + 1]), folder)
            if part is not None:
                kept.append(part)
        routed = folder / "routed.rrd"
        process = _rrd("route", "--continue-on-error", "--recording-id", recording_id,
                       *map(str, [*kept, current]), "-o", str(routed))
        if process.returncode != 0:
            raise RecordingError(f"{out}: cannot join the earlier recordings ({_last_line(process)})")
        _merge([routed], out)
