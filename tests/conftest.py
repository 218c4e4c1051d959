"""Shared test fixtures."""
from __future__ import annotations

import numpy as np
import pytest

from chadet_core.data.frame import Frame, FrameId


@pytest.fixture(autouse=True)
def errors_as_users_see_them(monkeypatch):
    """Every test runs without CHADET_DEBUG (whatever the shell has), and a `--debug` run
    inside a test, which sets it, is undone afterwards."""
    monkeypatch.setenv("CHADET_DEBUG", "0")


def _quantised(depth: np.ndarray) -> np.ndarray:
    """Depth on the uint16/256 grid, so a PNG round trip is exact."""
    return (np.round(depth * 256.0) / 256.0).astype(np.float32)


@pytest.fixture
def make_frames():
    """`make(n, height=40, width=128, gt=True, pose=False, seed=0) -> list[Frame]`: random small
    frames sharing one K; ~5 % sparse points, dense ground truth, poses walking along z."""

    def make(n: int, height: int = 40, width: int = 128, *, gt: bool = True, pose: bool = False,
             seed: int = 0) -> list[Frame]:
        rng = np.random.default_rng(seed)
        K = np.array([[0.8 * width, 0.0, width / 2 - 0.5], [0.0, 0.8 * width, height / 2 + 0.25], [0.0, 0.0, 1.0]])
        frames = []
        for i in range(n):
            dense = _quantised(rng.uniform(1.0, 80.0, (height, width)))
            sparse = np.where(rng.random((height, width)) < 0.05, dense, 0).astype(np.float32)
            T = np.eye(4)
            T[2, 3] = 0.1 * i
            frames.append(Frame(
                rgb=rng.integers(0, 256, (height, width, 3), dtype=np.uint8),
                sparse_depth=sparse,
                K=K,
                id=FrameId("synthetic", "s", f"{i}"),
                gt_depth=dense if gt else None,
                pose=T if pose else None,
            ))
        return frames

    return make


# --------------------------------------------------------------------------------------------
# The Rerun app (tests/test_app_*.py)

APP_FRAME_SIZE = (64, 224)  # (height, width): small, but every decoder stride (2..16) divides it


@pytest.fixture
def rerun_strict(monkeypatch):
    """Logging mistakes raise instead of warning, in this process and in children."""
    import rerun as rr

    monkeypatch.setenv("RERUN_STRICT", "1")
    previous = rr.strict_mode()
    rr.set_strict_mode(True)
    yield
    rr.set_strict_mode(previous)


@pytest.fixture(scope="module")
def one_torch_thread():
    """One torch thread: on tiny frames it is as fast, and on a busy 2-core machine many times
    faster than two (idle OpenMP threads spin against the other processes)."""
    import torch

    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


@pytest.fixture(scope="session")
def untrained_chadet():
    """Builds a seeded random CHADET whose depth heads have PyTorch's full default
    initialisation. The real one starts them at HEAD_INIT_STD (the output starts within about
    1 % of the quasi-dense map), which would leave the decoder's effect on the depth too small
    to see in tests about attention and knock-outs."""
    import torch

    from chadet_core.model import Chadet, ChadetConfig

    def build(config: ChadetConfig | None = None, seed: int = 0) -> Chadet:
        torch.manual_seed(seed)
        net = Chadet(config)
        for head in [net.output_head, *net.stage_heads]:
            head.reset_parameters()
        return net.eval()

    return build


def _random_weights(tmp_path_factory, domain: str, name: str):
    """A randomly initialised CHADET of `domain` saved as weights (the shipped ones are trained apart)."""
    import torch

    from chadet_core.inference.weights import save_weights
    from chadet_core.model import Chadet, ChadetConfig

    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("weights") / f"{name}.safetensors"
    save_weights(path, Chadet(ChadetConfig.for_domain(domain)))
    return path


@pytest.fixture(scope="session")
def street_weights(tmp_path_factory):
    return _random_weights(tmp_path_factory, "outdoor", "street")


@pytest.fixture(scope="session")
def room_weights(tmp_path_factory):
    return _random_weights(tmp_path_factory, "indoor", "room")


@pytest.fixture(scope="session")
def kitti_frames():
    """6 frames of the held-out synthetic street at 64x224, with their camera poses."""
    from chadet_core.data.synthetic import SyntheticWorld

    return SyntheticWorld("street", 1_000_001, *APP_FRAME_SIZE).render_sequence(6)


@pytest.fixture(scope="session")
def kitti_drive(tmp_path_factory, kitti_frames):
    """A KITTI-layout root holding drive 0005: `kitti_frames` as raw frames 0..5, 4 of them with
    sparse depth and ground truth (ids 1..4), and OXTS packets written from their poses."""
    from chadet_core.data.kitti import write_kitti_drive

    root = tmp_path_factory.mktemp("kitti")
    write_kitti_drive(root, kitti_frames, drive="0005", first_depth_id=1)
    return root


@pytest.fixture
def read_rrd():
    """`read(path) -> {entity path: [(frame or None, {component: value}), ...]}` for every row
    of the recording store, plus `read.blueprint(path)`. Static rows (frame None) come first in
    the order they were logged, so the last of them is the one the viewer shows."""
    from rerun.chunk import RrdReader

    def rows(path, store=None):
        reader = RrdReader(path)
        entities: dict[str, list] = {}
        for chunk in reader.stream(store=store).to_chunks():
            batch = chunk.to_record_batch()
            names = [n for n in batch.schema.names if ":" in n]
            frames = batch.column("frame").to_pylist() if "frame" in batch.schema.names else [None] * batch.num_rows
            columns = {n: batch.column(n).to_pylist() for n in names}
            for r, frame in enumerate(frames):
                entities.setdefault(chunk.entity_path, []).append((frame, {n: columns[n][r] for n in names}))
        for rows_ in entities.values():
            rows_.sort(key=lambda row: -1 if row[0] is None else row[0])
        return entities

    def blueprint(path):
        return rows(path, store=RrdReader(path).blueprints()[0])

    rows.blueprint = blueprint
    return rows
