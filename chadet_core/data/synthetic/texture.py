"""Procedural surface appearance, fixed in world coordinates.

Every texture is a function of the 3D hit point (and the surface orientation), never of the
pixel, so a surface point has the same albedo in every frame: with Lambertian shading this is
what makes consecutive frames photometrically consistent. Patterns are filtered by the pixel
footprint (mip-mapped noise, box-filtered stripes) so distant surfaces average instead of
aliasing, which would also flicker from frame to frame.
"""
from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum
from functools import lru_cache
from typing import Callable

import cv2
import numpy as np


class Material(IntEnum):
    """Surface kinds; `params` per triangle feed the patterned ones (documented per pattern)."""

    ASPHALT = 0  # params: lane width, dash length, dash period, line half-width (m)
    CONCRETE = 1
    PAVING = 2  # params: tile size (m)
    FACADE = 3  # params: window pitch, storey height, window width / pitch, facade u offset (m)
    ROOF = 4
    GRASS = 5
    CAR_PAINT = 6
    GLASS = 7
    RUBBER = 8
    METAL = 9
    SIGN = 10
    BARK = 11
    FOLIAGE = 12
    PLASTER = 13
    WOOD_FLOOR = 14  # params: plank width, plank length (m)
    WOOD = 15
    CARDBOARD = 16
    FABRIC = 17
    POSTER = 18
    BOOKS = 19  # params: mean spine width (m)
    PLASTIC = 20
    RUG = 21  # params: checker size (m), second colour scale


# Per material: size of one level-0 noise texel in metres, and how strongly noise modulates albedo.
_TEXEL_M = np.zeros(len(Material), dtype=np.float32)
_CONTRAST = np.zeros(len(Material), dtype=np.float32)
for _m, _texel, _contrast in [
    (Material.ASPHALT, 0.02, 0.45), (Material.CONCRETE, 0.03, 0.30), (Material.PAVING, 0.02, 0.30),
    (Material.FACADE, 0.04, 0.25), (Material.ROOF, 0.05, 0.30), (Material.GRASS, 0.02, 0.70),
    (Material.CAR_PAINT, 0.10, 0.08), (Material.GLASS, 0.10, 0.30), (Material.RUBBER, 0.02, 0.20),
    (Material.METAL, 0.03, 0.20), (Material.SIGN, 0.05, 0.10), (Material.BARK, 0.01, 0.70),
    (Material.FOLIAGE, 0.015, 0.90), (Material.PLASTER, 0.02, 0.22), (Material.WOOD_FLOOR, 0.004, 0.25),
    (Material.WOOD, 0.004, 0.25), (Material.CARDBOARD, 0.006, 0.40), (Material.FABRIC, 0.003, 0.60),
    (Material.POSTER, 0.004, 0.0), (Material.BOOKS, 0.004, 0.25), (Material.PLASTIC, 0.02, 0.15),
    (Material.RUG, 0.003, 0.50),
]:
    _TEXEL_M[_m], _CONTRAST[_m] = _texel, _contrast


# ---------------------------------------------------------------------------------------------
# Mip-mapped tileable noise, sampled with cv2.remap (bilinear) in one padded atlas.

_TILE = 256
_LEVELS = 9  # 256, 128, ..., 1
_REMAP_COLS = 1024  # cv2.remap wants maps under 32767 a side: reshape long vectors to rows of this


@dataclass(frozen=True)
class _Atlas:
    image: np.ndarray  # (H, W) float32, all mip levels each padded with 2 wrapped texels
    origin_x: np.ndarray  # (L,) float32 atlas column of texel (0, 0) per level
    origin_y: np.ndarray  # (L,)


def _fbm_tile(size: int, seed: int) -> np.ndarray:
    """(size, size) float32 periodic fractal value noise, mean 0.5, std about 0.18, in [0, 1]."""
    rng = np.random.default_rng(seed)
    coords = np.arange(size, dtype=np.float64)
    total = np.zeros((size, size))
    for period in (2, 4, 8, 16, 32, 64):
        n = size // period
        lattice = rng.standard_normal((n, n))
        x = coords / period
        i0 = np.floor(x).astype(np.int64)
        f = x - i0
        s = f * f * (3.0 - 2.0 * f)  # smoothstep: no creases at lattice lines
        i0, i1 = i0 % n, (i0 + 1) % n
        rows = lattice[i0] * (1 - s)[:, None] + lattice[i1] * s[:, None]
        layer = rows[:, i0] * (1 - s)[None, :] + rows[:, i1] * s[None, :]
        total += layer * period ** 0.9
    total = (total - total.mean()) / total.std()
    return np.clip(0.5 + 0.18 * total, 0.0, 1.0).astype(np.float32)


@lru_cache(maxsize=1)
def _atlas() -> _Atlas:
    levels = [_fbm_tile(_TILE, seed=20240611)]
    while levels[-1].shape[0] > 1:
        a = levels[-1]
        levels.append(0.25 * (a[0::2, 0::2] + a[1::2, 0::2] + a[0::2, 1::2] + a[1::2, 1::2]))
    pad = 2
    level0 = _TILE + pad
    height = max(level0, sum(level.shape[0] + pad for level in levels[1:]))
    width = level0 + levels[1].shape[0] + pad
    image = np.zeros((height, width), dtype=np.float32)
    ox, oy = [0.0], [0.0]
    image[:level0, :level0] = np.pad(levels[0], ((0, pad), (0, pad)), mode="wrap")
    y = 0
    for level in levels[1:]:
        s = level.shape[0]
        image[y:y + s + pad, level0:level0 + s + pad] = np.pad(level, ((0, pad), (0, pad)), mode="wrap")
        ox.append(float(level0))
        oy.append(float(y))
        y += s + pad
    return _Atlas(image, np.array(ox, np.float32), np.array(oy, np.float32))


def _remap(image: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bilinear samples of `image` at float pixel coords x, y (N,) -> (N,) float32."""
    n = x.shape[0]
    rows = -(-n // _REMAP_COLS)
    mx = np.zeros(rows * _REMAP_COLS, np.float32)
    my = np.zeros(rows * _REMAP_COLS, np.float32)
    mx[:n], my[:n] = x, y
    out = cv2.remap(image, mx.reshape(rows, _REMAP_COLS), my.reshape(rows, _REMAP_COLS), cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_REPLICATE)
    return out.ravel()[:n]


def _level_sample(u: np.ndarray, v: np.ndarray, level: np.ndarray) -> np.ndarray:
    a = _atlas()
    # Texel j of level l is centred on (j + 0.5) * 2**l in level-0 units; wrap in level-0 units
    # (period 256 at every level), then scale down.
    half = np.ldexp(np.float32(0.5), level)
    x = u - half
    y = v - half
    x -= np.floor(x * (1.0 / _TILE)) * _TILE
    y -= np.floor(y * (1.0 / _TILE)) * _TILE
    x = np.ldexp(x, -level)
    y = np.ldexp(y, -level)
    x += np.take(a.origin_x, level)
    y += np.take(a.origin_y, level)
    return _remap(a.image, x, y)


def noise(u: np.ndarray, v: np.ndarray, footprint: np.ndarray) -> np.ndarray:
    """Trilinearly mip-mapped fractal noise in [0, 1] (mean 0.5).

    Args:
        u, v: (N,) float32 coordinates in level-0 texels (periodic every 256).
        footprint: (N,) float32 pixel footprint in texels; it picks the mip level.
    Returns:
        (N,) float32.
    """
    lod = np.log2(np.maximum(footprint, np.float32(1.0)))
    np.minimum(lod, np.float32(_LEVELS - 1), out=lod)
    l0 = lod.astype(np.int32)
    frac = lod - l0
    l1 = np.minimum(l0 + 1, _LEVELS - 1)
    a = _level_sample(u, v, l0)
    b = _level_sample(u, v, l1)
    b -= a
    b *= frac
    b += a
    return b


# ---------------------------------------------------------------------------------------------
# Footprint-filtered analytic patterns. Colours are (3, N) float32 linear RGB, one row a channel.

def _band(d: np.ndarray, half_width: np.ndarray | float, fp: np.ndarray) -> np.ndarray:
    """Fraction of the pixel footprint [d - fp/2, d + fp/2] inside [-half_width, half_width]
    (an exact box filter, so a line thinner than a pixel fades instead of aliasing)."""
    a = np.abs(d)
    h = 0.5 * fp
    cov = np.minimum(a + h, half_width)
    cov -= np.maximum(a - h, -half_width)
    np.maximum(cov, 0.0, out=cov)
    cov /= fp
    return cov


def _offset(x: np.ndarray, period: np.ndarray | float, centre: np.ndarray | float) -> np.ndarray:
    """Signed distance from x to the nearest of centre + k * period."""
    d = x - centre
    d -= np.round(d / period) * period
    return d


def _stripes(x: np.ndarray, period: np.ndarray | float, centre: np.ndarray | float,
             half_width: np.ndarray | float, fp: np.ndarray) -> np.ndarray:
    """Coverage of the stripes [centre - half_width, centre + half_width] + k * period; exact
    while a footprint spans under one period, which every pattern here keeps inside the fog."""
    return _band(_offset(x, period, centre), half_width, fp)


def _hash01(i: np.ndarray, j: np.ndarray | int = 0) -> np.ndarray:
    """Deterministic pseudo-random float32 in [0, 1) per integer cell (i, j)."""
    h = (np.asarray(i).astype(np.int64) * 73856093) ^ (np.asarray(j).astype(np.int64) * 19349663)
    h = (h ^ (h >> 13)) * 1274126177
    return ((h ^ (h >> 16)) & 0xFFFF).astype(np.float32) / 65536.0


class SurfacePoints:
    """The visible surface points of one material, as 1-D float32 arrays (metres), gathered
    from the whole image on first use (patterns read only what they need).

    Attributes:
        x, y, z: world coordinates.
        u, v: planar texture coordinates (see `planar_uv`).
        footprint: what one pixel covers on the surface.
        axis: uint8 world axis the surface faces most (0 x, 1 y, 2 z).
        params: (N, 4) float32 per-triangle pattern parameters.
    """

    def __init__(self, image: dict[str, np.ndarray], idx: np.ndarray, params: np.ndarray) -> None:
        self._image = image
        self._idx = idx
        self.params = params

    def __getattr__(self, name: str) -> np.ndarray:
        if name.startswith("_") or name not in self._image:
            raise AttributeError(name)
        value = np.take(self._image[name], self._idx)
        setattr(self, name, value)
        return value


def planar_uv(x: np.ndarray, y: np.ndarray, z: np.ndarray, axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World-fixed 2D coordinates: drop the axis the surface faces (x, y on floors; x or y
    with v = height on walls)."""
    return np.where(axis == 0, y, x), np.where(axis == 2, y, z)


def _lerp(a: np.ndarray, b: tuple[float, float, float] | np.ndarray, t: np.ndarray) -> np.ndarray:
    b = np.asarray(b, dtype=np.float32)
    return a + (b.reshape(3, -1) - a) * t


def _asphalt(albedo: np.ndarray, s: SurfacePoints) -> np.ndarray:
    # Roads run along world x, centred on y = 0: dashed centre line, solid lane edge lines.
    lane, dash, period, half = s.params.T
    centre = _band(s.y, half, s.footprint) * _stripes(s.x, period, 0.5 * dash, 0.5 * dash, s.footprint)
    edge = _band(np.abs(s.y) - lane, half, s.footprint)
    paint = np.minimum(centre + edge, 1.0) * (lane > 0)
    return _lerp(albedo, (0.75, 0.75, 0.72), paint)


def _paving(albedo: np.ndarray, s: SurfacePoints) -> np.ndarray:
    tile = s.params[:, 0]
    shade = 0.85 + 0.3 * _hash01(np.floor(s.u / tile), np.floor(s.v / tile))
    grout = 1.0 - (1.0 - _stripes(s.u, tile, 0.0, 0.006, s.footprint)) * (
        1.0 - _stripes(s.v, tile, 0.0, 0.006, s.footprint))
    return _lerp(albedo * shade, (0.12, 0.12, 0.11), grout)


def _facade(albedo: np.ndarray, s: SurfacePoints) -> np.ndarray:
    pitch, storey, fraction, offset = s.params.T
    fp = s.footprint
    wall = s.axis != 2  # roofs and soffits carry no windows
    u = s.u - offset
    half = 0.5 * fraction * pitch
    du = _offset(u, pitch, 0.5 * pitch)
    dv = _offset(s.v, storey, 0.56 * storey)  # sill at 0.30, lintel at 0.82 of the storey
    glass = _band(du, half, fp) * _band(dv, 0.26 * storey, fp)
    frame = _band(du, half + 0.08, fp) * _band(dv, 0.26 * storey + 0.08, fp)
    # Curtains / lit rooms: each window its own brightness, fixed by its grid cell.
    cell = _hash01(np.floor(u / pitch), np.floor(s.v / storey) + 7)
    glass_colour = np.array((0.035, 0.045, 0.06), np.float32)[:, None] * (0.6 + 2.0 * cell ** 3)
    out = _lerp(albedo, (0.62, 0.62, 0.60), frame * wall)
    return out + (glass_colour - out) * (glass * wall)


def _wood_floor(albedo: np.ndarray, s: SurfacePoints) -> np.ndarray:
    width, length = s.params[:, 0], s.params[:, 1]
    row = np.floor(s.v / width)
    along = s.u + _hash01(row, 3) * length  # staggered joints
    plank = np.floor(along / length)
    tone = 0.75 + 0.5 * _hash01(row, plank)
    gap = 1.0 - (1.0 - _stripes(s.v, width, 0.0, 0.0015, s.footprint)) * (
        1.0 - _stripes(along, length, 0.0, 0.0015, s.footprint))
    return _lerp(_wood(albedo * tone, s), (0.05, 0.035, 0.02), gap)


def _wood(albedo: np.ndarray, s: SurfacePoints) -> np.ndarray:
    # Grain: noise stretched 20x along u, streaks running along the board.
    grain = noise(s.u * (1 / 0.06), s.v * (1 / 0.003), s.footprint * (1 / 0.003))
    return albedo * (0.7 + 0.6 * grain)


_BOOK_COLOURS = np.array([(0.45, 0.05, 0.04), (0.05, 0.12, 0.35), (0.06, 0.25, 0.08), (0.6, 0.5, 0.1),
                          (0.55, 0.55, 0.5), (0.1, 0.08, 0.06), (0.4, 0.18, 0.3)], np.float32)


def _books(albedo: np.ndarray, s: SurfacePoints) -> np.ndarray:
    # Tint 0.5 is neutral: the spines bring their own colours.
    width = s.params[:, 0]
    index = np.floor(s.u / width).astype(np.int64)
    colour = _BOOK_COLOURS[(_hash01(index, 11) * len(_BOOK_COLOURS)).astype(np.int64)].T
    gap = _stripes(s.u, width, 0.0, 0.001, s.footprint)
    return _lerp(colour * (albedo / 0.5), (0.02, 0.02, 0.02), gap)


def _poster(albedo: np.ndarray, s: SurfacePoints) -> np.ndarray:
    # Tint 0.5 is neutral: saturated colour noise.
    inv = 1.0 / _TEXEL_M[Material.POSTER]
    u, v, fp = s.u * inv, s.v * inv, s.footprint * inv
    rgb = np.stack([noise(u + 61.0 * c, v + 17.0 * c, fp) for c in range(3)])
    rgb = np.clip((rgb - 0.5) * 3.0 + 0.5, 0.0, 1.0)
    return rgb * rgb * (albedo / 0.5)


def _rug(albedo: np.ndarray, s: SurfacePoints) -> np.ndarray:
    size, second = s.params[:, 0], s.params[:, 1]
    su = _stripes(s.u, 2 * size, 0.5 * size, 0.5 * size, s.footprint)
    sv = _stripes(s.v, 2 * size, 0.5 * size, 0.5 * size, s.footprint)
    checker = su * sv + (1 - su) * (1 - sv)
    return albedo * (second + (1.0 - second) * checker)


_PATTERNS: dict[Material, Callable[[np.ndarray, SurfacePoints], np.ndarray]] = {
    Material.ASPHALT: _asphalt,
    Material.PAVING: _paving,
    Material.FACADE: _facade,
    Material.WOOD_FLOOR: _wood_floor,
    Material.WOOD: _wood,
    Material.BOOKS: _books,
    Material.POSTER: _poster,
    Material.RUG: _rug,
}
_INV_TEXEL = (1.0 / _TEXEL_M).astype(np.float32)
_SHIFT = (np.arange(len(Material)) * 37.3).astype(np.float32)  # materials never share noise


def surface_albedo(
    x: np.ndarray,
    y: np.ndarray,
    z: np.ndarray,
    footprint: np.ndarray,
    material: np.ndarray,
    axis: np.ndarray,
    tint: np.ndarray,
    triangle: np.ndarray,
    params: np.ndarray,
) -> np.ndarray:
    """Linear RGB albedo of surface points.

    Args:
        x, y, z: (N,) float32 world metres.
        footprint: (N,) float32 metres one pixel covers on the surface.
        material: (N,) uint8 `Material`.
        axis: (N,) uint8 world axis the surface faces most (0 x, 1 y, 2 z).
        tint: (3, N) float32 base albedo (from each point's triangle).
        triangle: (N,) triangle id of each point; `params` (M, 4) is indexed by it.
    Returns:
        (3, N) float32 in [0, 1].
    """
    u, v = planar_uv(x, y, z, axis)
    inv_texel = np.take(_INV_TEXEL, material)
    shift = np.take(_SHIFT, material)
    n = noise(u * inv_texel + shift, v * inv_texel + 0.7 * shift, footprint * inv_texel)
    n -= 0.5
    n *= 2.0 * np.take(_CONTRAST, material)
    n += 1.0
    albedo = tint * n
    image = {"x": x, "y": y, "z": z, "u": u, "v": v, "footprint": footprint, "axis": axis}
    for m, pattern in _PATTERNS.items():
        idx = np.flatnonzero(material == m)
        if idx.size:
            sub = SurfacePoints(image, idx, np.take(params, np.take(triangle, idx), axis=0))
            albedo[:, idx] = pattern(albedo[:, idx], sub)
    np.clip(albedo, 0.0, 1.0, out=albedo)
    return albedo
