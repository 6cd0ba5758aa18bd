"""Kinematic forecasting baselines: extrapolate each particle's own past, with no physics.

They need particles in the context (``state-context``) and predict the given particles, in
order, by a polynomial through the last context frames (Newton's backward differences, with
``h`` = 1, 2, ... frames after the last context frame ``x_0``)::

    static                 x_h = x_0
    constant velocity      x_h = x_0 + h (x_0 - x_-1)                         exact for x linear in t
    constant acceleration  x_h = x_0 + h (x_0 - x_-1) + h (h+1)/2 (x_0 - 2 x_-1 + x_-2)
                                                                             exact for x quadratic in t

Constant acceleration is exact for free fall and wrong at the first contact: the gap between
these rows and a learned simulator is what the contact and material physics is worth.

In a growing point set (``context.alive``) they predict the points alive at the last context
frame, each with the highest order its own history allows (a point born in the last context
frame is extrapolated statically, one born a frame earlier with constant velocity).
"""

from __future__ import annotations

import numpy as np

from ..forecasting import ForecastContext


def _context_positions(context: ForecastContext, needed: int, name: str) -> np.ndarray:
    if context.positions_m is None:
        raise ValueError(f"the {name} baseline extrapolates particles: use a protocol that gives them (state-context)")
    if len(context.positions_m) < needed:
        raise ValueError(f"the {name} baseline needs at least {needed} context frames, got {len(context.positions_m)}")
    return context.positions_m.astype(np.float64)


class KinematicForecaster:
    """Polynomial extrapolation of order 0 (static), 1 (constant velocity) or 2 (constant acceleration)."""

    NAMES = {0: "static", 1: "constant-velocity", 2: "constant-acceleration"}

    def __init__(self, order: int):
        if order not in self.NAMES:
            raise ValueError(f"order must be 0, 1 or 2, got {order!r}")
        self.order = order
        self.name = self.NAMES[order]

    def predict(self, context: ForecastContext) -> np.ndarray:
        x = _context_positions(context, self.order + 1, self.name)
        alive = None
        if context.alive is not None:
            rows = np.flatnonzero(context.alive[-1])
            if not len(rows):
                raise ValueError(f"the {self.name} baseline extrapolates particles, and none exists at the last context frame")
            x, alive = x[:, rows], context.alive[:, rows]
        h = np.arange(1, context.horizon_frames + 1, dtype=np.float64)[:, None, None]
        pred = np.broadcast_to(x[-1], (len(h),) + x.shape[1:]).copy()
        if self.order >= 1:
            pred += h * _where_born(alive, 2, x[-1] - x[-2])
        if self.order >= 2:
            pred += h * (h + 1) / 2 * _where_born(alive, 3, x[-1] - 2 * x[-2] + x[-3])
        return pred.astype(np.float32)


def _where_born(alive: np.ndarray | None, frames: int, term: np.ndarray) -> np.ndarray:
    """`term` (P, 3) for the points alive over the last `frames` context frames, 0 for younger ones."""
    if alive is None:
        return term
    return np.where(alive[-frames:].all(axis=0)[:, None], term, 0.0)


def static() -> KinematicForecaster:
    return KinematicForecaster(0)


def constant_velocity() -> KinematicForecaster:
    return KinematicForecaster(1)


def constant_acceleration() -> KinematicForecaster:
    return KinematicForecaster(2)
