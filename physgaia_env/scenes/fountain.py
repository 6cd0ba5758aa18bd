"""Ice: water shooting from a tiered fountain, filling its upper bowl and spilling over its rim
onto blocks of ice standing in the basin below.

PhysGaia's ``fountain`` (FLIP, 360-degree rig, static colliders): water 1000 kg/m^3, inviscid.
The fountain (`geometry.fountain`) is a basin with water in it, a pedestal, an upper bowl and a
finial whose top is the nozzle: a `Jet` shooting up at `jet_speed_m_s`; the jet falls back into
the upper bowl, which overflows all round and pours onto fixed ice blocks and into the basin.
The jet's particles are born with persistent ids (the liquid's rows grow: `Snapshot.alive`).
Actions: the jet's rate (`JetControl`) and a push on the water.
"""

from __future__ import annotations

import numpy as np

from ..config import SceneConfig
from ..geometry import Box, Cylinder, Transformed, rotation_from_euler_deg
from ..geometry.fountain import FOUNTAIN_COLOR, fountain
from ..materials import LiquidMaterial
from ..render.camera import CameraRig
from ..scene import BodyForce, Collider, Jet, JetControl, Liquid, Scene
from ._common import ground, three_point_lights


def default_config() -> SceneConfig:
    return SceneConfig(
        "Ice",
        basin_radius_m=0.9,
        basin_water_depth_m=0.12,
        jet_radius_m=0.05,
        jet_speed_m_s=2.5,
        n_ice_blocks=3,
        ice_block_size_m=0.16,
        push_max_m_s2=5.0,
        duration_s=5.0,
    )


def build(config: SceneConfig) -> Scene:
    shape, info = fountain(config.basin_radius_m)
    floor = info["basin_floor_m"]
    inner = info["basin_inner_radius_m"]
    water = Transformed(Cylinder(inner, config.basin_water_depth_m / 2), (0.0, floor + config.basin_water_depth_m / 2, 0.0))
    jet = Jet(centre_m=tuple(info["nozzle_m"]), direction=tuple(info["nozzle_direction"]), radius_m=config.jet_radius_m,
              speed_m_s=config.jet_speed_m_s)
    ring = 0.5 * (info["upper_bowl_inner_radius_m"] + inner)  # under the overflowing rim
    size = config.ice_block_size_m
    blocks = []
    for i in range(config.n_ice_blocks):
        angle = 2.0 * np.pi * i / config.n_ice_blocks + 0.4
        blocks.append(Transformed(Box((size / 2, size / 2, size / 2), rounding=0.15 * size),
                                  (ring * np.cos(angle), floor + 0.35 * size, ring * np.sin(angle)),
                                  rotation_from_euler_deg(12.0 * i, 25.0 + 40.0 * i, -8.0 * i)))
    ice = tuple(Collider(f"ice_{i}", b, friction=0.05, color=(0.78, 0.88, 0.96), opacity=0.8) for i, b in enumerate(blocks))
    half = config.basin_radius_m + 0.05
    top = info["nozzle_m"][1] + config.jet_speed_m_s**2 / (2 * 9.81) + 0.15
    target = (0.0, 0.55, 0.0)
    return Scene(
        name="Ice",
        materials={"water": LiquidMaterial(density_kg_m3=1000.0)},
        bodies=(Liquid("water", "water", shape=water, jets=(jet,), color=(0.45, 0.65, 0.85)),),
        colliders=(ground(), Collider("fountain", shape, friction=0.4, color=FOUNTAIN_COLOR), *ice),
        actuators=(JetControl("jet", "water"), BodyForce("push", "water", config.push_max_m_s2)),
        camera_rig=CameraRig(target=target, radius_m=3.0, height_m=1.6, fov_y_deg=40.0, coverage="360"),
        lights=three_point_lights(target, 2.5),
        domain_lo_m=(-half, 0.0, -half),
        domain_hi_m=(half, top, half),
        duration_s=config.duration_s,
        description=__doc__.splitlines()[0],
    )
