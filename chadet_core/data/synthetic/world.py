"""`SyntheticWorld`: procedurally generated street / room sequences as `Frame`s.

Everything is a deterministic function of (kind, seed, frame index, image size, sensor
settings): the same arguments give bit-identical arrays, and frame i does not depend on how
many frames are rendered.

Train / test: seeds in `HELD_OUT_SEEDS` (>= 1_000_000) are the test split and must never be
trained on; `TRAIN_SEEDS` are the rest. `SyntheticWorld.split` says which one a world is in,
and `SyntheticWorld.for_split(kind, "test", k)` picks the k-th world of a split.

Conventions: gt_depth is z in metres, 0 = invalid (sky in the street, or farther than
`MAX_DEPTH[kind]`); sparse_depth is 0 where there is no measurement; pose is camera-to-world
(camera x right, y down, z forward; world z up).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Iterator, Literal

import numpy as np

from chadet_core.data.frame import Frame, FrameId
from chadet_core.data.synthetic.camera_paths import room_poses, street_poses
from chadet_core.data.synthetic.render import Renderer
from chadet_core.data.synthetic.room import build_room
from chadet_core.data.synthetic.sensors import kitti_lidar, lidar_depth, vo_depth
from chadet_core.data.synthetic.street import LOOKAHEAD, build_street, street_plan
from chadet_core.errors import UserInputError

WorldKind = Literal["street", "room"]
Split = Literal["train", "test"]

SEED_LIMIT = 2**31
TRAIN_SEEDS = range(0, 1_000_000)
HELD_OUT_SEEDS = range(1_000_000, SEED_LIMIT)

MAX_DEPTH: dict[str, float] = {"street": 120.0, "room": 10.0}
#: Frame indices per world are 0 .. MAX_FRAMES-1: the street is then at most ~6 km long, where
#: float32 world coordinates are still sub-millimetre. Use more seeds for more data.
MAX_FRAMES = 5000


@dataclass(frozen=True)
class Camera:
    """Native camera of a world: KITTI raw (2011_09_26 P_rect_02) or NYU Depth v2."""

    K: np.ndarray
    height: int
    width: int


NATIVE_CAMERAS: dict[str, Camera] = {
    "street": Camera(np.array([[721.5377, 0.0, 609.5593], [0.0, 721.5377, 172.854], [0.0, 0.0, 1.0]]), 375, 1242),
    "room": Camera(np.array([[518.858, 0.0, 325.582], [0.0, 519.470, 253.736], [0.0, 0.0, 1.0]]), 480, 640),
}


def is_held_out(seed: int) -> bool:
    """True for test-split seeds (>= 1_000_000), which training must never use."""
    return seed in HELD_OUT_SEEDS


def split_of(seed: int) -> Split:
    return "test" if is_held_out(seed) else "train"


def _check_seed(seed: int) -> int:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise UserInputError(f"seed must be an integer, got {seed!r}")
    if not 0 <= int(seed) < SEED_LIMIT:
        raise UserInputError(f"seed must be in [0, {SEED_LIMIT}), got {seed}")
    return int(seed)


def _check_index(index: int) -> None:
    if not 0 <= index < MAX_FRAMES:
        raise UserInputError(f"frame index {index} outside 0..{MAX_FRAMES - 1} (use more seeds for more frames)")


def camera_for_size(kind: WorldKind, height: int | None = None, width: int | None = None) -> Camera:
    """The native camera rendered at another size, with K changed consistently.

    The native image is scaled uniformly (square pixels stay square) by the smallest factor that
    covers (height, width), then cropped: bottom-centre for the street (KITTI's crop, keeping
    the rows the LiDAR covers), centre for the room. Giving one side keeps the native aspect.
    Pixel centres stay aligned: c' = (c + 0.5) * s - 0.5, as `chadet_core.geometry.camera.scale_intrinsics`.
    """
    native = NATIVE_CAMERAS[kind]
    if height is None and width is None:
        return native
    if height is None:
        height = max(1, round(width * native.height / native.width))
    if width is None:
        width = max(1, round(height * native.width / native.height))
    if height < 8 or width < 8:
        raise UserInputError(f"image size {height}x{width} is too small (at least 8x8)")
    s = max(width / native.width, height / native.height)
    K = native.K.copy()
    K[0, 0] *= s
    K[1, 1] *= s
    K[0, 2] = (K[0, 2] + 0.5) * s - 0.5 - (native.width * s - width) / 2
    top = native.height * s - height
    K[1, 2] = (K[1, 2] + 0.5) * s - 0.5 - (top if kind == "street" else top / 2)
    return Camera(K, height, width)


class SyntheticWorld:
    """A procedurally generated world and a camera moving through it.

    Args:
        kind: "street" (KITTI-like: car camera, 64-beam LiDAR, 1242x375) or "room"
            (VOID/NYU-like: hand-held camera, visual-odometry points, 640x480).
        seed: 0 <= seed < 2**31; see `HELD_OUT_SEEDS`.
        height, width: render size (default native); see `camera_for_size`. The sensors stay
            physical: at a reduced size the same LiDAR covers fewer pixels, so it is denser.
        lidar_noise: std of Gaussian noise on the sparse depth, metres (LiDAR range for the
            street, point depth for the room). 0 = exact.
        vo_points: room only: number of corner points (VOID uses 150, 500 or 1500).
    """

    def __init__(
        self,
        kind: WorldKind,
        seed: int,
        height: int | None = None,
        width: int | None = None,
        lidar_noise: float = 0.0,
        vo_points: int = 1500,
    ) -> None:
        if kind not in NATIVE_CAMERAS:
            raise UserInputError(f"unknown world {kind!r}: expected 'street' or 'room'")
        if not lidar_noise >= 0:
            raise UserInputError(f"lidar_noise must be >= 0 metres, got {lidar_noise}")
        if vo_points < 1:
            raise UserInputError(f"vo_points must be >= 1, got {vo_points}")
        self.kind: WorldKind = kind
        self.seed = _check_seed(seed)
        self.camera = camera_for_size(kind, height, width)
        self.lidar_noise = float(lidar_noise)
        self.vo_points = int(vo_points)
        self._renderer: Renderer | None = None
        self._built_to = -math.inf  # street: x up to which the scene is built
        if kind == "street":
            self._plan = street_plan(self.seed)
            self._lidar = kitti_lidar()
        else:
            self._room = build_room(self.seed)

    @classmethod
    def for_split(cls, kind: WorldKind, split: Split, index: int, **kwargs) -> "SyntheticWorld":
        """The `index`-th world of a split: train seeds count up from 0, test from 1_000_000."""
        seeds = {"train": TRAIN_SEEDS, "test": HELD_OUT_SEEDS}.get(split)
        if seeds is None:
            raise UserInputError(f"unknown split {split!r}: expected 'train' or 'test'")
        if not 0 <= index < len(seeds):
            raise UserInputError(f"{split} world index must be in [0, {len(seeds)}), got {index}")
        return cls(kind, seeds[index], **kwargs)

    @property
    def split(self) -> Split:
        return split_of(self.seed)

    @property
    def dataset(self) -> str:
        return f"synthetic-{self.kind}"

    @property
    def K(self) -> np.ndarray:
        """(3, 3) intrinsics of the rendered images."""
        return self.camera.K.copy()

    def poses(self, indices: np.ndarray | range) -> np.ndarray:
        """(N, 4, 4) camera-to-world poses of the given frame indices."""
        indices = np.asarray(indices, dtype=np.float64)
        if self.kind == "street":
            return street_poses(self.seed, indices, self._plan.ego_lane_y)
        room = self._room
        return room_poses(self.seed, indices, room.free_centre, room.free_half_extent, room.camera_height)

    def _renderer_for(self, last_index: int) -> Renderer:
        if self.kind == "room":
            if self._renderer is None:
                self._renderer = Renderer(self._room.scene)
            return self._renderer
        x_needed = float(self.poses([last_index])[0, 0, 3]) + LOOKAHEAD
        if self._renderer is None or x_needed > self._built_to:
            # Build ahead in 500 m steps so long sequences rebuild rarely; blocks are seeded
            # one by one, so a longer street renders the same frames identically.
            self._built_to = math.ceil(x_needed / 500.0) * 500.0
            self._renderer = Renderer(build_street(self._plan, self._built_to))
        return self._renderer

    def frame(self, index: int) -> Frame:
        """Frame `index` (0 <= index < MAX_FRAMES) without neighbours."""
        _check_index(index)
        return self._render(index, self._renderer_for(index))

    def _render(self, index: int, renderer: Renderer) -> Frame:
        cam = self.camera
        pose = self.poses([index])[0]
        image = renderer.render(pose, cam.K, cam.height, cam.width)
        gt = image.depth
        gt[gt > MAX_DEPTH[self.kind]] = 0.0
        rng = np.random.default_rng([self.seed, 1 if self.kind == "street" else 2, 3, index])
        if self.kind == "street":
            sparse = lidar_depth(renderer, self._lidar, pose, cam.K, cam.height, cam.width, rng,
                                 self.lidar_noise)
        else:
            sparse = vo_depth(image.rgb, gt, self.vo_points, rng, self.lidar_noise)
        return Frame(
            rgb=image.rgb,
            sparse_depth=sparse,
            K=cam.K.copy(),
            id=FrameId(self.dataset, f"seed{self.seed}", f"{index:010d}"),
            gt_depth=gt,
            pose=pose,
        )

    def frames(self, n_frames: int, with_neighbours: bool = False, start: int = 0) -> Iterator[Frame]:
        """Yield `n_frames` consecutive frames, rendering each exactly once.

        Without neighbours: frames start .. start+n-1. With neighbours: frames start+1 .. start+n,
        each with `neighbours == [frame t-1, frame t+1]`, so every yielded frame has both. The
        neighbours are the adjacent frames themselves (shared arrays, no neighbours of their own).
        """
        if n_frames < 1:
            raise UserInputError(f"n_frames must be >= 1, got {n_frames}")
        _check_index(start)
        last = start + n_frames + (1 if with_neighbours else -1)
        _check_index(last)
        renderer = self._renderer_for(last)
        if not with_neighbours:
            for index in range(start, start + n_frames):
                yield self._render(index, renderer)
            return
        previous, current = self._render(start, renderer), self._render(start + 1, renderer)
        for index in range(start + 1, start + n_frames + 1):
            following = self._render(index + 1, renderer)
            yield replace(current, neighbours=[previous, following])
            previous, current = current, following

    def render_sequence(self, n_frames: int, with_neighbours: bool = False, start: int = 0) -> list[Frame]:
        """`list(self.frames(...))`: a whole sequence in memory."""
        return list(self.frames(n_frames, with_neighbours, start))

    def __repr__(self) -> str:
        return (f"SyntheticWorld({self.kind!r}, seed={self.seed}, {self.camera.height}x{self.camera.width}, "
                f"split={self.split!r})")
