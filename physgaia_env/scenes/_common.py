"""Pieces every PhysGaia scene shares: the ground, the light rig, colours."""

from __future__ import annotations

from ..geometry import HalfSpace
from ..render.primitives import PointLight
from ..scene import Collider


def ground(friction: float = 0.6) -> Collider:
    """The floor y = 0 as a static collider (the renderer draws it as a checkered plane)."""
    return Collider("ground", HalfSpace((0.0, 1.0, 0.0), 0.0), friction=friction, color=(0.62, 0.62, 0.60))


def three_point_lights(target: tuple[float, float, float], distance_m: float) -> tuple[PointLight, ...]:
    """Key, fill and rim lights around `target`, scaled so the key gives unit irradiance there."""
    x, y, z = target
    d = distance_m
    return (
        PointLight((x + 0.6 * d, y + 1.0 * d, z + 0.8 * d), (1.0, 0.97, 0.92), intensity=1.6 * d * d),
        PointLight((x - 0.9 * d, y + 0.5 * d, z + 0.5 * d), (0.85, 0.9, 1.0), intensity=0.5 * d * d),
        PointLight((x - 0.2 * d, y + 0.8 * d, z - 1.0 * d), (1.0, 1.0, 1.0), intensity=0.35 * d * d),
    )
