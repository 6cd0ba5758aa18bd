"""A tiered stone fountain for the PhysGaia "Ice" scene (water from a fountain spilling onto fixed objects).

``fountain(basin_radius_m)`` builds, as one static collider, a round basin (a floor and a ring
wall with a rounded rim); on its floor a baluster pedestal (plinth, shaft, collar); on the
pedestal a wide, shallow upper bowl (a spherical cap shell with a rounded rim) that the jet fills
and that overflows all round into the basin; and in the upper bowl a finial column whose top is
the nozzle. It returns the shape and a dict of the numbers a scene needs to place a ``Jet`` and
the water (see ``fountain``).

Frame: the fountain stands on the ground y = 0, its axis the y axis. Every length scales with
``basin_radius_m`` (0.9 m by default).

Shapes: the basin, the pedestal and the finial are ``Lathe`` solids (polygon profiles turned
about the axis: exact sdf, parametric watertight meshes), the upper bowl a ``BowlShell`` (exact),
joined by a ``CulledUnion`` (each point evaluates only the parts near it): about 0.3 s of CPU per
million points (measured on 2 shared, busy cores), and 0.3 s for ``grid_sdf`` on 64^3 nodes.

Thickness (FLIP leaks through walls thinner than two cells of its 2.5-5 cm grid): at the default
size the basin's wall is 12 cm thick and its floor 10 cm, the upper bowl's shell 10 cm, the
pedestal's shaft 20 cm and the finial 10 cm across: every wall the water touches is at least
10 cm thick. A smaller ``basin_radius_m`` thins them in proportion.
"""

from __future__ import annotations

import numpy as np

from physgaia_env.geometry import meshing
from physgaia_env.geometry.shapes import BowlShell, CulledUnion, Lathe, Shape, Transformed, _number

DESIGN_RADIUS_M = 0.9  # the lengths below are for a basin this wide (outer radius)
FOUNTAIN_COLOR = (0.72, 0.70, 0.66)  # weathered limestone, for rendering
RIM_SEGMENTS = 6  # straight pieces of each rounded rim of a Lathe profile

# design lengths (metres at DESIGN_RADIUS_M)
WALL = 0.12  # basin wall thickness
WALL_TOP = 0.4  # basin rim height
FLOOR = 0.1  # basin floor thickness
BOWL_RADIUS, BOWL_THICKNESS, BOWL_OPENING = 0.55, 0.1, -0.25  # the upper bowl's BowlShell
BOWL_BOTTOM = 0.7  # height of the upper bowl's underside at the axis
NOZZLE_RADIUS = 0.02  # the jet's nozzle, at the finial's top
FINIAL_TOP = 1.26


def _arc(centre_r: float, centre_y: float, radius: float, start: float, stop: float) -> np.ndarray:
    return meshing.arc(centre_r, centre_y, radius, start, stop, RIM_SEGMENTS)


def fountain(basin_radius_m: float = DESIGN_RADIUS_M) -> tuple[Shape, dict]:
    """The fountain of the module docstring and its numbers (metres, world frame).

    Returns ``(shape, info)``; ``info`` has ``nozzle_m`` (the centre of the nozzle's disc, just
    above the finial), ``nozzle_direction`` (straight up), ``nozzle_radius_m``,
    ``basin_inner_radius_m`` and ``basin_floor_m`` (the water's floor in the basin),
    ``basin_rim_m`` (the top of its wall), ``upper_bowl_inner_radius_m`` and
    ``upper_bowl_rim_m`` (where it overflows) and ``upper_bowl_floor_m``. At the default size: the
    nozzle is at 1.27 m, the basin holds water 0.78 m in radius from 0.1 m to 0.4 m, the upper bowl
    holds it from 0.8 m up to its rim (top at 1.05 m, 0.43 m from the axis, its outer edge at
    0.48 m), over which it overflows into the basin. Deterministic.
    """
    radius = _number("fountain", "basin_radius_m", basin_radius_m, positive=True)
    k = radius / DESIGN_RADIUS_M
    outer, inner = DESIGN_RADIUS_M, DESIGN_RADIUS_M - WALL
    half = 0.5 * WALL
    basin = np.concatenate([
        [[0.0, 0.0], [outer, 0.0], [outer, WALL_TOP - half]],
        _arc(outer - half, WALL_TOP - half, half, 0.0, np.pi)[1:-1],  # the rounded rim
        [[inner, WALL_TOP - half], [inner, FLOOR], [0.0, FLOOR]],
    ])
    pedestal = np.array([
        [0.0, FLOOR - 0.02], [0.2, FLOOR - 0.02], [0.2, 0.2], [0.14, 0.24], [0.1, 0.27],  # plinth
        [0.1, 0.6], [0.14, 0.63], [0.14, 0.67], [0.1, 0.69],  # shaft and collar
        [0.1, BOWL_BOTTOM + 0.05], [0.0, BOWL_BOTTOM + 0.05],  # up into the bowl's shell
    ])
    inner_bottom = BOWL_BOTTOM + BOWL_THICKNESS
    finial = np.array([
        [0.0, inner_bottom - 0.02], [0.05, inner_bottom - 0.02], [0.05, FINIAL_TOP - 0.05],
        [0.07, FINIAL_TOP - 0.03], [0.07, FINIAL_TOP], [0.0, FINIAL_TOP],
    ])
    bowl_centre = BOWL_BOTTOM + BOWL_RADIUS
    bowl = BowlShell(k * BOWL_RADIUS, k * BOWL_THICKNESS, k * BOWL_OPENING)
    shape = CulledUnion(
        Lathe(tuple(map(tuple, k * basin))),
        Lathe(tuple(map(tuple, k * pedestal))),
        Transformed(bowl, (0.0, k * bowl_centre, 0.0)),
        Lathe(tuple(map(tuple, k * finial))),
    )
    info = {
        "nozzle_m": (0.0, k * (FINIAL_TOP + 0.01), 0.0),
        "nozzle_direction": (0.0, 1.0, 0.0),
        "nozzle_radius_m": k * NOZZLE_RADIUS,
        "basin_inner_radius_m": k * inner,
        "basin_floor_m": k * FLOOR,
        "basin_rim_m": k * WALL_TOP,
        "upper_bowl_inner_radius_m": bowl.rim_radius - 0.5 * bowl.thickness,
        "upper_bowl_rim_m": k * (bowl_centre + BOWL_OPENING) + 0.5 * bowl.thickness,
        "upper_bowl_floor_m": k * inner_bottom,
    }
    return shape, info
