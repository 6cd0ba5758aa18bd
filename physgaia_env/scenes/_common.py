"""Pieces every PhysGaia scene shares: the ground, the light rig, colours."""

from __future__ import annotations

import math

from ..geometry import Box, Cylinder, HalfSpace, Sphere, Transformed, Union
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


def wall(distance_m: float) -> Collider:
    """The wall z = -distance_m behind a 180-degree scene (the renderer draws it as a plane)."""
    return Collider("wall", HalfSpace((0.0, 0.0, 1.0), -distance_m), friction=0.3, color=(0.72, 0.70, 0.66))


#: A flag's pole edge sits this far from the pole's axis (pole radius + clearance).
POLE_CLEARANCE_M = 0.035


def flag_pole(name: str, x_m: float, height_m: float, z_m: float = 0.0, radius_m: float = 0.025) -> Collider:
    """A vertical pole standing on the ground at (x, z), with a ball on top."""
    shaft = Transformed(Cylinder(radius_m, height_m / 2), (x_m, height_m / 2, z_m))
    finial = Transformed(Sphere(1.8 * radius_m), (x_m, height_m + radius_m, z_m))
    return Collider(name, Union(shaft, finial), friction=0.5, color=(0.55, 0.55, 0.58))


def flag_pin_region(x_m: float, low_m: float, high_m: float, z_m: float = 0.0, reach_m: float = 0.01) -> Transformed:
    """Where a flag is held: a thin vertical box along the pole's line at (x, z), from low to high."""
    return Transformed(Box((reach_m, (high_m - low_m) / 2 + reach_m, reach_m + 0.05)), (x_m, (low_m + high_m) / 2, z_m))


def horizontal_wind(speed_m_s: float, direction_deg: float) -> tuple[float, float, float]:
    """A wind velocity parallel to the ground: `speed_m_s` at `direction_deg` from +x towards +z."""
    angle = math.radians(direction_deg)
    return (speed_m_s * math.cos(angle), 0.0, speed_m_s * math.sin(angle))
