"""Where a recording goes: an .rrd file, a spawned viewer, a web viewer, a running viewer.

A file is streamed into a locked `NAME.PID.partial` in the target folder (`rrd_files`) and takes
the target's name when the recording closes, only once `rerun rrd verify` accepts it: a reader
never sees half a file, a failed write (a full disk) is an error and never the user's file, an
existing file is kept unless `overwrite`, and a Ctrl-C still leaves a complete file with the frames
logged so far. A killed run leaves its partial, which `chadet-viz recover` turns into a recording.

The footer (a manifest of every chunk, which gives the viewer and `rerun.chunk.RrdReader.store`
random access, and which `rerun rrd verify` requires) is held in memory until the file is
closed. That is ~180 kB a frame with the default layout (~80 chunks), so long runs stream
without it and memory stays flat; `rerun rrd optimize IN -o OUT` adds it afterwards.
"""
from __future__ import annotations

import os
import signal
import socket
import subprocess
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
from chadet_viz.rrd_files import PartialRecording, RecordingError, incomplete, left_behind, rerun_executable

#: gRPC port of the viewers this app starts (Rerun's default) and the web viewer's HTTP port.
GRPC_PORT = 9876
WEB_PORT = 9090
_VIEWER_START_TIMEOUT_S = 20.0
#: Longest run whose .rrd gets a footer unless `Output.footer` says otherwise (~90 MB of
#: manifest at the default layout).
FOOTER_MAX_FRAMES = 500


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

    Leaving the block normally or by KeyboardInterrupt finalises the file, checks it and renames
    it into place; any other exception discards the partial file. `left_behind` lists the partial
    recordings of killed runs found beside the target.
    """

    def __init__(self, output: Output, blueprint: rrb.Blueprint, application_id: str = "chadet_viz",
                 recording_name: str | None = None, frames: int | None = None) -> None:
        self.output = output
        self.footer = output.save is not None and output.writes_footer(frames)
        self.blueprint = blueprint
        self.rec = rr.RecordingStream(application_id)
        self.recording_name = recording_name
        self._partial: PartialRecording | None = None
        self.left_behind: list[Path] = []
        self._web_viewer: subprocess.Popen | None = None

    def __enter__(self) -> rr.RecordingStream:
        check_output(self.output)
        sinks: list = []
        viewers: list[str] = []          # gRPC URLs; one sink each even when options name the same one
        local = f"rerun+http://127.0.0.1:{GRPC_PORT}/proxy"
        try:
            if self.output.save is not None:
                self.left_behind = left_behind(self.output.save)
                self._partial = PartialRecording(self.output.save)
                sinks.append(rr.FileSink(self._partial.path, write_footer=self.footer))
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
            self._discard()
            raise
        if self.recording_name:
            self.rec.send_recording_name(self.recording_name)
        return self.rec

    def _start_web_viewer(self) -> subprocess.Popen:
        # `rr.serve_web_viewer` binds every interface; the CLI can bind loopback only. Its own
        # session (process group), so a Ctrl-C in this terminal reaches this app alone and the
        # viewer is stopped by `close_web_viewer`.
        command = [rerun_executable(), "--web-viewer", "--bind", "127.0.0.1", "--port", str(GRPC_PORT),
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
            try:
                if self._partial is not None:
                    if keep:
                        self._publish(self._partial.path, self.output.save)
                    else:
                        self._discard()
            finally:
                if self._partial is not None:
                    self._partial.release()
                if not keep:
                    self.close_web_viewer()

    def _publish(self, partial: Path, target: Path) -> None:
        problem = incomplete(partial, self.footer)
        if problem is not None:
            raise RecordingError(f"{target}: the recording could not be written: {problem}; the frames written "
                                 f"before are in {partial}: run `chadet-viz recover {partial}` once that is fixed")
        try:
            publish(partial, target, self.output.overwrite)
        except FileExistsError as exc:
            raise RecordingError(str(exc)) from exc

    def _discard(self) -> None:
        if self._partial is not None:
            self._partial.path.unlink(missing_ok=True)
            self._partial.release()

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
