"""Triangle-mesh primitives for the synthetic worlds; every triangle carries a material.

World frame: metres, z up. Triangles wind counter-clockwise seen from outside, although the
renderer shades whichever side faces the ray, so a flipped face still renders correctly.
"""
from __future__ import annotations

import math
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Iterator, Sequence

import numpy as np

from chadet_core.data.synthetic.texture import Material
from chadet_core.errors import UserInputError

ArrayLike = np.ndarray | Sequence[float]

# Box corner i has x = bit 0, y = bit 1, z = bit 2 of i; faces as outward CCW quads.
_BOX_QUADS = {
    "bottom": (0, 2, 3, 1),
    "top": (4, 5, 7, 6),
    "front": (0, 1, 5, 4),  # -y
    "back": (2, 6, 7, 3),  # +y
    "left": (0, 4, 6, 2),  # -x
    "right": (1, 3, 7, 5),  # +x
}


@dataclass(frozen=True)
class Mesh:
    """A triangle soup ready for ray casting.

    Attributes:
        vertices: (N, 3) float32 world metres.
        triangles: (M, 3) uint32 vertex indices.
        material: (M,) uint8 `Material` per triangle.
        albedo: (M, 3) float32 linear RGB in [0, 1] per triangle (the texture modulates it).
        params: (M, 4) float32 material pattern parameters (see `texture.surface_albedo`).
    """

    vertices: np.ndarray
    triangles: np.ndarray
    material: np.ndarray
    albedo: np.ndarray
    params: np.ndarray

    @property
    def n_triangles(self) -> int:
        return int(self.triangles.shape[0])


def yaw_pose(x: float, y: float, z: float = 0.0, yaw: float = 0.0) -> np.ndarray:
    """(4, 4) rigid transform: rotate by `yaw` (radians, about z) then translate."""
    c, s = math.cos(yaw), math.sin(yaw)
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    T[:3, 3] = (x, y, z)
    return T


def _rotation_from_z(axis: np.ndarray) -> np.ndarray:
    """(3, 3) rotation taking +z onto the unit vector `axis` (Rodrigues)."""
    axis = axis / np.linalg.norm(axis)
    z = np.array([0.0, 0.0, 1.0])
    v = np.cross(z, axis)
    c = float(z @ axis)
    if np.linalg.norm(v) < 1e-9:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + vx + vx @ vx / (1.0 + c)


def _icosphere() -> tuple[np.ndarray, np.ndarray]:
    """Unit icosphere subdivided once: (42, 3) vertices, (80, 3) outward CCW triangles."""
    t = (1.0 + math.sqrt(5.0)) / 2.0
    verts = [(-1, t, 0), (1, t, 0), (-1, -t, 0), (1, -t, 0), (0, -1, t), (0, 1, t),
             (0, -1, -t), (0, 1, -t), (t, 0, -1), (t, 0, 1), (-t, 0, -1), (-t, 0, 1)]
    faces = [(0, 11, 5), (0, 5, 1), (0, 1, 7), (0, 7, 10), (0, 10, 11), (1, 5, 9), (5, 11, 4),
             (11, 10, 2), (10, 7, 6), (7, 1, 8), (3, 9, 4), (3, 4, 2), (3, 2, 6), (3, 6, 8),
             (3, 8, 9), (4, 9, 5), (2, 4, 11), (6, 2, 10), (8, 6, 7), (9, 8, 1)]
    points = [np.array(v, dtype=np.float64) / np.linalg.norm(v) for v in verts]
    midpoint: dict[tuple[int, int], int] = {}

    def mid(a: int, b: int) -> int:
        key = (min(a, b), max(a, b))
        if key not in midpoint:
            m = points[a] + points[b]
            points.append(m / np.linalg.norm(m))
            midpoint[key] = len(points) - 1
        return midpoint[key]

    fine = []
    for a, b, c in faces:
        ab, bc, ca = mid(a, b), mid(b, c), mid(c, a)
        fine += [(a, ab, ca), (b, bc, ab), (c, ca, bc), (ab, bc, ca)]
    return np.array(points), np.array(fine, dtype=np.int64)


_ICOSPHERE = _icosphere()


class MeshBuilder:
    """Accumulates primitives into one `Mesh`.

    `placed(...)` sets a local frame (nestable) so composite objects (a car, a table) are built
    in their own coordinates and then posed in the world.
    """

    def __init__(self) -> None:
        self._vertices: list[np.ndarray] = []
        self._triangles: list[np.ndarray] = []
        self._material: list[np.ndarray] = []
        self._albedo: list[np.ndarray] = []
        self._params: list[np.ndarray] = []
        self._n_vertices = 0
        self._transform = np.eye(4)

    @contextmanager
    def placed(self, x: float, y: float, z: float = 0.0, yaw: float = 0.0) -> Iterator[None]:
        """Within the block, coordinates are relative to a frame at (x, y, z) rotated by yaw."""
        previous = self._transform
        self._transform = previous @ yaw_pose(x, y, z, yaw)
        try:
            yield
        finally:
            self._transform = previous

    def add(
        self,
        vertices: np.ndarray,
        triangles: np.ndarray,
        material: Material | np.ndarray,
        albedo: ArrayLike,
        params: ArrayLike = (0.0, 0.0, 0.0, 0.0),
    ) -> None:
        """Add local-frame `vertices` (V, 3) and `triangles` (T, 3); material scalar or (T,)."""
        vertices = np.asarray(vertices, dtype=np.float64)
        triangles = np.asarray(triangles, dtype=np.int64)
        n = triangles.shape[0]
        R, t = self._transform[:3, :3], self._transform[:3, 3]
        self._vertices.append(vertices @ R.T + t)
        self._triangles.append(triangles + self._n_vertices)
        self._material.append(np.broadcast_to(np.asarray(material, dtype=np.uint8), (n,)))
        self._albedo.append(np.broadcast_to(np.asarray(albedo, dtype=np.float32), (n, 3)))
        self._params.append(np.broadcast_to(np.asarray(params, dtype=np.float32), (n, 4)))
        self._n_vertices += vertices.shape[0]

    def hexahedron(
        self,
        corners: np.ndarray,
        material: Material,
        albedo: ArrayLike,
        *,
        top: Material | None = None,
        params: ArrayLike = (0.0, 0.0, 0.0, 0.0),
        faces: Sequence[str] = tuple(_BOX_QUADS),
    ) -> None:
        """A six-sided solid from (8, 3) corners ordered like a box (corner i: x bit 0, y bit 1,
        z bit 2). `top` gives the +z face its own material; `faces` drops hidden faces."""
        tris, mats = [], []
        for name in faces:
            a, b, c, d = _BOX_QUADS[name]
            tris += [(a, b, c), (a, c, d)]
            face_material = top if (name == "top" and top is not None) else material
            mats += [face_material, face_material]
        self.add(corners, np.array(tris), np.array(mats, dtype=np.uint8), albedo, params)

    def box(
        self,
        lo: ArrayLike,
        hi: ArrayLike,
        material: Material,
        albedo: ArrayLike,
        *,
        top: Material | None = None,
        params: ArrayLike = (0.0, 0.0, 0.0, 0.0),
        faces: Sequence[str] = tuple(_BOX_QUADS),
    ) -> None:
        """Axis-aligned (in the current frame) box between corners `lo` and `hi` (metres)."""
        lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
        bits = np.array([[(i >> k) & 1 for k in range(3)] for i in range(8)], dtype=np.float64)
        self.hexahedron(lo + bits * (hi - lo), material, albedo, top=top, params=params, faces=faces)

    def quad(self, corners: ArrayLike, material: Material, albedo: ArrayLike,
             params: ArrayLike = (0.0, 0.0, 0.0, 0.0)) -> None:
        """A planar quad from (4, 3) corners in order."""
        self.add(np.asarray(corners), np.array([(0, 1, 2), (0, 2, 3)]), material, albedo, params)

    def cylinder(
        self,
        base: ArrayLike,
        radius: float,
        height: float,
        material: Material,
        albedo: ArrayLike,
        *,
        axis: ArrayLike = (0.0, 0.0, 1.0),
        radius_top: float | None = None,
        segments: int = 12,
    ) -> None:
        """Capped cylinder (or cone / frustum via `radius_top`) from `base` along `axis`."""
        r_top = radius if radius_top is None else radius_top
        angles = np.arange(segments) * (2.0 * math.pi / segments)
        ring = np.stack([np.cos(angles), np.sin(angles), np.zeros(segments)], axis=1)
        vertices = np.concatenate([
            ring * radius,
            ring * r_top + (0.0, 0.0, height),
            [(0.0, 0.0, 0.0), (0.0, 0.0, height)],
        ])
        k = np.arange(segments)
        k1 = (k + 1) % segments
        bottom_c, top_c = 2 * segments, 2 * segments + 1
        tris = np.concatenate([
            np.stack([k, k1, k1 + segments], 1),
            np.stack([k, k1 + segments, k + segments], 1),
            np.stack([np.full(segments, top_c), k + segments, k1 + segments], 1),
            np.stack([np.full(segments, bottom_c), k1, k], 1),
        ])
        R = _rotation_from_z(np.asarray(axis, dtype=np.float64))
        self.add(vertices @ R.T + np.asarray(base, dtype=np.float64), tris, material, albedo)

    def blob(
        self,
        centre: ArrayLike,
        radii: ArrayLike,
        material: Material,
        albedo: ArrayLike,
        rng: np.random.Generator,
        *,
        jitter: float = 0.15,
    ) -> None:
        """A lumpy ellipsoid (tree crown, bush): an icosphere with radii (3,) and radial jitter."""
        points, tris = _ICOSPHERE
        bump = 1.0 + rng.uniform(-jitter, jitter, size=(points.shape[0], 1))
        vertices = points * bump * np.asarray(radii, dtype=np.float64) + np.asarray(centre, dtype=np.float64)
        self.add(vertices, tris, material, albedo)

    def build(self) -> Mesh:
        if not self._triangles:
            raise UserInputError("empty mesh: nothing was added")
        return Mesh(
            vertices=np.ascontiguousarray(np.concatenate(self._vertices), dtype=np.float32),
            triangles=np.ascontiguousarray(np.concatenate(self._triangles), dtype=np.uint32),
            material=np.concatenate(self._material),
            albedo=np.ascontiguousarray(np.concatenate(self._albedo), dtype=np.float32),
            params=np.ascontiguousarray(np.concatenate(self._params), dtype=np.float32),
        )


# Composite objects. Each is built in its own frame (origin on the ground, x forward) and posed
# by the caller with `builder.placed(...)`.

def add_car(b: MeshBuilder, paint: ArrayLike, rng: np.random.Generator) -> None:
    """A hatchback/sedan-like car, about 4.3 m x 1.8 m x 1.5 m, centred on the origin, facing +x."""
    length = rng.uniform(3.9, 4.8)
    width = rng.uniform(1.70, 1.90)
    hood = rng.uniform(0.85, 1.0)
    roof = hood + rng.uniform(0.45, 0.58)
    half_l, half_w = length / 2, width / 2
    b.box((-half_l, -half_w, 0.30), (half_l, half_w, hood), Material.CAR_PAINT, paint)
    rear, front = -half_l * rng.uniform(0.55, 0.85), half_l * rng.uniform(0.25, 0.45)
    inset = 0.12
    corners = np.array([
        (rear, -half_w + 0.05, hood), (front, -half_w + 0.05, hood),
        (rear, half_w - 0.05, hood), (front, half_w - 0.05, hood),
        (rear + 0.25, -half_w + inset, roof), (front - 0.45, -half_w + inset, roof),
        (rear + 0.25, half_w - inset, roof), (front - 0.45, half_w - inset, roof),
    ])
    b.hexahedron(corners, Material.GLASS, (0.06, 0.07, 0.08), top=Material.CAR_PAINT,
                 faces=("top", "front", "back", "left", "right"))
    wheel_r = 0.32
    for x in (-half_l + 0.78, half_l - 0.75):
        for side in (-1.0, 1.0):
            # Tyres stand 1 cm proud of the body: coplanar overlapping faces would let the ray
            # caster pick either surface, differently as the scene's BVH changes.
            base = (x, side * (half_w - 0.23), wheel_r)
            b.cylinder(base, wheel_r, 0.24, Material.RUBBER, (0.03, 0.03, 0.03),
                       axis=(0.0, side, 0.0), segments=14)


def add_tree(b: MeshBuilder, rng: np.random.Generator) -> None:
    """A deciduous tree (trunk + lumpy crowns) or a conifer (trunk + stacked cones)."""
    bark = np.array((0.20, 0.14, 0.09)) * rng.uniform(0.8, 1.2)
    leaf = np.array((0.10, 0.22, 0.06)) * rng.uniform(0.7, 1.3, size=3)
    if rng.random() < 0.75:
        trunk_h = rng.uniform(1.8, 3.2)
        b.cylinder((0, 0, 0), rng.uniform(0.12, 0.25), trunk_h + 0.8, Material.BARK, bark,
                   radius_top=0.08, segments=10)
        r = rng.uniform(1.3, 2.4)
        b.blob((0, 0, trunk_h + 0.8 * r), (r, r, 0.9 * r), Material.FOLIAGE, leaf, rng)
        for _ in range(int(rng.integers(1, 3))):
            offset = rng.uniform(-0.6, 0.6, size=3) * r
            rr = r * rng.uniform(0.55, 0.8)
            b.blob((offset[0], offset[1], trunk_h + r * 1.1 + offset[2] * 0.4), (rr, rr, rr),
                   Material.FOLIAGE, leaf * rng.uniform(0.85, 1.15), rng)
    else:
        height = rng.uniform(5.0, 9.0)
        b.cylinder((0, 0, 0), 0.15, 1.5, Material.BARK, bark, segments=8)
        r = rng.uniform(1.4, 2.2)
        for level in range(3):
            z = 1.0 + level * height * 0.22
            b.cylinder((0, 0, z), r * (1 - 0.25 * level), height * 0.45, Material.FOLIAGE, leaf,
                       radius_top=0.0, segments=10)


def add_street_light(b: MeshBuilder, rng: np.random.Generator) -> None:
    """A lamp post; its arm reaches over the road along +y."""
    height = rng.uniform(6.0, 8.0)
    grey = np.full(3, rng.uniform(0.25, 0.45))
    b.cylinder((0, 0, 0), 0.10, height, Material.METAL, grey, radius_top=0.07, segments=10)
    reach = rng.uniform(1.2, 2.2)
    b.box((-0.05, 0.0, height - 0.12), (0.05, reach, height - 0.02), Material.METAL, grey)
    b.box((-0.15, reach - 0.2, height - 0.25), (0.15, reach + 0.35, height - 0.05),
          Material.METAL, (0.7, 0.7, 0.65))


def add_sign_post(b: MeshBuilder, rng: np.random.Generator) -> None:
    """A traffic sign on a thin post; the plate faces -x (oncoming traffic along +x)."""
    height = rng.uniform(2.2, 2.8)
    b.cylinder((0, 0, 0), 0.035, height, Material.METAL, (0.5, 0.5, 0.5), segments=8)
    colour = [(0.6, 0.04, 0.03), (0.03, 0.12, 0.5), (0.7, 0.55, 0.05), (0.8, 0.8, 0.8)][int(rng.integers(4))]
    size = rng.uniform(0.25, 0.35)
    if rng.random() < 0.5:
        b.cylinder((-0.05, 0, height), size, 0.02, Material.SIGN, colour, axis=(-1.0, 0.0, 0.0), segments=16)
    else:
        b.box((-0.07, -size, height - size), (-0.05, size, height + size), Material.SIGN, colour)
