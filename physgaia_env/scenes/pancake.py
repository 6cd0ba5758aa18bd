"""Pancake: viscous honey (E = 2.5e5 Pa, nu = 0.1, viscosity 0.125 Pa s) poured on a pancake stack.

PhysGaia's ``pancake`` (MPM, 360-degree rig). A stack of chunky pancakes (elastoplastic,
E = 8e4 Pa, nu = 0.23) rests on a plate; a column of honey falls onto its centre as a pour and
spreads over the top and down the sides. Honey is a weakly compressible Newtonian fluid (bulk
modulus from E and nu, shear from the viscosity), pancakes dent and sag permanently beyond a
small strain. The paper grids this scene finely (0.002 vs 0.025 default) for thin sheets; our
domain is small for the same reason. Action: an extra acceleration of the honey.
"""

from __future__ import annotations

from ..config import SceneConfig
from ..geometry import Cylinder, Transformed
from ..materials import ChunkyMaterial, ViscousMaterial
from ..render.camera import CameraRig
from ..scene import Body, BodyForce, Collider, Scene
from ._common import ground, three_point_lights

PANCAKE_COLORS = ((0.82, 0.58, 0.30), (0.78, 0.53, 0.26), (0.85, 0.62, 0.33), (0.80, 0.56, 0.28), (0.83, 0.60, 0.31))


def default_config() -> SceneConfig:
    return SceneConfig(
        "Pancake",
        n_pancakes=4,
        pancake_radius_m=0.085,
        pancake_thickness_m=0.018,
        plate_radius_m=0.13,
        plate_thickness_m=0.008,
        honey_radius_m=0.02,
        honey_length_m=0.2,
        honey_gap_m=0.04,
        honey_speed_m_s=0.25,
        duration_s=5.0,
    )


def build(config: SceneConfig) -> Scene:
    if not 1 <= config.n_pancakes <= len(PANCAKE_COLORS):
        raise ValueError(f"Pancake n_pancakes must be in [1, {len(PANCAKE_COLORS)}], got {config.n_pancakes}")
    half_t = config.pancake_thickness_m / 2
    y = config.plate_thickness_m + 0.001
    bodies = []
    for i in range(config.n_pancakes):
        shift = 0.006 * ((-1) ** i)
        centre = (shift, y + half_t, -0.5 * shift)
        bodies.append(
            Body(
                f"pancake_{i}",
                Transformed(Cylinder(config.pancake_radius_m, half_t, rounding=0.6 * half_t), centre),
                "pancake",
                color=PANCAKE_COLORS[i],
            )
        )
        y += config.pancake_thickness_m + 0.001
    honey_bottom = y + config.honey_gap_m
    honey_centre = (0.0, honey_bottom + config.honey_length_m / 2, 0.0)
    bodies.append(
        Body(
            "honey",
            Transformed(Cylinder(config.honey_radius_m, config.honey_length_m / 2, rounding=0.9 * config.honey_radius_m), honey_centre),
            "honey",
            color=(0.95, 0.66, 0.08),
            initial_velocity_m_s=(0.0, -config.honey_speed_m_s, 0.0),
        )
    )
    plate = Collider(
        "plate",
        Transformed(Cylinder(config.plate_radius_m, config.plate_thickness_m / 2), (0.0, config.plate_thickness_m / 2, 0.0)),
        friction=0.8,
        color=(0.96, 0.96, 0.94),
    )
    top = honey_bottom + config.honey_length_m
    half = config.plate_radius_m + 0.04
    target = (0.0, 0.06, 0.0)
    return Scene(
        name="Pancake",
        materials={
            "honey": ViscousMaterial(
                youngs_modulus_pa=2.5e5, poissons_ratio=0.1, shear_viscosity_pa_s=0.125, density_kg_m3=1400.0
            ),
            "pancake": ChunkyMaterial(youngs_modulus_pa=8.0e4, poissons_ratio=0.23, density_kg_m3=600.0),
        },
        bodies=tuple(bodies),
        colliders=(ground(), plate),
        actuators=(BodyForce("push_honey", "honey", max_accel_m_s2=10.0),),
        camera_rig=CameraRig(target=target, radius_m=0.6, height_m=0.38, fov_y_deg=40.0, coverage="360", height_amplitude_m=0.08),
        lights=three_point_lights(target, 0.6),
        domain_lo_m=(-half, -0.01, -half),
        domain_hi_m=(half, top + 0.03, half),
        duration_s=config.duration_s,
        description=__doc__.splitlines()[0],
    )
