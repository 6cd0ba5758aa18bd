"""Bouncing balls: elastic balls (E = 1e5 Pa, nu = 0.5) dropped into a static glass fish bowl.

PhysGaia's ``bouncing_balls`` (MPM, 360-degree rig). The balls enter through the bowl's
opening off-centre, rebound off its curved wall and off each other. The bowl's neck (opening
0.27 m above its centre, 0.24 m wide in radius) keeps them in: with a wider opening (0.18 m up,
0.31 m radius) the near-elastic top ball, rebounding off the pile at reference resolution, was
thrown sideways over the rim and out of the simulated domain. nu = 0.5 is exactly
incompressible; the solver's volumetric penalty uses nu capped at 0.49 (see
``physgaia_env.solvers.mpm``). Action: an extra acceleration of the first ball.
"""

from __future__ import annotations

import math

from ..config import SceneConfig
from ..geometry import BowlShell, Sphere, Transformed
from ..materials import ElasticMaterial
from ..render.camera import CameraRig
from ..scene import Body, BodyForce, Collider, Scene
from ._common import ground, three_point_lights

COLORS = ((0.90, 0.20, 0.15), (0.15, 0.45, 0.90), (0.98, 0.80, 0.15), (0.20, 0.70, 0.30), (0.85, 0.35, 0.75), (0.98, 0.55, 0.15))


def default_config() -> SceneConfig:
    return SceneConfig(
        "BouncingBalls",
        n_balls=5,
        ball_radius_m=0.07,
        bowl_radius_m=0.36,
        bowl_thickness_m=0.04,
        bowl_opening_height_m=0.27,
        lowest_drop_height_m=0.71,  # the lowest ball clears the rim (0.63 m)
        height_step_m=0.12,
        duration_s=5.0,
        bowl_friction=0.2,
    )


def build(config: SceneConfig) -> Scene:
    if not 1 <= config.n_balls <= len(COLORS):
        raise ValueError(f"BouncingBalls n_balls must be in [1, {len(COLORS)}], got {config.n_balls}")
    bowl_centre = (0.0, config.bowl_radius_m, 0.0)
    rim_radius = math.sqrt(max(config.bowl_radius_m**2 - config.bowl_opening_height_m**2, 0.0))
    offset = 0.45 * (rim_radius - config.ball_radius_m - config.bowl_thickness_m)
    bodies = []
    for i in range(config.n_balls):
        angle = 2.0 * math.pi * i / config.n_balls
        centre = (offset * math.cos(angle), config.lowest_drop_height_m + i * config.height_step_m, offset * math.sin(angle))
        bodies.append(Body(f"ball_{i}", Transformed(Sphere(config.ball_radius_m), centre), "ball", color=COLORS[i]))
    bowl = Collider(
        "fishbowl",
        Transformed(BowlShell(config.bowl_radius_m, config.bowl_thickness_m, config.bowl_opening_height_m), bowl_centre),
        friction=config.bowl_friction,
        color=(0.75, 0.88, 0.95),
        opacity=0.3,
    )
    top = config.lowest_drop_height_m + config.n_balls * config.height_step_m + config.ball_radius_m
    target = (0.0, 0.35, 0.0)
    half = config.bowl_radius_m + 0.08
    return Scene(
        name="BouncingBalls",
        materials={"ball": ElasticMaterial(youngs_modulus_pa=1.0e5, poissons_ratio=0.5, density_kg_m3=1000.0)},
        bodies=tuple(bodies),
        colliders=(ground(), bowl),
        actuators=(BodyForce("push_ball_0", "ball_0"),),
        camera_rig=CameraRig(target=target, radius_m=1.6, height_m=1.1, fov_y_deg=40.0, coverage="360"),
        lights=three_point_lights(target, 1.6),
        domain_lo_m=(-half, -0.02, -half),
        domain_hi_m=(half, top + 0.05, half),
        duration_s=config.duration_s,
        description=__doc__.splitlines()[0],
    )
