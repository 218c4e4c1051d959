"""Camera trajectories as closed-form smooth functions of the frame index.

Closed form (sums of sinusoids with seeded frequencies and phases) rather than integrated
random walks: frame i's pose depends only on (seed, i), never on how many frames are rendered,
and the motion is smooth and bounded (a hand-held camera never leaves the free space of its room).
"""
from __future__ import annotations

import numpy as np

# Camera looking along world +x with world z up: camera x = -world y, camera y = -world z.
_BASE = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def camera_poses(position: np.ndarray, yaw: np.ndarray, pitch: np.ndarray, roll: np.ndarray) -> np.ndarray:
    """(N, 4, 4) camera-to-world poses from (N, 3) positions and (N,) vehicle-style angles in
    radians (yaw about world z from +x towards +y, pitch nose-up, roll right side down)."""
    n = position.shape[0]
    cy, sy = np.cos(yaw), np.sin(yaw)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cr, sr = np.cos(roll), np.sin(roll)
    zeros, ones = np.zeros(n), np.ones(n)
    Rz = np.stack([cy, -sy, zeros, sy, cy, zeros, zeros, zeros, ones], 1).reshape(n, 3, 3)
    # Nose-up pitch turns +x towards +z: a rotation by -pitch about y.
    Ry = np.stack([cp, zeros, -sp, zeros, ones, zeros, sp, zeros, cp], 1).reshape(n, 3, 3)
    Rx = np.stack([ones, zeros, zeros, zeros, cr, -sr, zeros, sr, cr], 1).reshape(n, 3, 3)
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, :3, :3] = Rz @ Ry @ Rx @ _BASE
    poses[:, :3, 3] = position
    return poses


def _wiggle(rng: np.random.Generator, i: np.ndarray, amplitude: float, freq: tuple[float, float],
            terms: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Sum of `terms` sinusoids with |value| <= amplitude, and its derivative in units per frame."""
    weights = rng.uniform(0.5, 1.0, terms)
    weights *= amplitude / weights.sum()
    w = rng.uniform(*freq, terms)
    phase = rng.uniform(0.0, 2 * np.pi, terms)
    arg = np.outer(i, w) + phase
    return np.sin(arg) @ weights, np.cos(arg) @ (weights * w)


def street_poses(seed: int, indices: np.ndarray, lane_y: float) -> np.ndarray:
    """(N, 4, 4) poses of a car-mounted camera 1.65 m up driving along +x at about 1 m/frame,
    weaving a little within its lane (centred on y = `lane_y`), with small pitch and roll."""
    rng = np.random.default_rng([seed, 1, 2])
    i = np.asarray(indices, dtype=np.float64)
    speed = rng.uniform(0.85, 1.15)
    w_speed, phi, a_speed = rng.uniform(0.02, 0.06), rng.uniform(0.0, 2 * np.pi), 0.12
    # x' = speed * (1 + a sin(w i + phi)) > 0: always moving forward, at a varying pace.
    x = speed * (i + a_speed * (np.cos(phi) - np.cos(w_speed * i + phi)) / w_speed)
    dx = speed * (1.0 + a_speed * np.sin(w_speed * i + phi))
    y, dy = _wiggle(rng, i, 0.35, (0.03, 0.10))
    heading_noise, _ = _wiggle(rng, i, np.radians(0.8), (0.05, 0.2))
    yaw = np.arctan2(dy, dx) + heading_noise
    pitch, _ = _wiggle(rng, i, np.radians(0.6), (0.1, 0.4))
    roll, _ = _wiggle(rng, i, np.radians(0.4), (0.1, 0.4))
    bounce, _ = _wiggle(rng, i, 0.015, (0.2, 0.6))
    position = np.stack([x, lane_y + y, 1.65 + bounce], axis=1)
    return camera_poses(position, yaw, pitch, roll)


def room_poses(seed: int, indices: np.ndarray, centre: np.ndarray, half_extent: np.ndarray,
               height: float) -> np.ndarray:
    """(N, 4, 4) poses of a hand-held camera wandering inside the box `centre` (2,) +-
    `half_extent` (2,) at about `height` m, sweeping its gaze around the room and slightly down.
    Steps are a few cm and about 1-2 degrees per frame."""
    rng = np.random.default_rng([seed, 2, 2])
    i = np.asarray(indices, dtype=np.float64)
    x, _ = _wiggle(rng, i, half_extent[0], (0.006, 0.03))
    y, _ = _wiggle(rng, i, half_extent[1], (0.006, 0.03))
    z, _ = _wiggle(rng, i, 0.15, (0.01, 0.04))
    drift = rng.choice([-1.0, 1.0]) * rng.uniform(0.004, 0.010)
    sweep, _ = _wiggle(rng, i, 0.6, (0.01, 0.04))
    yaw = rng.uniform(0.0, 2 * np.pi) + drift * i + sweep
    tilt, _ = _wiggle(rng, i, 0.18, (0.01, 0.05))
    pitch = np.radians(-12.0) + tilt
    roll, _ = _wiggle(rng, i, 0.06, (0.02, 0.08))
    position = np.stack([centre[0] + x, centre[1] + y, height + z], axis=1)
    return camera_poses(position, yaw, pitch, roll)
