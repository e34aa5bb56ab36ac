"""4x4 affine transforms acting on column vectors (``p' = M p``)."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike


def translate(t: ArrayLike) -> np.ndarray:
    """Return the (4, 4) matrix that translates by ``t`` (3,)."""
    m = np.eye(4)
    m[:3, 3] = np.asarray(t, dtype=np.float64)
    return m


def scale(s: ArrayLike) -> np.ndarray:
    """Return the (4, 4) matrix that scales by ``s``: one number or (3,)."""
    s = np.broadcast_to(np.asarray(s, dtype=np.float64), (3,))
    return np.diag([s[0], s[1], s[2], 1.0])


def rotate(axis: ArrayLike, degrees: float) -> np.ndarray:
    """Return the (4, 4) right-handed rotation by ``degrees`` about ``axis`` (3,).

    Rodrigues' formula; the axis need not be unit length but must not be zero.
    """
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    th = np.radians(degrees)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    m = np.eye(4)
    m[:3, :3] = np.eye(3) + np.sin(th) * k + (1 - np.cos(th)) * (k @ k)
    return m


def transform_points(m: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Apply (4, 4) ``m`` to points ``p`` (n, 3); returns (n, 3) float64."""
    p = np.asarray(p, dtype=np.float64)
    return p @ m[:3, :3].T + m[:3, 3]


def transform_normals(m: np.ndarray, n: np.ndarray) -> np.ndarray:
    """Apply the inverse transpose of ``m``'s linear part to normals ``n`` (n, 3).

    A non-uniform scale would tilt normals if they were transformed like points;
    the inverse transpose keeps them perpendicular to the transformed surface.
    Returns unit (n, 3) float64 vectors (zero vectors stay zero).
    """
    inv_t = np.linalg.inv(m[:3, :3]).T
    out = np.asarray(n, dtype=np.float64) @ inv_t.T
    length = np.linalg.norm(out, axis=-1, keepdims=True)
    return np.divide(out, length, out=np.zeros_like(out), where=length > 0)


def max_scale(m: np.ndarray) -> float:
    """The largest factor by which ``m`` stretches any length (its top singular value)."""
    return float(np.linalg.svd(m[:3, :3], compute_uv=False)[0])
