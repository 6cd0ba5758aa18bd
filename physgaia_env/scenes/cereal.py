"""Cereal: cereal loops falling into a bowl of water, sinking slowly after their splash and drifting.

PhysGaia's ``torus_falling_into_water`` (FLIP, 360-degree rig): water 1000 kg/m^3 and cereal of
the same density (the paper's numbers: neutrally buoyant, so the loops sink slowly after their
splash and drift with the water). Each loop is a MuJoCo rigid torus (a ring of capsules for
contact, so its hole stays open; `solvers.rigid`) inside the liquid's pressure solve: two-way.
The bowl is a static `BowlShell` (tiled boxes for MuJoCo). The loops are dropped from staggered
heights with tilts drawn from `layout_seed` (fixed, like the scene's geometry).
Actions: a push on the first loop (`BodyForce`) and a push on the water (a slosh).
"""

from __future__ import annotations

import numpy as np

from ..config import SceneConfig
from ..geometry import BowlShell, HalfSpace, Intersection, Sphere, Torus, Transformed, rotation_from_euler_deg
from ..materials import LiquidMaterial, RigidMaterial
from ..render.camera import CameraRig
from ..scene import BodyForce, Collider, Liquid, RigidBody, Scene
from ._common import ground, three_point_lights

CEREAL_COLORS = ((0.93, 0.72, 0.30), (0.85, 0.45, 0.20), (0.92, 0.85, 0.55), (0.75, 0.30, 0.25))


def default_config() -> SceneConfig:
    return SceneConfig(
        "Cereal",
        bowl_radius_m=0.3,
        bowl_thickness_m=0.06,
        bowl_opening_height_m=0.15,
        water_level_above_centre_m=0.06,
        water_density_kg_m3=1000.0,
        cereal_density_kg_m3=1000.0,
        n_loops=6,
        loop_major_radius_m=0.05,
        loop_minor_radius_m=0.02,
        lowest_drop_m=0.08,
        drop_spacing_m=0.06,
        layout_seed=5,
        push_max_m_s2=10.0,
        slosh_max_m_s2=5.0,
        duration_s=5.0,
    )


def build(config: SceneConfig) -> Scene:
    radius = config.bowl_radius_m
    centre = np.array([0.0, radius, 0.0])
    level = centre[1] + config.water_level_above_centre_m
    inner = radius - config.bowl_thickness_m
    bowl = Collider("bowl", Transformed(BowlShell(radius, config.bowl_thickness_m, config.bowl_opening_height_m),
                                        tuple(centre)), friction=0.3, color=(0.92, 0.92, 0.95))
    water = Intersection(Transformed(Sphere(inner), tuple(centre)), HalfSpace((0.0, 1.0, 0.0), level))
    rng = np.random.default_rng(config.layout_seed)
    reach = 0.6 * inner
    loops = []
    for i in range(config.n_loops):
        angle = 2.0 * np.pi * i / config.n_loops + rng.uniform(-0.3, 0.3)
        r = reach * np.sqrt(rng.uniform(0.1, 1.0))
        position = (r * np.cos(angle), level + config.lowest_drop_m + i * config.drop_spacing_m, r * np.sin(angle))
        tilt = rotation_from_euler_deg(rng.uniform(-60, 60), rng.uniform(0, 180), rng.uniform(-60, 60))
        shape = Transformed(Torus(config.loop_major_radius_m, config.loop_minor_radius_m), position, tilt)
        loops.append(RigidBody(f"loop_{i}", shape, "cereal", color=CEREAL_COLORS[i % len(CEREAL_COLORS)]))
    top = level + config.lowest_drop_m + config.n_loops * config.drop_spacing_m + 0.08
    half = radius + 0.02
    target = (0.0, level - 0.05, 0.0)
    return Scene(
        name="Cereal",
        materials={
            "water": LiquidMaterial(density_kg_m3=config.water_density_kg_m3),
            "cereal": RigidMaterial(density_kg_m3=config.cereal_density_kg_m3, friction=0.4),
        },
        bodies=(Liquid("water", "water", shape=water, color=(0.55, 0.72, 0.85)), *loops),
        colliders=(ground(), bowl),
        actuators=(BodyForce("push", "loop_0", config.push_max_m_s2), BodyForce("slosh", "water", config.slosh_max_m_s2)),
        camera_rig=CameraRig(target=target, radius_m=1.3, height_m=1.0, fov_y_deg=40.0, coverage="360"),
        lights=three_point_lights(target, 1.6),
        domain_lo_m=(-half, 0.0, -half),
        domain_hi_m=(half, top, half),
        duration_s=config.duration_s,
        description=__doc__.splitlines()[0],
    )
