"""Rotations on the host (numpy, float64): quaternions ``(x, y, z, w)``, Hamilton convention,
``R(q) v`` rotating a vector from the frame q describes into its parent frame. Every function
takes and returns stacks (leading axes broadcast). This module imports numpy only."""

from __future__ import annotations

import numpy as np

IDENTITY = np.array([0.0, 0.0, 0.0, 1.0])


def matrix(q: np.ndarray) -> np.ndarray:
    """(..., 4) unit quaternions -> (..., 3, 3) rotation matrices."""
    x, y, z, w = np.moveaxis(np.asarray(q, np.float64), -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton products ``a * b`` of (..., 4) quaternions: first b, then a."""
    ax, ay, az, aw = np.moveaxis(np.asarray(a, np.float64), -1, 0)
    bx, by, bz, bw = np.moveaxis(np.asarray(b, np.float64), -1, 0)
    return np.stack([aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw,
                     aw * bw - ax * bx - ay * by - az * bz], axis=-1)


def conjugate(q: np.ndarray) -> np.ndarray:
    """The inverse of unit quaternions."""
    return np.asarray(q, np.float64) * np.array([-1.0, -1.0, -1.0, 1.0])


def about(axis: int, angle: np.ndarray) -> np.ndarray:
    """Rotations by ``angle`` [rad] (any shape) about the coordinate axis 0 (x), 1 (y), 2 (z)."""
    a = np.asarray(angle, np.float64) / 2
    q = np.zeros(a.shape + (4,))
    q[..., axis] = np.sin(a)
    q[..., 3] = np.cos(a)
    return q


def rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``R(q) v`` for (..., 4) quaternions and (..., 3) vectors."""
    return np.einsum("...ij,...j->...i", matrix(q), np.asarray(v, np.float64))


def tilt(phi_V: np.ndarray, phi_S: np.ndarray) -> np.ndarray:
    """The tilt whose z axis has the planes' inclinations (LOG_FORMAT.md's conventions: phi_V
    about -x in the front view, phi_S about +y in the side view): ``R_y(phi_S) R_x(-phi_V)``.
    Its z axis is ``(cos phi_V sin phi_S, sin phi_V, cos phi_V cos phi_S)``: the side view's
    angle exactly, the front view's to second order."""
    return multiply(about(1, phi_S), about(0, -np.asarray(phi_V, np.float64)))
