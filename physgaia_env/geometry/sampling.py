"""Turning shapes into particles and grids.

``sample_volume`` fills a shape with jittered-lattice particles (the MPM
bodies' initial positions); ``grid_sdf`` rasterises a static collider's
signed distance and outward normal onto the MPM grid nodes. Both work in
fixed-size chunks so memory stays bounded however fine the lattice.
"""

from __future__ import annotations

import math

import numpy as np

from physgaia_env.geometry.shapes import Shape

CHUNK_POINTS = 1 << 17  # points evaluated per sdf call; bounds peak memory to a few tens of MB
NORMAL_STEP_CELLS = 1e-3  # grid_sdf's finite-difference half-step, in grid cells


def _describe(shape: Shape) -> str:
    """``repr(shape)`` if short, else its class name (a cow's repr runs to pages)."""
    text = repr(shape)
    return text if len(text) <= 120 else f"<{type(shape).__name__}>"


def _lattice_points(start: np.ndarray, step: float, counts: np.ndarray, flat: np.ndarray) -> np.ndarray:
    """Positions ``start + step * (i, j, k)`` of the lattice nodes with C-order flat indices ``flat``."""
    ijk = np.stack(np.unravel_index(flat, tuple(int(c) for c in counts)), axis=1)
    return start + step * ijk


def sample_volume(
    shape: Shape,
    spacing: float,
    rng: np.random.Generator,
    jitter: float = 0.5,
    max_candidates: int = 200_000_000,
) -> np.ndarray:
    """Particles filling ``shape``: (N,3) float32 positions in metres, about one per ``spacing**3``.

    A regular lattice of pitch ``spacing`` (metres) is centred on
    ``shape.bounds()`` so that its cells cover the box; every node is moved
    by an independent uniform offset in ``[-jitter, jitter] * spacing`` per
    axis (``jitter = 0.5`` samples each cell uniformly: stratified sampling,
    so ``N ~ volume / spacing**3``), and nodes with ``sdf < 0`` are kept, in
    lattice order. The result depends only on the arguments and the state of
    ``rng`` (which it advances). ``max_candidates`` guards against a spacing
    far too small for the shape (the lattice size is checked before work).
    """
    spacing = float(spacing)
    if not math.isfinite(spacing) or spacing <= 0.0:
        raise ValueError(f"sample_volume: spacing must be a finite number > 0 metres, got {spacing!r}")
    jitter = float(jitter)
    if not 0.0 <= jitter <= 1.0:
        raise ValueError(f"sample_volume: jitter must be in [0, 1] (fraction of spacing), got {jitter!r}")
    lo, hi = (np.asarray(b, dtype=np.float64) for b in shape.bounds())
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        raise ValueError(
            f"sample_volume: {_describe(shape)} is unbounded (bounds {lo}, {hi}); only bounded shapes can be filled"
        )
    # Cells of side `spacing` covering the box; the tolerance stops 0.2 / 0.01 = 20.000000000000004 adding a layer.
    counts = np.maximum(np.ceil((hi - lo) / spacing - 1e-9).astype(np.int64), 1)
    total = int(np.prod(counts))
    if total > max_candidates:
        raise ValueError(
            f"sample_volume: spacing {spacing} m gives {total} lattice points over the bounds of {_describe(shape)}, "
            f"more than max_candidates={max_candidates}; use a larger spacing"
        )
    start = 0.5 * (lo + hi) - 0.5 * (counts - 1) * spacing
    kept = []
    for first in range(0, total, CHUNK_POINTS):
        flat = np.arange(first, min(first + CHUNK_POINTS, total))
        points = _lattice_points(start, spacing, counts, flat)
        points += rng.uniform(-jitter * spacing, jitter * spacing, size=points.shape)
        kept.append(points[shape.sdf(points) < 0.0])
    result = np.concatenate(kept).astype(np.float32)
    if len(result) == 0:
        raise ValueError(
            f"sample_volume: {_describe(shape)} yields no points at spacing {spacing} m; "
            f"use a smaller spacing (below its thinnest part)"
        )
    return result


def grid_sdf(shape: Shape, origin, dx: float, shape_n) -> tuple[np.ndarray, np.ndarray]:
    """Signed distance and outward unit normal of ``shape`` at grid nodes ``origin + dx * (i, j, k)``.

    ``origin`` is the world position (metres) of node (0, 0, 0), ``dx`` the
    node spacing (metres), ``shape_n = (nx, ny, nz)`` the node counts. Returns
    ``sdf`` (nx,ny,nz) float32 and ``normal`` (nx,ny,nz,3) float32, the
    normalised central-difference gradient of the sdf with half-step
    ``1e-3 * dx`` (the gradient at the node itself, i.e. the direction away
    from the nearest surface point; zero where the gradient vanishes). This is
    the layout the MPM solver's ``collider_sdf_m`` / ``collider_normal`` expect.
    """
    origin = np.asarray(origin, dtype=np.float64)
    if origin.shape != (3,) or not np.all(np.isfinite(origin)):
        raise ValueError(f"grid_sdf: origin must be 3 finite numbers (metres), got {origin!r}")
    dx = float(dx)
    if not math.isfinite(dx) or dx <= 0.0:
        raise ValueError(f"grid_sdf: dx must be a finite number > 0 metres, got {dx!r}")
    counts = np.asarray(shape_n)
    if counts.shape != (3,) or np.any(counts != np.round(counts)) or np.any(counts < 1):
        raise ValueError(f"grid_sdf: shape_n must be 3 positive integers, got {shape_n!r}")
    counts = counts.astype(np.int64)
    total = int(np.prod(counts))
    sdf = np.empty(total, dtype=np.float32)
    normal = np.empty((total, 3), dtype=np.float32)
    for first in range(0, total, CHUNK_POINTS):
        flat = np.arange(first, min(first + CHUNK_POINTS, total))
        points = _lattice_points(origin, dx, counts, flat)
        sdf[flat] = shape.sdf(points)
        normal[flat] = shape.sdf_gradient(points, step=NORMAL_STEP_CELLS * dx)
    shape3 = tuple(int(c) for c in counts)
    return sdf.reshape(shape3), normal.reshape(shape3 + (3,))
