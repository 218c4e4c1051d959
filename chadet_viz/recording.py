"""Where a recording goes: an .rrd file, a spawned viewer, a web viewer, a running viewer.

A file is written under a temporary name in the target folder and renamed when the recording
is closed: a reader never sees half a file, an existing file is kept unless `overwrite`, and a
Ctrl-C still leaves a complete file with the frames logged so far.

The footer (a manifest of every chunk, which gives the viewer and `rerun.chunk.RrdReader.store`
random access, and which `rerun rrd verify` requires) is held in memory until the file is
closed. That is ~180 kB a frame with the default layout (~80 chunks), so long runs stream
without it and memory stays flat; `rerun rrd optimize IN -o OUT` adds it afterwards.
"""
from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from urllib.parse import quote, urlparse

import rerun as rr
import rerun.blueprint as rrb

from chadet_core.atomic import publish
from chadet_core.errors import ChadetError

#: gRPC port of the viewers this app starts (Rerun's default) and the web viewer's HTTP port.
GRPC_PORT = 9876
WEB_PORT = 9090
_VIEWER_START_TIMEOUT_S = 20.0
#: Longest run whose .rrd gets a footer unless `Output.footer` says otherwise (~90 MB of
#: manifest at the default layout).
FOOTER_MAX_FRAMES = 500


class RecordingError(ChadetError):
    """The recording cannot be written or streamed where asked."""


@dataclass(frozen=True)
class Output:
    """Sinks of one recording.

    Attributes:
        save: .rrd path, or None when only streaming.
        overwrite: replace an existing `save` file.
        spawn: start a native viewer and stream to it.
        serve: start a web viewer bound to 127.0.0.1 and stream to it.
        connect: stream to a running viewer at this `rerun+http://host:port/proxy` URL.
        footer: write the .rrd's footer; None: only for runs of at most `FOOTER_MAX_FRAMES`.
    """

    save: Path | None = None
    overwrite: bool = False
    spawn: bool = False
    serve: bool = False
    connect: str | None = None
    footer: bool | None = None

    def writes_footer(self, frames: int | None) -> bool:
        """Whether the .rrd of a run of `frames` frames (None: unknown) gets its footer."""
        if self.footer is not None:
            return self.footer
        return frames is None or frames <= FOOTER_MAX_FRAMES

    def describe(self) -> str:
        """Where the recording went, for the final message."""
        places = [str(self.save)] if self.save is not None else []
        if self.spawn:
            places.append("the spawned viewer")
        if self.serve:
            places.append(web_viewer_url(WEB_PORT, GRPC_PORT))
        if self.connect:
            places.append(self.connect)
        return ", ".join(places)


def check_output(output: Output) -> None:
    """Fail before any work when the output cannot be produced."""
    if output.save is None and not (output.spawn or output.serve or output.connect):
        raise RecordingError("nowhere to send the recording: give --save, --spawn, --serve or --connect")
    if output.spawn and output.serve:
        raise RecordingError(f"--spawn and --serve both start a viewer on port {GRPC_PORT}: choose one")
    if output.save is not None:
        if output.save.suffix != ".rrd":
            raise RecordingError(f"{output.save}: recordings are .rrd files")
        if output.save.is_dir():
            raise RecordingError(f"{output.save}: is a folder, not an .rrd file")
        if output.save.exists() and not output.overwrite:
            raise RecordingError(f"{output.save} already exists (pass --overwrite to replace it)")
    if output.connect:
        _check_viewer_url(output.connect)


def web_viewer_url(web_port: int, grpc_port: int) -> str:
    return f"http://127.0.0.1:{web_port}/?url={quote(f'rerun+http://127.0.0.1:{grpc_port}/proxy', safe='')}"


def _check_viewer_url(url: str) -> None:
    """A `rerun+http(s)://host:port/proxy` URL that answers: a wrong one would buffer silently."""
    parsed = urlparse(url)
    if parsed.scheme not in ("rerun", "rerun+http", "rerun+https") or parsed.path != "/proxy" or not parsed.hostname:
        raise RecordingError(f"--connect {url!r}: expected rerun+http://HOST:PORT/proxy")
    port = parsed.port or GRPC_PORT
    try:
        socket.create_connection((parsed.hostname, port), timeout=2.0).close()
    except OSError as exc:
        raise RecordingError(f"--connect {url}: no viewer answers at {parsed.hostname}:{port} ({exc.strerror or exc})") from exc


def _rerun_executable() -> str:
    """The `rerun` next to this Python (the venv's), else the one on PATH."""
    beside = Path(sys.executable).with_name("rerun")
    found = str(beside) if beside.is_file() else shutil.which("rerun")
    if found is None:
        raise RecordingError("the `rerun` viewer executable is not installed (pip install rerun-sdk)")
    return found


def _wait_for_port(port: int, process: subprocess.Popen, what: str) -> None:
    deadline = time.monotonic() + _VIEWER_START_TIMEOUT_S
    while time.monotonic() < deadline:
        if process.poll() is not None:
            raise RecordingError(f"the {what} exited at start (code {process.returncode}); is port {port} in use?")
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
            return
        except OSError:
            time.sleep(0.2)
    raise RecordingError(f"the {what} did not open port {port} within {_VIEWER_START_TIMEOUT_S:.0f} s")


class Recording:
    """A `RecordingStream` whose sinks follow `output`; use as a context manager.

    Leaving the block normally or by KeyboardInterrupt finalises the file and renames it into
    place; any other exception discards the temporary file.
    """

    def __init__(self, output: Output, blueprint: rrb.Blueprint, application_id: str = "chadet_viz",
                 recording_name: str | None = None, frames: int | None = None) -> None:
        self.output = output
        self.footer = output.save is not None and output.writes_footer(frames)
        self.blueprint = blueprint
        self.rec = rr.RecordingStream(application_id)
        self.recording_name = recording_name
        self._tmp: Path | None = None
        self._web_viewer: subprocess.Popen | None = None

    def __enter__(self) -> rr.RecordingStream:
        check_output(self.output)
        sinks: list = []
        viewers: list[str] = []          # gRPC URLs; one sink each even when options name the same one
        local = f"rerun+http://127.0.0.1:{GRPC_PORT}/proxy"
        try:
            if self.output.save is not None:
                self.output.save.parent.mkdir(parents=True, exist_ok=True)
                self._tmp = self.output.save.with_name(f".{self.output.save.name}.{os.getpid()}.partial")
                sinks.append(rr.FileSink(self._tmp, write_footer=self.footer))
            if self.output.spawn:
                self.rec.spawn(port=GRPC_PORT, connect=False)
                viewers.append(local)
            if self.output.serve:
                self._web_viewer = self._start_web_viewer()
                viewers.append(local)
            if self.output.connect:
                viewers.append(self.output.connect)
            sinks += [rr.GrpcSink(url) for url in dict.fromkeys(viewers)]
            self.rec.set_sinks(*sinks, default_blueprint=self.blueprint)
        except BaseException:
            self.close_web_viewer()
            raise
        if self.recording_name:
            self.rec.send_recording_name(self.recording_name)
        return self.rec

    def _start_web_viewer(self) -> subprocess.Popen:
        # `rr.serve_web_viewer` binds every interface; the CLI can bind loopback only. Its own
        # session (process group), so a Ctrl-C in this terminal reaches this app alone and the
        # viewer is stopped by `close_web_viewer`.
        command = [_rerun_executable(), "--web-viewer", "--bind", "127.0.0.1", "--port", str(GRPC_PORT),
                   "--web-viewer-port", str(WEB_PORT), "--hide-welcome-screen"]
        process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        try:
            _wait_for_port(GRPC_PORT, process, "web viewer")
            _wait_for_port(WEB_PORT, process, "web viewer")
        except RecordingError:
            _stop(process)
            raise
        return process

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        keep = exc_type is None or issubclass(exc_type, KeyboardInterrupt)
        # A second Ctrl-C while the footer is written would leave the file incomplete.
        with interrupts_deferred():
            self.rec.disconnect()
            if self._tmp is not None:
                if keep:
                    self._publish(self._tmp, self.output.save)
                else:
                    self._tmp.unlink(missing_ok=True)
            if not keep:
                self.close_web_viewer()

    def _publish(self, tmp: Path, target: Path) -> None:
        try:
            publish(tmp, target, self.output.overwrite)
        except FileExistsError as exc:
            raise RecordingError(str(exc)) from exc

    def serve_until_interrupted(self) -> None:
        """With `serve`, keep the web viewer up until Ctrl-C (it holds the data in memory)."""
        if self._web_viewer is None:
            return
        try:
            while self._web_viewer.poll() is None:
                time.sleep(0.5)
        except KeyboardInterrupt:
            pass
        finally:
            self.close_web_viewer()

    def close_web_viewer(self) -> None:
        if self._web_viewer is not None:
            _stop(self._web_viewer)
            self._web_viewer = None


@contextmanager
def interrupts_deferred():
    """Ignore Ctrl-C and SIGTERM inside the block (main thread only: signals are delivered there)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {number: signal.signal(number, signal.SIG_IGN) for number in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for number, handler in previous.items():
            signal.signal(number, handler)


def _stop(process: subprocess.Popen) -> None:
    """Stop a viewer this module started, with its children (the `rerun` wrapper forks)."""
    if process.poll() is None:
        try:
            os.killpg(process.pid, signal.SIGTERM)
        except ProcessLookupError:
            return
        try:
            process.wait(timeout=5)
        except subprocess.TimeoutExpired:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait()
