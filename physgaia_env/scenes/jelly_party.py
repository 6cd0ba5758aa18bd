"""Jelly party: several elastic jellies (E = 8e4 Pa, nu = 0.45) fall, bounce and pile up.

PhysGaia's ``falling_jelly`` (MPM, 360-degree rig). Jellies alternate between rounded cubes and
moulded cylinders in fruit colours, slightly tilted, released in layers: three side by side just
above the floor, three more above them turned by 60 degrees (each over a gap of the layer below),
then single jellies on top. The layers fall, land on each other and settle into a two-layer pile
(checked at the draft and default presets). Released as one tall column, or from much higher,
soft jellies topple or bounce apart and end side by side on the floor instead. Action: an extra
acceleration of the first jelly (`BodyForce`).
"""

from __future__ import annotations

import math

from ..config import SceneConfig
from ..geometry import Box, Cylinder, Transformed, rotation_from_euler_deg
from ..materials import ElasticMaterial
from ..render.camera import CameraRig
from ..scene import Body, BodyForce, Scene
from ._common import ground, three_point_lights

#: The paper lists no viscosity for the jelly; gelatin is strongly damped, and a little Kelvin-Voigt
#: shear viscosity lets the jellies settle into a pile instead of bouncing apart. At every preset
#: its explicit step limit rho dx^2 / (6 eta) stays above the elastic CFL step, so it costs no
#: substeps. Override with 0 for the paper's purely elastic model:
#: ``params={"jelly": {"shear_viscosity_pa_s": 0.0}}``.
JELLY_VISCOSITY_PA_S = 20.0

COLORS = (
    (0.86, 0.12, 0.16),  # strawberry
    (0.35, 0.78, 0.18),  # lime
    (0.98, 0.55, 0.10),  # orange
    (0.50, 0.22, 0.68),  # grape
    (0.98, 0.85, 0.18),  # lemon
    (0.15, 0.55, 0.90),  # blueberry
    (0.95, 0.45, 0.65),  # raspberry
    (0.20, 0.75, 0.70),  # mint
)


#: Jellies per release layer, bottom up (their sum is the most jellies a scene can have).
LAYERS = (3, 3, 1, 1)


def default_config() -> SceneConfig:
    return SceneConfig(
        "JellyParty",
        n_jellies=6,
        jelly_size_m=0.14,
        lowest_drop_height_m=0.06,  # gap under the bottom layer
        layer_gap_m=0.08,  # gap between consecutive layers at release
        base_radius_m=0.09,  # distance of the bottom layer's jellies from the vertical axis
        duration_s=5.0,
    )


def release_centres(config: SceneConfig) -> list[tuple[float, float, float]]:
    """Centre of each jelly at release, layer by layer (see `LAYERS`)."""
    size = config.jelly_size_m
    centres = []
    for layer, count in enumerate(LAYERS):
        # three around the axis (the second three over the gaps of the first), single ones on it
        radius = 0.0 if count == 1 else config.base_radius_m * (1.0 if layer == 0 else 0.6)
        y = config.lowest_drop_height_m + size / 2 + layer * (size + config.layer_gap_m)
        for k in range(count):
            angle = 2.0 * math.pi * k / count + layer * math.pi / 3
            centres.append((radius * math.cos(angle), y, radius * math.sin(angle)))
    return centres[: config.n_jellies]


def build(config: SceneConfig) -> Scene:
    if not 1 <= config.n_jellies <= sum(LAYERS):
        raise ValueError(f"JellyParty n_jellies must be in [1, {sum(LAYERS)}], got {config.n_jellies}")
    size = config.jelly_size_m
    bodies = []
    for i, centre in enumerate(release_centres(config)):
        if i % 2 == 0:
            local = Box((size / 2, size / 2, size / 2), rounding=0.2 * size)
        else:
            local = Cylinder(0.5 * size, 0.45 * size, rounding=0.15 * size)
        # a few degrees of tilt so the pile is irregular, and a yaw per jelly
        rotation = rotation_from_euler_deg(x_deg=7.0 * (i % 3 - 1), y_deg=29.0 * i, z_deg=5.0 * (2 * (i % 2) - 1))
        bodies.append(Body(f"jelly_{i}", Transformed(local, centre, rotation), "jelly", color=COLORS[i]))
    top = max(c[1] for c in release_centres(config)) + size
    target = (0.0, 0.2, 0.0)
    return Scene(
        name="JellyParty",
        materials={
            "jelly": ElasticMaterial(
                youngs_modulus_pa=8.0e4, poissons_ratio=0.45, density_kg_m3=1000.0, shear_viscosity_pa_s=JELLY_VISCOSITY_PA_S
            ),
        },
        bodies=tuple(bodies),
        colliders=(ground(),),
        actuators=(BodyForce("push_jelly_0", "jelly_0"),),
        camera_rig=CameraRig(target=target, radius_m=1.25, height_m=0.6, fov_y_deg=40.0, coverage="360"),
        lights=three_point_lights(target, 1.5),
        domain_lo_m=(-0.55, -0.02, -0.55),
        domain_hi_m=(0.55, max(1.2, top + 0.05), 0.55),
        duration_s=config.duration_s,
        description=__doc__.splitlines()[0],
    )
