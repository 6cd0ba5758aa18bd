"""Rotation matrices for placing shapes in the world.

All rotations are proper 3x3 rotation matrices acting on column vectors
(``world = R @ local``) in the right-handed, y-up world frame. Quaternions are
ordered ``(w, x, y, z)``.
"""

from __future__ import annotations

import numpy as np

_ORTHONORMAL_TOL = 1e-6


def rotation_from_quaternion(wxyz) -> np.ndarray:
    """Rotation matrix of the quaternion ``(w, x, y, z)`` (normalised first)."""
    q = np.asarray(wxyz, dtype=np.float64)
    if q.shape != (4,) or not np.all(np.isfinite(q)):
        raise ValueError(f"quaternion must be 4 finite numbers (w, x, y, z), got {wxyz!r}")
    norm = np.linalg.norm(q)
    if norm < 1e-12:
        raise ValueError(f"quaternion must be non-zero, got {wxyz!r}")
    w, x, y, z = q / norm
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def _axis_rotation(axis: int, angle_rad: float) -> np.ndarray:
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    r = np.eye(3)
    r[i, i], r[i, j], r[j, i], r[j, j] = c, -s, s, c
    return r


def rotation_from_euler_deg(x_deg: float = 0.0, y_deg: float = 0.0, z_deg: float = 0.0) -> np.ndarray:
    """Rotation by ``x_deg`` about the world x axis, then ``y_deg`` about y, then ``z_deg`` about z.

    These are extrinsic (fixed-axis) rotations, so the matrix is ``Rz @ Ry @ Rx``.
    Positive angles turn counter-clockwise when looking down the axis towards
    the origin (right-hand rule).
    """
    angles = np.radians([x_deg, y_deg, z_deg])
    if not np.all(np.isfinite(angles)):
        raise ValueError(f"Euler angles must be finite, got {(x_deg, y_deg, z_deg)!r}")
    return _axis_rotation(2, angles[2]) @ _axis_rotation(1, angles[1]) @ _axis_rotation(0, angles[0])


def rotation_between(a, b) -> np.ndarray:
    """The smallest rotation taking direction ``a`` onto direction ``b`` (both non-zero)."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    na, nb = np.linalg.norm(a), np.linalg.norm(b)
    if na < 1e-12 or nb < 1e-12:
        raise ValueError(f"rotation_between needs non-zero directions, got {a!r} and {b!r}")
    a, b = a / na, b / nb
    axis = np.cross(a, b)
    cos = float(np.dot(a, b))
    sin = float(np.linalg.norm(axis))
    if sin < 1e-12:
        if cos > 0:
            return np.eye(3)
        # Half turn about any axis perpendicular to a.
        helper = np.eye(3)[int(np.argmin(np.abs(a)))]
        perp = np.cross(a, helper)
        perp /= np.linalg.norm(perp)
        return 2.0 * np.outer(perp, perp) - np.eye(3)
    k = axis / sin
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + sin * kx + (1 - cos) * (kx @ kx)


def as_rotation_matrix(rotation, field: str = "rotation") -> np.ndarray:
    """Validate ``rotation`` (3x3 matrix or ``(w, x, y, z)`` quaternion) and return it as a matrix.

    Raises ValueError naming ``field`` if a matrix is not a proper rotation
    (orthonormal with determinant +1, to within 1e-6).
    """
    r = np.asarray(rotation, dtype=np.float64)
    if r.shape == (4,):
        return rotation_from_quaternion(r)
    if r.shape != (3, 3) or not np.all(np.isfinite(r)):
        raise ValueError(f"{field} must be a 3x3 matrix or a (w, x, y, z) quaternion, got shape {r.shape}")
    if not np.allclose(r @ r.T, np.eye(3), atol=_ORTHONORMAL_TOL) or np.linalg.det(r) < 0:
        raise ValueError(f"{field} must be a proper rotation (orthonormal, det +1), got {r.tolist()!r}")
    return r


def quaternion_matrices(quats) -> np.ndarray:
    """(N, 3, 3) float64 rotation matrices of (N, 4) quaternions w x y z (normalised first).

    Vectorised numpy (a few microseconds): the coupling converts the bodies' poses every substep,
    where scipy's Rotation cost 0.1 ms a call.
    """
    q = np.asarray(quats, np.float64).reshape(-1, 4)
    w, x, y, z = (q / np.linalg.norm(q, axis=1, keepdims=True)).T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], 1)
