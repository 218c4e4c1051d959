"""Slow checks with real processes: the recording in the real (headless) viewer, and a Ctrl-C
sent to the command line. Run with `make test-slow`.

The viewer needs a Vulkan driver; without a GPU that is Debian's software one, in the packages
`mesa-vulkan-drivers` and `libvulkan1`.
"""
from __future__ import annotations

import glob
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from chadet_viz.cli import app

pytestmark = [pytest.mark.slow, pytest.mark.usefixtures("one_torch_thread", "rerun_strict")]
BIN = Path(sys.executable).parent
SOFTWARE_VULKAN = "/usr/share/vulkan/icd.d/lvp_icd.*.json"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _view_ids(read_rrd, path: Path) -> dict[str, list[str]]:
    """View name -> ids of the views with that name (a name can repeat in several tabs)."""
    ids: dict[str, list[str]] = {}
    for entity, rows in read_rrd.blueprint(path).items():
        for _, row in rows:
            if entity.startswith("/view/") and "ViewBlueprint:display_name" in row:
                ids.setdefault(row["ViewBlueprint:display_name"][0], []).append(entity.rsplit("/", 1)[-1])
    return ids


def _screenshot(client, view_ids: list[str], path: Path) -> bool:
    """Screenshot the first of `view_ids` the viewer shows (views of hidden tabs are not found)."""
    for view_id in view_ids:
        try:
            client.save_screenshot(str(path), view_id=view_id)
            return True
        except Exception:  # the client raises plain errors for "not found" and "not ready"
            continue
    return False


def _as_from_a_terminal() -> None:
    """Child set-up: Ctrl-C at its default, as a shell gives a foreground command.

    A shell starts background jobs (`make test-slow &`) with SIGINT ignored, and children inherit
    that; Python then installs no KeyboardInterrupt handler and the signal would do nothing.
    """
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _stop(process: subprocess.Popen) -> None:
    if process.poll() is None:
        os.killpg(process.pid, signal.SIGTERM)
        try:
            process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait()


def test_headless_viewer_shows_the_recording(tmp_path, street_weights, read_rrd):
    from rerun.experimental import ViewerClient

    if not glob.glob(SOFTWARE_VULKAN):
        pytest.fail("no Vulkan driver: run `make test-slow`, which installs Debian's mesa-vulkan-drivers and libvulkan1")
    path = tmp_path / "demo.rrd"
    result = CliRunner().invoke(app, ["demo", "--size", "128x448", "--frames", "0:2", "--ckpt", str(street_weights),
                                      "--save", str(path)])
    assert result.exit_code == 0, result.output
    ids = _view_ids(read_rrd, path)
    port = _free_port()
    # Its own process group: `rerun` is a wrapper that starts the viewer binary as a child.
    viewer = subprocess.Popen([str(BIN / "rerun"), "--headless", "--bind", "127.0.0.1", "--port", str(port), str(path)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.monotonic() + 90
        shots = {"RGB": tmp_path / "rgb.png", "prediction": tmp_path / "prediction.png"}
        while True:
            try:
                client = ViewerClient.connect(f"rerun+http://127.0.0.1:{port}/proxy")
            except ConnectionError:
                client = None
            if client is not None and all(_screenshot(client, ids[name], shot) for name, shot in shots.items()):
                rgb = cv2.imread(str(shots["RGB"]))
                # The recording loads lazily: wait until the street's texture is on screen.
                if len(np.unique(rgb.reshape(-1, 3), axis=0)) > 500:
                    break
            assert viewer.poll() is None, "the viewer exited"
            assert time.monotonic() < deadline, "the viewer never showed the recording"
            time.sleep(1.0)
        client.save_screenshot(str(tmp_path / "viewer.png"))
    finally:
        _stop(viewer)
    prediction = cv2.imread(str(shots["prediction"])).reshape(-1, 3).astype(int)
    background = np.median(prediction[:50], axis=0)     # the view's first row is background
    assert (np.abs(prediction - background).sum(axis=1) > 30).mean() > 0.2, "the prediction view is blank"
    whole = cv2.imread(str(tmp_path / "viewer.png"))
    assert whole.shape[:2] == (1080, 1920) and whole.std() > 10


@pytest.mark.parametrize("stop_signal", [signal.SIGINT, signal.SIGTERM], ids=["ctrl-c", "sigterm"])
def test_ctrl_c_or_sigterm_leaves_a_complete_recording(tmp_path, street_weights, read_rrd, stop_signal):
    path = tmp_path / "run.rrd"
    command = [str(BIN / "chadet-viz"), "demo", "--size", "64x224", "--ckpt", str(street_weights), "--save", str(path),
               "--stages", "none"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                               preexec_fn=_as_from_a_terminal)
    partial = list(tmp_path.glob("run.rrd.*.partial"))
    deadline = time.monotonic() + 120
    # Interrupt once a few frames are in the temporary file: the blueprint alone is about 180 kB,
    # a 64x224 frame about 270 kB.
    while not (partial and partial[0].stat().st_size > 1_000_000):
        assert process.poll() is None, process.communicate()
        assert time.monotonic() < deadline, "no frame was logged"
        time.sleep(0.2)
        partial = list(tmp_path.glob("run.rrd.*.partial"))
    process.send_signal(stop_signal)
    out, err = process.communicate(timeout=60)
    assert process.returncode == 0, err
    assert "interrupted" in err and "Traceback" not in err
    verify = subprocess.run([str(BIN / "rerun"), "rrd", "verify", str(path)], capture_output=True, text=True, timeout=60)
    assert verify.returncode == 0, verify.stderr
    frames = [f for f, _ in read_rrd(path)["/world/camera/prediction"]]
    assert 0 < len(frames) < 20 and frames == list(range(len(frames)))


def test_connect_streams_into_a_running_viewer(tmp_path, street_weights, read_rrd):
    from rerun.experimental import ViewerClient

    if not glob.glob(SOFTWARE_VULKAN):
        pytest.fail("no Vulkan driver: run `make test-slow`, which installs Debian's mesa-vulkan-drivers and libvulkan1")
    port = _free_port()
    viewer = subprocess.Popen([str(BIN / "rerun"), "--headless", "--bind", "127.0.0.1", "--port", str(port)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        url = f"rerun+http://127.0.0.1:{port}/proxy"
        deadline = time.monotonic() + 60
        while True:
            try:
                socket.create_connection(("127.0.0.1", port), timeout=1).close()
                break
            except OSError:
                assert time.monotonic() < deadline, "the viewer never listened"
                time.sleep(0.5)
        # Saved as well, to learn the blueprint's view ids: both sinks get the same blueprint.
        path = tmp_path / "also.rrd"
        result = CliRunner().invoke(app, ["demo", "--size", "128x448", "--frames", "0:2", "--ckpt", str(street_weights),
                                          "--connect", url, "--save", str(path), "--stages", "none"])
        assert result.exit_code == 0, result.output
        assert f"recording: {path}, {url}" in result.output
        shot = tmp_path / "rgb.png"
        client = ViewerClient.connect(url)
        deadline = time.monotonic() + 60
        while not (_screenshot(client, _view_ids(read_rrd, path)["RGB"], shot)
                   and len(np.unique(cv2.imread(str(shot)).reshape(-1, 3), axis=0)) > 500):
            assert time.monotonic() < deadline, "the streamed frames never showed"
            time.sleep(1.0)
    finally:
        _stop(viewer)


@pytest.mark.parametrize("stop_signal", [signal.SIGINT, signal.SIGTERM], ids=["ctrl-c", "sigterm"])
def test_serve_binds_the_web_viewer_to_loopback_and_stops_it_on_ctrl_c_or_sigterm(tmp_path, street_weights,
                                                                                    stop_signal):
    import urllib.request

    from chadet_viz.recording import GRPC_PORT, WEB_PORT

    for port in (GRPC_PORT, WEB_PORT):
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                pytest.fail(f"port {port} on 127.0.0.1 is taken by another program: free it to run this test")
    command = [str(BIN / "chadet-viz"), "demo", "--size", "64x224", "--frames", "0:2", "--ckpt", str(street_weights),
               "--serve", "--stages", "none"]
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                               env={**os.environ, "OMP_NUM_THREADS": "1"}, preexec_fn=_as_from_a_terminal)
    try:
        deadline = time.monotonic() + 120
        while True:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{WEB_PORT}/", timeout=2) as response:
                    assert response.status == 200
                break
            except OSError:
                assert process.poll() is None, process.communicate()
                assert time.monotonic() < deadline, "the web viewer never answered"
                time.sleep(0.5)
        listening = subprocess.run(["ss", "-ltn"], capture_output=True, text=True).stdout
        ours = [line.split()[3] for line in listening.splitlines()[1:] if line.split()[3].endswith((f":{WEB_PORT}", f":{GRPC_PORT}"))]
        assert ours and all(address.startswith("127.0.0.1:") for address in ours), ours
        # Ctrl-C while still logging or while serving: either way nothing may be left running.
        time.sleep(2.0)
        process.send_signal(stop_signal)
        out, err = process.communicate(timeout=60)
        assert process.returncode == 0, err
        assert "127.0.0.1:9090" in out + err and "Traceback" not in err
        with pytest.raises(OSError):
            urllib.request.urlopen(f"http://127.0.0.1:{WEB_PORT}/", timeout=2)
    finally:
        # SIGTERM first: a SIGKILL cannot stop the viewer, which runs in its own session.
        if process.poll() is None:
            process.terminate()
            try:
                process.wait(timeout=30)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
