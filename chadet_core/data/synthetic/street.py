"""The `street` world: a straight urban street along +x, generated block by block from a seed.

Layout (world metres, z up, road centred on y = 0, traffic drives on the right):
two driving lanes of `lane_width` either side of a dashed centre line, a parking lane beyond
each solid edge line, kerbs, paved sidewalks with lamp posts, signs and trees, then buildings
(with windows) at a small setback and a second row behind. Each 40 m block draws from its own
random stream, so extending the street never changes what was already built; fog hides
anything more than `FOG_END` metres away, so frames never depend on how far the street goes.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from chadet_core.data.synthetic.meshes import (MeshBuilder, add_car, add_sign_post,
                                               add_street_light, add_tree)
from chadet_core.data.synthetic.render import Scene, Sky, Sun
from chadet_core.data.synthetic.texture import Material

BLOCK_LENGTH = 40.0
FOG_END = 300.0
# Street built past the last camera: beyond fog, plus the reach of sun shadows.
LOOKAHEAD = FOG_END + 100.0
_FIRST_BLOCK = -3  # a little street behind the first camera (the LiDAR sees backwards-ish)

_FACADES = np.array([(0.55, 0.50, 0.42), (0.62, 0.60, 0.56), (0.35, 0.33, 0.32), (0.45, 0.22, 0.15),
                     (0.55, 0.42, 0.25), (0.30, 0.35, 0.40), (0.50, 0.47, 0.45)], np.float32)
_PAINTS = np.array([(0.55, 0.55, 0.57), (0.03, 0.03, 0.035), (0.75, 0.75, 0.75), (0.50, 0.05, 0.04),
                    (0.04, 0.10, 0.35), (0.20, 0.22, 0.25), (0.22, 0.28, 0.10), (0.60, 0.45, 0.10)], np.float32)


@dataclass(frozen=True)
class StreetPlan:
    """Street-wide parameters drawn from the seed (metres unless noted)."""

    seed: int
    lane_width: float
    parking_width: float
    kerb_height: float
    sidewalk_width: float
    dash_length: float
    dash_period: float
    tile: float
    sun: np.ndarray  # (3,) unit vector towards the sun

    @property
    def road_half_width(self) -> float:
        return self.lane_width + self.parking_width

    @property
    def ego_lane_y(self) -> float:
        """Centre of the right-hand driving lane."""
        return -0.5 * self.lane_width


def street_plan(seed: int) -> StreetPlan:
    rng = np.random.default_rng([seed, 1, 0])
    azimuth = rng.uniform(0.0, 2 * math.pi)
    elevation = math.radians(rng.uniform(25.0, 60.0))
    sun = np.array([math.cos(elevation) * math.cos(azimuth), math.cos(elevation) * math.sin(azimuth),
                    math.sin(elevation)])
    return StreetPlan(
        seed=seed,
        lane_width=float(rng.uniform(3.0, 3.6)),
        parking_width=float(rng.uniform(2.1, 2.6)),
        kerb_height=float(rng.uniform(0.10, 0.16)),
        sidewalk_width=float(rng.uniform(2.5, 4.5)),
        dash_length=float(rng.choice([3.0, 4.0, 6.0])),
        dash_period=float(rng.choice([9.0, 12.0])),
        tile=float(rng.choice([0.3, 0.4, 0.5])),
        sun=sun,
    )


def _buildings(b: MeshBuilder, rng: np.random.Generator, x0: float, x1: float, side: float, front: float) -> None:
    """Front row from x0 to x1 on one side, facades at |y| >= front; a sparser row behind."""
    x = x0
    while x < x1 - 1.0:
        if rng.random() < 0.2:
            x += rng.uniform(2.0, 6.0)  # alley: the background row shows through
            continue
        width = min(rng.uniform(6.0, 20.0), x1 - x)
        setback = rng.uniform(0.0, 2.5)
        near = front + setback
        if rng.random() < 0.1:
            far = near + rng.uniform(0.6, 1.2)
            lo, hi = sorted((side * near, side * far))
            b.box((x, lo, -0.02), (x + width, hi, rng.uniform(0.8, 1.6)), Material.FOLIAGE,
                  (0.08, 0.18, 0.05))  # hedge
        else:
            far = near + rng.uniform(8.0, 15.0)
            height = rng.uniform(6.0, 22.0)
            colour = _FACADES[rng.integers(len(_FACADES))] * rng.uniform(0.85, 1.15)
            pitch = rng.uniform(2.2, 3.2)
            windows = (pitch, rng.uniform(2.8, 3.4), rng.uniform(0.35, 0.6), x + 0.5 * (width % pitch))
            lo, hi = sorted((side * near, side * far))
            b.box((x, lo, -0.02), (x + width, hi, height), Material.FACADE, colour, top=Material.ROOF,
                  params=windows)
        if setback > 0.3:
            lo, hi = sorted((side * front, side * near))
            b.quad([(x, lo, 0.01), (x + width, lo, 0.01), (x + width, hi, 0.01), (x, hi, 0.01)],
                   Material.GRASS, (0.10, 0.20, 0.06))
        x += width
    for _ in range(int(rng.integers(0, 3))):
        bx = rng.uniform(x0, x1)
        width = rng.uniform(10.0, 30.0)
        near = front + rng.uniform(20.0, 40.0)
        lo, hi = sorted((side * near, side * (near + rng.uniform(10.0, 20.0))))
        colour = _FACADES[rng.integers(len(_FACADES))] * rng.uniform(0.8, 1.1)
        pitch = rng.uniform(2.2, 3.2)
        b.box((bx, lo, -0.02), (bx + width, hi, rng.uniform(12.0, 35.0)), Material.FACADE, colour,
              top=Material.ROOF, params=(pitch, rng.uniform(2.8, 3.4), rng.uniform(0.35, 0.6), bx))


def _parked_cars(b: MeshBuilder, rng: np.random.Generator, plan: StreetPlan, x0: float, x1: float,
                 side: float) -> None:
    y = side * (plan.lane_width + 0.5 * plan.parking_width + 0.1)
    yaw = 0.0 if side < 0 else math.pi  # parked in the direction of their lane's traffic
    x = x0 + rng.uniform(0.0, 4.0)
    while x + 5.0 < x1:
        if rng.random() < 0.65:
            with b.placed(x + 2.5, y + rng.uniform(-0.15, 0.15), 0.0, yaw + rng.uniform(-0.04, 0.04)):
                add_car(b, _PAINTS[rng.integers(len(_PAINTS))] * rng.uniform(0.85, 1.1), rng)
        x += 5.0 + rng.uniform(0.5, 3.0)


def _street_furniture(b: MeshBuilder, rng: np.random.Generator, plan: StreetPlan, x0: float, x1: float,
                      side: float) -> None:
    kerb_out = plan.road_half_width + 0.15
    z = plan.kerb_height
    occupied: list[float] = []
    for _ in range(int(rng.integers(1, 3))):
        x = rng.uniform(x0 + 1.0, x1 - 1.0)
        occupied.append(x)
        with b.placed(x, side * (kerb_out + 0.45), z, 0.0 if side < 0 else math.pi):
            add_street_light(b, rng)
    if rng.random() < 0.6:
        x = rng.uniform(x0 + 1.0, x1 - 1.0)
        if all(abs(x - o) > 1.5 for o in occupied):
            occupied.append(x)
            with b.placed(x, side * (kerb_out + 0.35), z, 0.0 if side < 0 else math.pi):
                add_sign_post(b, rng)
    for _ in range(int(rng.integers(0, 5))):
        x = rng.uniform(x0 + 1.5, x1 - 1.5)
        if all(abs(x - o) > 3.0 for o in occupied):
            occupied.append(x)
            with b.placed(x, side * (kerb_out + plan.sidewalk_width * rng.uniform(0.5, 0.75)), z):
                add_tree(b, rng)


def _block(b: MeshBuilder, plan: StreetPlan, index: int) -> None:
    rng = np.random.default_rng([plan.seed, 1, 1, index - _FIRST_BLOCK])  # entropy must be >= 0
    x0 = index * BLOCK_LENGTH
    x1 = x0 + BLOCK_LENGTH
    hw = plan.road_half_width
    markings = (plan.lane_width, plan.dash_length, plan.dash_period, 0.07)
    _ground(b, x0, x1)
    b.quad([(x0, -hw, 0.0), (x1, -hw, 0.0), (x1, hw, 0.0), (x0, hw, 0.0)], Material.ASPHALT,
           np.full(3, rng.uniform(0.09, 0.14), np.float32), markings)
    for side in (-1.0, 1.0):
        kerb_lo, kerb_hi = sorted((side * hw, side * (hw + 0.15)))
        b.box((x0, kerb_lo, -0.02), (x1, kerb_hi, plan.kerb_height), Material.CONCRETE, (0.40, 0.40, 0.38))
        walk_lo, walk_hi = sorted((side * (hw + 0.15), side * (hw + 0.15 + plan.sidewalk_width)))
        b.box((x0, walk_lo, -0.02), (x1, walk_hi, plan.kerb_height), Material.PAVING, (0.38, 0.36, 0.33),
              params=(plan.tile, 0.0, 0.0, 0.0), faces=("top",))
        _parked_cars(b, rng, plan, x0, x1, side)
        _street_furniture(b, rng, plan, x0, x1, side)
        _buildings(b, rng, x0, x1, side, hw + 0.15 + plan.sidewalk_width)
    if rng.random() < 0.15:  # a car stopped in the oncoming lane
        with b.placed(rng.uniform(x0 + 3, x1 - 3), 0.5 * plan.lane_width, 0.0, math.pi):
            add_car(b, _PAINTS[rng.integers(len(_PAINTS))], rng)


def _ground(b: MeshBuilder, x0: float, x1: float) -> None:
    # Just under the road so the two never fight for the same depth; one strip per block (not
    # one quad sized to the street) so a longer street leaves the existing triangles bit-identical.
    b.quad([(x0, -2000.0, -0.02), (x1, -2000.0, -0.02), (x1, 2000.0, -0.02), (x0, 2000.0, -0.02)],
           Material.GRASS, (0.10, 0.17, 0.06))


def build_street(plan: StreetPlan, x_end: float) -> Scene:
    """The street from a little behind x = 0 to at least `x_end` metres, as a renderable scene."""
    b = MeshBuilder()
    start = _FIRST_BLOCK * BLOCK_LENGTH
    _ground(b, start - 2000.0, start)
    for index in range(_FIRST_BLOCK, math.ceil(x_end / BLOCK_LENGTH) + 1):
        _block(b, plan, index)
    return Scene(
        mesh=b.build(),
        light=Sun(direction=plan.sun, intensity=1.6, ambient=0.45),
        sky=Sky(horizon=(0.72, 0.78, 0.86), zenith=(0.22, 0.36, 0.70), fog_start=150.0, fog_end=FOG_END),
    )
