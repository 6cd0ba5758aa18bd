"""Parametric triangle meshes for the analytic shapes.

Two builders cover every meshed primitive: ``revolve`` (surfaces of revolution
about the y axis: spheres, ellipsoids, cylinders, capsules, bowls) and
``rounded_box`` (boxes with optionally rounded edges). Both return float64
vertices lying exactly on the surface and int64 triangles wound
counter-clockwise seen from outside (right-hand normal points outward);
``finish`` converts them to the float32 / int32 pair that ``Shape.mesh`` returns.
"""

from __future__ import annotations

import numpy as np


def finish(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return ``(vertices float32 (V,3), faces int32 (F,3))`` contiguous copies."""
    return np.ascontiguousarray(vertices, dtype=np.float32), np.ascontiguousarray(faces, dtype=np.int32)


def polyline(*pieces: np.ndarray) -> np.ndarray:
    """Concatenate (K,2) point runs into one profile, dropping consecutive (near-)duplicate points.

    Points closer than 1e-12 of the profile's size to their predecessor are
    dropped, and radii that small are snapped to 0 (onto the axis), so that
    runs whose shared end points differ only by rounding (e.g. ``cos(pi/2)``)
    join without sliver rings.
    """
    points = np.concatenate([np.asarray(p, dtype=np.float64).reshape(-1, 2) for p in pieces])
    tolerance = 1e-12 * max(1.0, float(np.max(np.abs(points))))
    points[np.abs(points[:, 0]) <= tolerance, 0] = 0.0
    keep = np.ones(len(points), dtype=bool)
    keep[1:] = np.linalg.norm(points[1:] - points[:-1], axis=1) > tolerance
    return points[keep]


def arc(centre_r: float, centre_y: float, radius: float, start_rad: float, stop_rad: float, n: int) -> np.ndarray:
    """``n + 1`` (r, y) points on a circle arc, angles measured from +r towards +y."""
    angles = np.linspace(start_rad, stop_rad, n + 1)
    return np.stack([centre_r + radius * np.cos(angles), centre_y + radius * np.sin(angles)], axis=1)


def segment(start, stop, n: int) -> np.ndarray:
    """``n + 1`` evenly spaced (r, y) points from ``start`` to ``stop``."""
    t = np.linspace(0.0, 1.0, n + 1)[:, None]
    return (1.0 - t) * np.asarray(start, dtype=np.float64) + t * np.asarray(stop, dtype=np.float64)


def revolve(profile: np.ndarray, segments: int) -> tuple[np.ndarray, np.ndarray]:
    """Sweep a profile curve around the y axis.

    ``profile`` is an (M,2) array of ``(r, y)`` points with ``r >= 0``, ordered
    so that the solid lies to the *left* when walking along it in the (r, y)
    half-plane (r to the right, y up); e.g. a sphere goes from its bottom pole
    up to its top pole. End points with ``r == 0`` become single pole vertices;
    every other point must have ``r > 0``. ``segments`` is the number of
    angular divisions.
    """
    profile = np.asarray(profile, dtype=np.float64)
    r, y = profile[:, 0], profile[:, 1]
    start_pole, end_pole = r[0] == 0.0, r[-1] == 0.0
    ring_rows = np.arange(int(start_pole), len(profile) - int(end_pole))
    if np.any(r[ring_rows] <= 0.0):
        raise ValueError("revolve: only the profile's end points may lie on the axis")
    phi = np.linspace(0.0, 2.0 * np.pi, segments, endpoint=False)
    rings = np.stack(
        [
            r[ring_rows, None] * np.cos(phi)[None, :],
            np.broadcast_to(y[ring_rows, None], (len(ring_rows), segments)),
            r[ring_rows, None] * np.sin(phi)[None, :],
        ],
        axis=-1,
    ).reshape(-1, 3)
    parts = [rings]
    n_ring = len(ring_rows)
    ring_index = np.arange(n_ring * segments).reshape(n_ring, segments)
    nxt = np.roll(ring_index, -1, axis=1)
    faces = []
    if n_ring > 1:
        a, b = ring_index[:-1], nxt[:-1]  # lower ring: angle j, j+1
        c, d = ring_index[1:], nxt[1:]  # upper ring
        faces.append(np.stack([a, c, b], axis=-1).reshape(-1, 3))
        faces.append(np.stack([b, c, d], axis=-1).reshape(-1, 3))
    next_vertex = n_ring * segments
    if start_pole:
        parts.append([[0.0, y[0], 0.0]])
        pole = np.full(segments, next_vertex)
        faces.append(np.stack([pole, ring_index[0], nxt[0]], axis=-1))
        next_vertex += 1
    if end_pole:
        parts.append([[0.0, y[-1], 0.0]])
        pole = np.full(segments, next_vertex)
        faces.append(np.stack([ring_index[-1], pole, nxt[-1]], axis=-1))
    return np.concatenate([np.asarray(p, dtype=np.float64) for p in parts]), np.concatenate(faces).astype(np.int64)


def _box_axis_coords(half: float, rounding: float, flat_cells: int, band_cells: int) -> np.ndarray:
    """Sorted coordinates along one box axis: even on the flat part, even in angle on the rounded bands."""
    core = half - rounding
    flat = np.array([0.0]) if core == 0.0 else np.linspace(-core, core, flat_cells + 1)
    if rounding == 0.0:
        coords = flat
    else:
        theta = np.linspace(0.0, np.pi / 4.0, band_cells + 1)[1:]
        band = core + rounding * np.tan(theta)
        coords = np.concatenate([-band[::-1], flat, band])
    coords[0], coords[-1] = -half, half
    return coords


def rounded_box(half_extents, rounding: float, resolution: int) -> tuple[np.ndarray, np.ndarray]:
    """Mesh of the box ``|x_i| <= half_extents[i]`` with edges rounded by ``rounding``.

    Each face is a grid (about ``resolution`` cells along the longest side),
    whose points are pushed onto the rounded surface by projecting from the
    inner core box; shared edge vertices are welded.
    """
    half = np.asarray(half_extents, dtype=np.float64)
    longest = float(np.max(half))
    band_cells = max(2, resolution // 4)
    coords = [
        _box_axis_coords(h, rounding, max(1, int(round(resolution * (h - rounding) / longest))), band_cells)
        for h in half
    ]
    vertices, faces, offset = [], [], 0
    for axis in range(3):
        u_axis, v_axis = (axis + 1) % 3, (axis + 2) % 3
        cu, cv = coords[u_axis], coords[v_axis]
        for sign in (-1.0, 1.0):
            grid = np.zeros((len(cu), len(cv), 3))
            grid[..., u_axis] = cu[:, None]
            grid[..., v_axis] = cv[None, :]
            grid[..., axis] = sign * half[axis]
            idx = offset + np.arange(len(cu) * len(cv)).reshape(len(cu), len(cv))
            p00, p10, p01, p11 = idx[:-1, :-1], idx[1:, :-1], idx[:-1, 1:], idx[1:, 1:]
            # e_u x e_v = e_axis, so (p00, p10, p01) faces +axis.
            tri = [np.stack([p00, p10, p01], -1), np.stack([p10, p11, p01], -1)]
            if sign < 0:
                tri = [t[..., ::-1] for t in tri]
            faces.extend(t.reshape(-1, 3) for t in tri)
            vertices.append(grid.reshape(-1, 3))
            offset += grid.shape[0] * grid.shape[1]
    verts = np.concatenate(vertices)
    if rounding > 0.0:
        core = np.clip(verts, -(half - rounding), half - rounding)
        out = verts - core
        verts = core + rounding * out / np.linalg.norm(out, axis=1, keepdims=True)
    return weld(verts, np.concatenate(faces))


def weld(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Merge bit-identical vertices and re-index the faces accordingly."""
    unique, inverse = np.unique(vertices, axis=0, return_inverse=True)
    return unique, inverse.reshape(-1)[faces]
