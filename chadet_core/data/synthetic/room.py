"""The `room` world: one furnished room generated from a seed, lit by a ceiling lamp.

World metres, z up, the room spans [0, Lx] x [0, Ly] x [0, H]. Furniture stands against the
walls (at most about 0.9 m deep), so the middle of the room is free for the hand-held camera;
`Room.free_centre` +- `Room.free_half_extent` is where it may wander.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from chadet_core.data.synthetic.meshes import MeshBuilder
from chadet_core.data.synthetic.render import PointLight, Scene
from chadet_core.data.synthetic.texture import Material

_WALL_PAINTS = np.array([(0.70, 0.68, 0.62), (0.60, 0.65, 0.68), (0.72, 0.62, 0.50), (0.55, 0.62, 0.52),
                         (0.75, 0.74, 0.72), (0.62, 0.50, 0.48)], np.float32)
_WOODS = np.array([(0.45, 0.30, 0.17), (0.60, 0.45, 0.28), (0.30, 0.20, 0.12), (0.70, 0.62, 0.50)], np.float32)
_PLASTICS = np.array([(0.60, 0.08, 0.06), (0.06, 0.20, 0.55), (0.70, 0.65, 0.10), (0.10, 0.45, 0.15),
                      (0.80, 0.80, 0.78), (0.05, 0.05, 0.05), (0.70, 0.35, 0.05)], np.float32)
_FABRICS = np.array([(0.25, 0.28, 0.35), (0.45, 0.20, 0.15), (0.35, 0.38, 0.30), (0.55, 0.50, 0.42)], np.float32)
_CARDBOARD = (0.50, 0.36, 0.20)
_CORNER = 0.95  # deepest furniture (a sofa) plus a little


@dataclass(frozen=True)
class Room:
    scene: Scene
    size: np.ndarray  # (3,) Lx, Ly, H metres
    free_centre: np.ndarray  # (2,) x, y of the camera's free region
    free_half_extent: np.ndarray  # (2,)
    camera_height: float


def _pick(rng: np.random.Generator, palette: np.ndarray, jitter: float = 0.1) -> np.ndarray:
    return palette[rng.integers(len(palette))] * rng.uniform(1 - jitter, 1 + jitter)


# Furniture builders work in a wall frame: x along the wall from 0 to `width`, y away from the
# wall into the room, z up from the floor.

def _clutter(b: MeshBuilder, rng: np.random.Generator, x0: float, x1: float, y0: float, y1: float, z: float) -> None:
    """Small objects standing on a surface spanning [x0, x1] x [y0, y1] at height z."""
    x = x0 + rng.uniform(0.02, 0.1)
    while x < x1 - 0.08:
        kind = rng.random()
        if kind < 0.35:
            w, d, h = rng.uniform(0.1, 0.35), rng.uniform(0.1, min(0.35, y1 - y0)), rng.uniform(0.05, 0.3)
            y = rng.uniform(y0, max(y0, y1 - d))
            material = Material.CARDBOARD if rng.random() < 0.5 else Material.PLASTIC
            colour = _CARDBOARD if material == Material.CARDBOARD else _pick(rng, _PLASTICS)
            b.box((x, y, z), (min(x + w, x1), y + d, z + h), material, colour)
            x += w
        elif kind < 0.65:
            r, h = rng.uniform(0.03, 0.06), rng.uniform(0.08, 0.3)
            b.cylinder((x + r, rng.uniform(y0 + r, max(y0 + r, y1 - r)), z), r, h, Material.PLASTIC,
                       _pick(rng, _PLASTICS), segments=12)
            x += 2 * r
        elif kind < 0.85:
            w, d, h = rng.uniform(0.15, 0.3), rng.uniform(0.12, 0.25), rng.uniform(0.02, 0.12)
            y = rng.uniform(y0, max(y0, y1 - d))
            b.box((x, y, z), (min(x + w, x1), y + d, z + h), Material.BOOKS, (0.5, 0.5, 0.5),
                  params=(rng.uniform(0.02, 0.05), 0, 0, 0))  # a lying stack of books
            x += w
        x += rng.uniform(0.03, 0.25)


def _shelf(b: MeshBuilder, rng: np.random.Generator, width: float) -> None:
    depth, height = rng.uniform(0.28, 0.4), rng.uniform(1.6, 2.2)
    wood = _pick(rng, _WOODS)
    t = 0.02
    b.box((0, 0, 0), (t, depth, height), Material.WOOD, wood)
    b.box((width - t, 0, 0), (width, depth, height), Material.WOOD, wood)
    b.box((t, 0, 0), (width - t, t, height), Material.WOOD, wood * 0.8)
    levels = int(rng.integers(4, 6))
    for k in range(levels + 1):
        z = 0.05 + k * (height - 0.07) / levels
        b.box((t, t, z), (width - t, depth, z + t), Material.WOOD, wood)
        if k == levels:
            break
        x = t
        while x < width - t - 0.05:
            run = min(rng.uniform(0.15, 0.6), width - t - x)
            if rng.random() < 0.65:
                h = rng.uniform(0.17, min(0.32, (height - 0.07) / levels - 0.03))
                b.box((x, t + 0.01, z + t), (x + run, depth - rng.uniform(0.0, 0.06), z + t + h), Material.BOOKS,
                      (0.5, 0.5, 0.5), params=(rng.uniform(0.02, 0.05), 0, 0, 0))
            elif rng.random() < 0.6:
                _clutter(b, rng, x, x + run, t + 0.02, depth - 0.02, z + t)
            x += run


def _table(b: MeshBuilder, rng: np.random.Generator, width: float) -> None:
    depth, height = rng.uniform(0.6, 0.85), rng.uniform(0.70, 0.77)
    wood = _pick(rng, _WOODS)
    b.box((0, 0.02, height - 0.03), (width, depth, height), Material.WOOD, wood)
    for x in (0.03, width - 0.08):
        for y in (0.05, depth - 0.1):
            b.box((x, y, 0), (x + 0.05, y + 0.05, height - 0.03), Material.WOOD, wood * 0.8)
    if rng.random() < 0.5:  # a monitor
        mx = rng.uniform(0.1, max(0.1, width - 0.7))
        b.box((mx + 0.22, 0.12, height), (mx + 0.33, 0.2, height + 0.12), Material.PLASTIC, (0.05, 0.05, 0.05))
        b.box((mx, 0.1, height + 0.12), (mx + 0.55, 0.13, height + 0.45), Material.POSTER, (0.3, 0.3, 0.3))
    _clutter(b, rng, 0.05, width - 0.05, 0.25, depth - 0.05, height)
    if rng.random() < 0.6:  # a chair pulled up to it
        cx = rng.uniform(0.1, max(0.1, width - 0.55))
        fabric = _pick(rng, _FABRICS)
        y0 = depth + rng.uniform(-0.2, 0.1)
        b.box((cx, y0, 0.42), (cx + 0.45, y0 + 0.45, 0.47), Material.FABRIC, fabric)
        for lx in (cx, cx + 0.41):
            for ly in (y0, y0 + 0.41):
                b.box((lx, ly, 0), (lx + 0.04, ly + 0.04, 0.42), Material.METAL, (0.3, 0.3, 0.3))
        b.box((cx, y0 + 0.41, 0.47), (cx + 0.45, y0 + 0.45, 0.9), Material.FABRIC, fabric)


def _cabinet(b: MeshBuilder, rng: np.random.Generator, width: float) -> None:
    depth, height = rng.uniform(0.4, 0.55), rng.uniform(0.7, 1.1)
    wood = _pick(rng, _WOODS)
    b.box((0, 0, 0), (width, depth, height), Material.WOOD, wood)
    drawers = int(rng.integers(2, 5))
    for k in range(drawers):
        z = (k + 0.5) * height / drawers
        for hx in (0.25 * width, 0.75 * width):
            b.box((hx - 0.06, depth, z - 0.01), (hx + 0.06, depth + 0.025, z + 0.01), Material.METAL, (0.6, 0.6, 0.6))
    _clutter(b, rng, 0.05, width - 0.05, 0.05, depth - 0.05, height)


def _sofa(b: MeshBuilder, rng: np.random.Generator, width: float) -> None:
    fabric = _pick(rng, _FABRICS)
    depth = rng.uniform(0.8, 0.92)
    b.box((0, 0, 0.05), (width, depth, 0.42), Material.FABRIC, fabric)
    b.box((0, 0, 0.42), (width, 0.22, 0.85), Material.FABRIC, fabric * 0.9)
    for x in (0.0, width - 0.18):
        b.box((x, 0.22, 0.42), (x + 0.18, depth, 0.62), Material.FABRIC, fabric * 0.95)
    for k in range(int(rng.integers(0, 3))):  # cushions
        x = 0.25 + k * 0.5
        if x + 0.4 < width - 0.2:
            b.box((x, 0.22, 0.42), (x + 0.4, 0.35, 0.8), Material.FABRIC, _pick(rng, _FABRICS, 0.3))


def _boxes(b: MeshBuilder, rng: np.random.Generator, width: float) -> None:
    """A stack of cardboard boxes, each resting on the one below (smaller, slightly turned)."""
    w, d = rng.uniform(0.3, min(0.7, width)), rng.uniform(0.3, 0.6)
    cx, cy = rng.uniform(w / 2, width - w / 2), d / 2 + 0.05
    z = 0.0
    for _ in range(int(rng.integers(1, 4))):
        h = rng.uniform(0.25, 0.5)
        colour = np.multiply(_CARDBOARD, rng.uniform(0.8, 1.2))
        with b.placed(cx + rng.uniform(-0.04, 0.04), cy, z, rng.uniform(-0.2, 0.2)):
            b.box((-w / 2, -d / 2, 0), (w / 2, d / 2, h), Material.CARDBOARD, colour)
        z += h
        w, d = w * rng.uniform(0.6, 0.95), d * rng.uniform(0.6, 0.95)


def _plant(b: MeshBuilder, rng: np.random.Generator, width: float) -> None:
    r = rng.uniform(0.12, 0.2)
    pot = rng.uniform(0.25, 0.45)
    b.cylinder((width / 2, 0.3, 0), r, pot, Material.PLASTIC, _pick(rng, _PLASTICS), radius_top=r * 1.2)
    crown = rng.uniform(0.25, 0.4)
    b.blob((width / 2, 0.3, pot + crown * 0.9), (crown, crown, crown * 1.3), Material.FOLIAGE,
           (0.08, 0.2, 0.05), rng, jitter=0.3)


_FURNITURE = [(_shelf, (0.6, 1.6)), (_table, (0.9, 1.8)), (_cabinet, (0.6, 1.4)), (_sofa, (1.4, 2.2)),
              (_boxes, (0.6, 1.2)), (_plant, (0.5, 0.7))]


def _wall_frames(size: np.ndarray) -> list[tuple[float, float, float, float]]:
    """(x, y, yaw, length) of each wall frame: x along the wall, y into the room."""
    lx, ly = float(size[0]), float(size[1])
    return [(0.0, 0.0, 0.0, lx), (lx, 0.0, math.pi / 2, ly), (lx, ly, math.pi, lx), (0.0, ly, -math.pi / 2, ly)]


def _furnish_wall(b: MeshBuilder, rng: np.random.Generator, length: float, height: float,
                  door: tuple[float, float] | None, paint: np.ndarray) -> None:
    b.box((0, 0, 0), (length, 0.015, 0.08), Material.WOOD, (0.7, 0.7, 0.68))  # skirting board
    if door is not None:
        d0, d1 = door
        b.box((d0 - 0.06, 0, 0), (d1 + 0.06, 0.02, 2.12), Material.WOOD, (0.75, 0.75, 0.72))
        b.box((d0, 0.02, 0), (d1, 0.045, 2.05), Material.WOOD, _pick(rng, _WOODS))
        b.box((d1 - 0.15, 0.045, 1.0), (d1 - 0.05, 0.07, 1.03), Material.METAL, (0.6, 0.6, 0.55))
    # Corners stay free: the neighbouring wall's furniture reaches this far into the room.
    x = _CORNER + rng.uniform(0.0, 0.3)
    while x < length - _CORNER - 0.5:
        if door is not None and x + 0.5 > door[0] - 0.1 and x < door[1] + 0.1:
            x = door[1] + 0.15
            continue
        build, (w_lo, w_hi) = _FURNITURE[int(rng.integers(len(_FURNITURE)))]
        width = rng.uniform(w_lo, w_hi)
        limit = length - _CORNER if door is None or x > door[1] else door[0] - 0.1
        width = min(width, limit - x)
        if width >= w_lo * 0.8:
            with b.placed(x, 0.02, 0.0):
                build(b, rng, width)
            x += width
        x += rng.uniform(0.05, 0.6)
    hung: list[tuple[float, float]] = [] if door is None else [(door[0] - 0.1, door[1] + 0.1)]
    for _ in range(int(rng.integers(1, 4))):  # posters and pictures above the furniture
        w, h = rng.uniform(0.3, 1.0), rng.uniform(0.3, 0.9)
        px = rng.uniform(0.1, max(0.1, length - w - 0.1))
        if any(px < b1 + 0.1 and px + w > b0 - 0.1 for b0, b1 in hung):
            continue
        hung.append((px, px + w))
        z = rng.uniform(1.35, max(1.35, height - h - 0.15))
        b.box((px - 0.03, 0, z - 0.03), (px + w + 0.03, 0.02, z + h + 0.03), Material.WOOD, paint * 0.4)
        b.box((px, 0.02, z), (px + w, 0.025, z + h), Material.POSTER, (0.5, 0.5, 0.5))


def build_room(seed: int) -> Room:
    rng = np.random.default_rng([seed, 2, 1])
    size = np.array([rng.uniform(5.0, 8.0), rng.uniform(4.5, 7.0), rng.uniform(2.5, 3.0)])
    lx, ly, height = size
    b = MeshBuilder()
    paint = _pick(rng, _WALL_PAINTS, 0.05)
    if rng.random() < 0.6:
        b.quad([(0, 0, 0), (lx, 0, 0), (lx, ly, 0), (0, ly, 0)], Material.WOOD_FLOOR, _pick(rng, _WOODS),
               params=(rng.uniform(0.12, 0.22), rng.uniform(0.9, 1.8), 0, 0))
    else:
        b.quad([(0, 0, 0), (lx, 0, 0), (lx, ly, 0), (0, ly, 0)], Material.PAVING, (0.5, 0.48, 0.45),
               params=(rng.choice([0.3, 0.45, 0.6]), 0, 0, 0))
    b.quad([(0, 0, height), (0, ly, height), (lx, ly, height), (lx, 0, height)], Material.PLASTER, (0.78, 0.78, 0.76))
    b.quad([(0, 0, 0), (0, 0, height), (lx, 0, height), (lx, 0, 0)], Material.PLASTER, paint)
    b.quad([(lx, 0, 0), (lx, 0, height), (lx, ly, height), (lx, ly, 0)], Material.PLASTER, paint)
    b.quad([(lx, ly, 0), (lx, ly, height), (0, ly, height), (0, ly, 0)], Material.PLASTER, paint)
    b.quad([(0, ly, 0), (0, ly, height), (0, 0, height), (0, 0, 0)], Material.PLASTER, paint)

    door_wall = int(rng.integers(4))
    for k, (x, y, yaw, length) in enumerate(_wall_frames(size)):
        door = None
        if k == door_wall:
            d0 = rng.uniform(0.3, length - 1.3)
            door = (d0, d0 + 0.9)
        with b.placed(x, y, 0.0, yaw):
            _furnish_wall(b, rng, length, height, door, paint)

    cx, cy = lx / 2, ly / 2
    rw, rd = rng.uniform(1.2, 2.2), rng.uniform(1.0, 1.6)
    b.box((cx - rw, cy - rd, 0), (cx + rw, cy + rd, 0.012), Material.RUG, _pick(rng, _FABRICS, 0.3),
          params=(rng.uniform(0.1, 0.3), rng.uniform(0.3, 0.6), 0, 0))
    if rng.random() < 0.5:
        wood = _pick(rng, _WOODS)
        tx, ty = cx + rng.uniform(-0.5, 0.5), cy + rng.uniform(-0.4, 0.4)
        b.box((tx - 0.5, ty - 0.3, 0.40), (tx + 0.5, ty + 0.3, 0.44), Material.WOOD, wood)
        for sx in (-0.45, 0.41):
            for sy in (-0.25, 0.21):
                b.box((tx + sx, ty + sy, 0), (tx + sx + 0.04, ty + sy + 0.04, 0.40), Material.WOOD, wood)
        _clutter(b, rng, tx - 0.45, tx + 0.45, ty - 0.25, ty + 0.25, 0.44)
    b.box((cx - 0.2, cy - 0.2, height - 0.25), (cx + 0.2, cy + 0.2, height), Material.PLASTER, (0.9, 0.9, 0.85))

    light = PointLight(position=np.array([cx, cy, height - 0.27]), power=float(rng.uniform(5.0, 8.0)),
                       ambient=float(rng.uniform(0.3, 0.45)))
    margin = 1.25  # the deepest furniture (0.95 m) plus a little: close-ups like VOID
    return Room(
        scene=Scene(mesh=b.build(), light=light, sky=None),
        size=size,
        free_centre=np.array([cx, cy]),
        free_half_extent=np.array([max(cx - margin, 0.3), max(cy - margin, 0.3)]),
        camera_height=float(rng.uniform(1.35, 1.6)),
    )
