"""Ray-cast rendering of a synthetic scene: exact z-depth and view-independent shading.

Camera rays are built as R @ K^-1 [u, v, 1]^T, i.e. with a camera-frame z component of exactly 1,
and Open3D reports `t_hit` in units of the direction's length, so `t_hit` IS the z-depth (no
division by the ray's cosine). Shading is Lambertian under a fixed light with hard shadows:
it depends on the surface point only, never on the viewer, so a point keeps its colour from
frame to frame (what the photometric loss assumes).
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from chadet_core.data.synthetic.meshes import Mesh
from chadet_core.data.synthetic.texture import Material, surface_albedo

# Shadow rays start this far off the surface (metres): well above float32 error at 500 m.
_SHADOW_EPS = 2e-3


@dataclass(frozen=True)
class Sun:
    """Directional light. direction: (3,) unit vector towards the sun; shadows are cast by
    geometry within `shadow_range` metres of the shaded point."""

    direction: np.ndarray
    intensity: float
    ambient: float
    shadow_range: float = 80.0


@dataclass(frozen=True)
class PointLight:
    """Isotropic lamp at `position` (3,) with inverse-square falloff; `power` is the irradiance at 1 m."""

    position: np.ndarray
    power: float
    ambient: float


@dataclass(frozen=True)
class Sky:
    """Background colour by elevation (linear RGB), and distance fog that reaches the sky colour
    at `fog_end` metres so whatever lies beyond cannot change the image."""

    horizon: tuple[float, float, float]
    zenith: tuple[float, float, float]
    fog_start: float
    fog_end: float

    def colour(self, directions: np.ndarray) -> np.ndarray:
        """(3, N) float32 sky colour along world directions (3, N) (any length)."""
        elevation = directions[2] / np.sqrt(np.einsum("ij,ij->j", directions, directions))
        t = np.sqrt(np.clip(elevation, 0.0, 1.0))
        horizon = np.asarray(self.horizon, np.float32)[:, None]
        return horizon + (np.asarray(self.zenith, np.float32)[:, None] - horizon) * t


@dataclass(frozen=True)
class Scene:
    """Everything the renderer needs: geometry, light and (outdoors) sky."""

    mesh: Mesh
    light: Sun | PointLight
    sky: Sky | None


@dataclass(frozen=True)
class Render:
    """rgb: (H, W, 3) uint8 (gamma 2.2); depth: (H, W) float32 z in metres, 0 where no surface was hit."""

    rgb: np.ndarray
    depth: np.ndarray


def _encode(linear: np.ndarray, height: int, width: int) -> np.ndarray:
    """(3, H*W) float32 linear RGB -> (H, W, 3) uint8 with display gamma 2.2."""
    encoded = cv2.convertScaleAbs(cv2.pow(np.clip(linear, 0.0, 1.0), 1.0 / 2.2), alpha=255.0)
    return cv2.merge([channel.reshape(height, width) for channel in encoded])


@dataclass(frozen=True)
class CameraRays:
    """dirs: (3, H*W) float32 camera-frame K^-1 [u, v, 1]^T (z = 1), row-major pixels;
    length: (H*W,) float32 their norms (distance along the ray per metre of depth)."""

    dirs: np.ndarray
    length: np.ndarray


def camera_rays(K: np.ndarray, height: int, width: int) -> CameraRays:
    """Cached camera-frame ray directions of a pinhole camera."""
    return _camera_rays(tuple(np.asarray(K, dtype=np.float64).ravel()), height, width)


@lru_cache(maxsize=8)
def _camera_rays(K: tuple[float, ...], height: int, width: int) -> CameraRays:
    Kinv = np.linalg.inv(np.array(K).reshape(3, 3))
    v, u = np.mgrid[0:height, 0:width]
    pix = np.stack([u.ravel(), v.ravel(), np.ones(u.size)]).astype(np.float64)
    dirs = (Kinv @ pix).astype(np.float32)
    length = np.linalg.norm(dirs, axis=0).astype(np.float32)
    dirs.flags.writeable = False
    length.flags.writeable = False
    return CameraRays(dirs, length)


def _facing_axis(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(M,) uint8: the world axis each triangle's normal is closest to (for texture coordinates)."""
    a, b, c = (vertices[triangles[:, k]].astype(np.float64) for k in range(3))
    return np.argmax(np.abs(np.cross(b - a, c - a)), axis=1).astype(np.uint8)


class Renderer:
    """One Open3D RaycastingScene per world, reused for every camera and LiDAR ray."""

    def __init__(self, scene: Scene) -> None:
        import open3d as o3d  # slow import (about 1 s): only when a world is rendered

        self._o3d = o3d
        self.scene = scene
        mesh = scene.mesh
        self._raycaster = o3d.t.geometry.RaycastingScene()
        self._raycaster.add_triangles(o3d.core.Tensor(mesh.vertices), o3d.core.Tensor(mesh.triangles))
        # Per-triangle tables with one extra entry that misses index (their values are unused).
        m = mesh.n_triangles
        self._n_triangles = m
        self._tint = np.zeros((3, m + 1), np.float32)
        self._tint[:, :m] = mesh.albedo.T
        self._material = np.append(mesh.material, np.uint8(Material.METAL))  # an unpatterned material
        self._axis = np.append(_facing_axis(mesh.vertices, mesh.triangles), np.uint8(2))
        self._params = mesh.params

    def _rays(self, origins: np.ndarray, directions: np.ndarray):
        rays = np.empty((directions.shape[0], 6), dtype=np.float32)
        rays[:, :3] = origins
        rays[:, 3:] = directions
        return self._o3d.core.Tensor.from_numpy(rays)

    def cast(self, origins: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """First hits of rays.

        Args:
            origins: (N, 3) or (3,) world metres.
            directions: (N, 3) world; t is measured in units of their length.
        Returns:
            t (N,) float32 (inf on a miss), triangle ids (N,) int64 (-1 on a miss), unit
            normals (N, 3) float32 as stored (not faced to the ray).
        """
        hits = self._raycaster.cast_rays(self._rays(origins, directions))
        t = hits["t_hit"].numpy()
        prim = hits["primitive_ids"].numpy().astype(np.int64)
        prim[~np.isfinite(t)] = -1
        return t, prim, hits["primitive_normals"].numpy()

    def _occluded(self, x: np.ndarray, y: np.ndarray, z: np.ndarray, normal: np.ndarray,
                  direction: np.ndarray, tfar: float) -> np.ndarray:
        """(N,) bool: is the segment from each point (nudged off its surface) along `direction`
        (3, N) or (3,), up to `tfar` direction lengths, blocked?"""
        rays = np.empty((x.shape[0], 6), dtype=np.float32)
        for k, c in enumerate((x, y, z)):
            rays[:, k] = c + normal[k] * _SHADOW_EPS
        rays[:, 3:] = direction.T
        return self._raycaster.test_occlusions(self._o3d.core.Tensor.from_numpy(rays), tnear=0.0, tfar=tfar).numpy()

    def _irradiance(self, x: np.ndarray, y: np.ndarray, z: np.ndarray, normal: np.ndarray,
                    hit: np.ndarray) -> np.ndarray:
        """(N,) float32 light reaching each point (Lambert cosine, hard shadows, ambient)."""
        light = self.scene.light
        if isinstance(light, Sun):
            l = np.asarray(light.direction, np.float32)
            cosine = normal[0] * l[0] + normal[1] * l[1] + normal[2] * l[2]
            # Hemispherical ambient: up-facing surfaces see more sky.
            irradiance = light.ambient * (0.75 + 0.25 * normal[2])
            lit = np.flatnonzero(hit & (cosine > 0))
            direct = np.take(cosine, lit) * np.float32(light.intensity)
            blocked = self._occluded(np.take(x, lit), np.take(y, lit), np.take(z, lit),
                                     np.take(normal, lit, axis=1), l[:, None], light.shadow_range)
        else:
            p = np.asarray(light.position, np.float32)
            to_light = np.stack([p[0] - x, p[1] - y, p[2] - z])
            dist2 = np.einsum("ij,ij->j", to_light, to_light)
            cosine = np.einsum("ij,ij->j", normal, to_light) / np.sqrt(dist2)
            irradiance = np.full(x.shape[0], light.ambient, np.float32)
            lit = np.flatnonzero(hit & (cosine > 0))
            direct = np.take(cosine, lit) * (light.power / np.take(dist2, lit))
            # The segment to the lamp only (tfar in units of the unnormalised direction).
            blocked = self._occluded(np.take(x, lit), np.take(y, lit), np.take(z, lit),
                                     np.take(normal, lit, axis=1), np.take(to_light, lit, axis=1), 1.0 - 1e-4)
        direct[blocked] = 0.0
        irradiance[lit] += direct
        return irradiance

    def render(self, pose: np.ndarray, K: np.ndarray, height: int, width: int) -> Render:
        """Render a pinhole camera.

        Args:
            pose: (4, 4) camera-to-world (camera x right, y down, z forward).
            K: (3, 3) intrinsics of the (height, width) image.
        """
        cam = camera_rays(K, height, width)
        origin = pose[:3, 3].astype(np.float32)
        # World directions R @ [x, y, 1]: written out, as numpy's matmul would hand a 3x3 product
        # to multi-threaded BLAS, several times slower here.
        R = pose[:3, :3].astype(np.float32)
        dirs = np.empty_like(cam.dirs)
        for k in range(3):
            np.multiply(cam.dirs[0], R[k, 0], out=dirs[k])
            dirs[k] += cam.dirs[1] * R[k, 1]
            dirs[k] += R[k, 2]
        hits = self._raycaster.cast_rays(self._rays(origin, dirs.T))
        t = hits["t_hit"].numpy()
        hit = np.isfinite(t)
        depth = np.where(hit, t, np.float32(0.0))  # t along R K^-1 [u v 1]^T is the z-depth
        triangle = np.minimum(hits["primitive_ids"].numpy(), self._n_triangles)
        normal = np.ascontiguousarray(hits["primitive_normals"].numpy().T)
        facing = normal[0] * dirs[0] + normal[1] * dirs[1] + normal[2] * dirs[2]
        normal *= np.where(facing > 0, np.float32(-1.0), np.float32(1.0))  # the side the camera sees
        x = origin[0] + dirs[0] * depth
        y = origin[1] + dirs[1] * depth
        z = origin[2] + dirs[2] * depth
        # Pixel footprint on the surface: geometric mean of its axes, z/f across the view and
        # z/(f cos) along the slant.
        cosine = np.abs(facing) / cam.length
        footprint = depth * np.float32(2.0 / (K[0, 0] + K[1, 1])) / np.sqrt(np.maximum(cosine, 0.02))

        albedo = surface_albedo(x, y, z, footprint, np.take(self._material, triangle), np.take(self._axis, triangle),
                                np.take(self._tint, triangle, axis=1), triangle, self._params)
        colour = albedo * self._irradiance(x, y, z, normal, hit)

        sky = self.scene.sky
        if sky is not None:
            distance = depth * cam.length
            fog = np.clip((distance - sky.fog_start) * (1.0 / (sky.fog_end - sky.fog_start)), 0.0, 1.0)
            haze = np.flatnonzero(fog > 0)
            part = colour[:, haze]
            colour[:, haze] = part + (sky.colour(dirs[:, haze]) - part) * fog[haze]
            miss = np.flatnonzero(~hit)
            colour[:, miss] = sky.colour(dirs[:, miss])
        else:
            colour[:, ~hit] = 0.0
        return Render(rgb=_encode(colour, height, width), depth=depth.reshape(height, width))
