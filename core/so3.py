"""Rotation helpers on numpy arrays (SO(3), batched where it matters).

Conventions: rotation vectors ``phi`` (rad) with ``R = exp([phi]x)``; right Jacobian
``J_r(phi)`` with ``exp(phi + d) ≈ exp(phi) exp(J_r(phi) d)``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]
CArray = NDArray[np.complex128]  # planar points as x + i z

_SMALL = 1e-3


_HAT = np.zeros((3, 9))
_HAT[2, 1], _HAT[1, 2], _HAT[2, 3], _HAT[0, 5], _HAT[1, 6], _HAT[0, 7] = -1, 1, 1, -1, -1, 1


def hat(v: Array) -> Array:
    """Skew matrix ``[v]x`` of a vector (shape (..., 3) → (..., 3, 3)); ``[v]x w = v × w``."""
    v = np.asarray(v, dtype=float)
    return (v @ _HAT).reshape(*v.shape[:-1], 3, 3)


def _coefficients(theta: Array) -> tuple[Array, Array, Array]:
    """sin(t)/t, (1-cos t)/t², (t - sin t)/t³ with series near zero."""
    t2 = theta * theta
    small = theta < _SMALL
    safe = np.where(small, 1.0, theta)
    t4 = t2 * t2
    a = np.where(small, 1.0 - t2 / 6.0 + t4 / 120.0, np.sin(safe) / safe)
    b = np.where(small, 0.5 - t2 / 24.0 + t4 / 720.0, (1.0 - np.cos(safe)) / (safe * safe))
    c = np.where(small, 1.0 / 6.0 - t2 / 120.0 + t4 / 5040.0, (safe - np.sin(safe)) / (safe**3))
    return a, b, c


def exp_so3(phi: Array) -> Array:
    """Rodrigues' formula, batched: rotation vectors (..., 3) → rotation matrices (..., 3, 3)."""
    phi = np.asarray(phi, dtype=float)
    theta = np.linalg.norm(phi, axis=-1)
    a, b, _ = _coefficients(theta)
    K = hat(phi)
    K2 = K @ K
    return np.eye(3) + a[..., None, None] * K + b[..., None, None] * K2


def right_jacobian(phi: Array) -> Array:
    """Right Jacobian of SO(3), batched: ``J_r = I - b [phi]x + c [phi]x²``."""
    phi = np.asarray(phi, dtype=float)
    theta = np.linalg.norm(phi, axis=-1)
    _, b, c = _coefficients(theta)
    K = hat(phi)
    return np.eye(3) - b[..., None, None] * K + c[..., None, None] * (K @ K)


def log_so3(R: Array) -> Array:
    """Rotation vector of a single rotation matrix (inverse of :func:`exp_so3`)."""
    R = np.asarray(R, dtype=float)
    cos_t = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    theta = float(np.arccos(cos_t))
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if theta < 1e-8:
        return 0.5 * w
    if np.pi - theta < 1e-6:
        # Near pi: axis from the symmetric part.
        M = (R + np.eye(3)) / 2.0
        axis = M[np.argmax(np.diag(M))]
        axis = axis / np.linalg.norm(axis)
        return np.asarray(theta * axis, dtype=float)
    return np.asarray(theta / (2.0 * np.sin(theta)) * w, dtype=float)


def rot_z(angle_rad: float) -> Array:
    """Rotation about z by ``angle_rad``."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot_y(angle_rad: float) -> Array:
    """Rotation about y by ``angle_rad`` (positive turns +z toward +x)."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def inplane_exp(a: Array) -> Array:
    """``exp([a_x, a_y, 0]x)`` for rotation vectors with no z component, ``a`` (n, 2) → (n, 3, 3).

    Fast path of :func:`exp_so3` for the rigid-link joints of eq. (1): explicit entries,
    ``sin t / t`` and ``(1 − cos t)/t² = ½ (sin(t/2)/(t/2))²`` evaluated without branches.
    """
    x = a[:, 0]
    y = a[:, 1]
    t = np.hypot(x, y) + 1e-300
    A = np.sin(t) / t
    h = 0.5 * t
    sh = np.sin(h) / h
    B = 0.5 * sh * sh
    Ax = A * x
    Ay = A * y
    Bx = B * x
    By = B * y
    Bxy = Bx * y
    R = np.empty((a.shape[0], 3, 3))
    R[:, 0, 0] = 1.0 - By * y
    R[:, 0, 1] = Bxy
    R[:, 0, 2] = Ay
    R[:, 1, 0] = Bxy
    R[:, 1, 1] = 1.0 - Bx * x
    R[:, 1, 2] = -Ax
    R[:, 2, 0] = -Ay
    R[:, 2, 1] = Ax
    R[:, 2, 2] = 1.0 - Bx * x - By * y
    return R


def inplane_right_jacobian(a: Array) -> Array:
    """First two columns of ``J_r([a_x, a_y, 0])``, ``a`` (n, 2) → (n, 3, 2)."""
    x = a[:, 0]
    y = a[:, 1]
    t2 = x * x + y * y
    t = np.sqrt(t2)
    small = t < 1e-2
    ts = np.where(small, 1.0, t)
    C = np.where(
        small,
        1.0 / 6.0 - t2 * (1.0 / 120.0 - t2 * (1.0 / 5040.0 - t2 / 362880.0)),
        (ts - np.sin(ts)) / (ts * ts * ts),
    )
    h = 0.5 * t + 1e-300
    sh = np.sin(h) / h
    B = 0.5 * sh * sh
    Cxy = C * x * y
    J = np.empty((a.shape[0], 3, 2))
    J[:, 0, 0] = 1.0 - C * y * y
    J[:, 1, 0] = Cxy
    J[:, 2, 0] = B * y
    J[:, 0, 1] = Cxy
    J[:, 1, 1] = 1.0 - C * x * x
    J[:, 2, 1] = -B * x
    return J


def cumulative_product(R: Array, copy: bool = True) -> Array:
    """Prefix products ``P[i] = R[0] @ R[1] @ … @ R[i]`` by a doubling scan (log₂ n batches);
    ``copy=False`` scans in place."""
    P = np.array(R, dtype=float, copy=copy)
    k = 1
    n = P.shape[0]
    while k < n:
        P[k:] = P[:-k] @ P[k:]
        k *= 2
    return P


def cross(u: Array, v: Array) -> Array:
    """Cross product over the last axis (broadcasting); much cheaper than ``np.cross`` on the
    small arrays of the kernels."""
    u = np.asarray(u)
    v = np.asarray(v)
    ux, uy, uz = u[..., 0], u[..., 1], u[..., 2]
    vx, vy, vz = v[..., 0], v[..., 1], v[..., 2]
    out = np.empty(np.broadcast_shapes(u.shape, v.shape))
    out[..., 0] = uy * vz - uz * vy
    out[..., 1] = uz * vx - ux * vz
    out[..., 2] = ux * vy - uy * vx
    return out
