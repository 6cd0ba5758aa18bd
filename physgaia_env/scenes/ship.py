"""Ship: a small steamboat floating and rocking in a pool of water, the two exchanging forces.

PhysGaia's ``ship`` (FLIP, 360-degree rig): water 800 kg/m^3 (inviscid) and a ship of 300 kg/m^3,
the paper's densities. The ship (`geometry.ship`, 1 m long) is a MuJoCo rigid body inside the
liquid's pressure solve (`solvers.flip`), so its buoyancy, rocking and the waves it makes come
from one coupled solve per substep. It starts heeled by `initial_heel_deg` and lifted
`initial_lift_m` above its Archimedes waterline, so it drops, rolls upright and rocks, sending
waves across the pool. The pool is the simulation domain (closed walls, drawn as a low rim).
Actions: a push on the ship (`BodyForce`) and a push on the water (a slosh).
"""

from __future__ import annotations

import numpy as np

from ..config import SceneConfig
from ..geometry import Box, Transformed, Union, rotation_from_euler_deg
from ..geometry.ship import SHIP_COLOR, ship
from ..materials import LiquidMaterial, RigidMaterial
from ..render.camera import CameraRig
from ..scene import BodyForce, Collider, Liquid, RigidBody, Scene
from ._common import ground, three_point_lights


def default_config() -> SceneConfig:
    return SceneConfig(
        "Ship",
        pool_length_m=2.6,
        pool_width_m=2.0,
        water_depth_m=0.5,
        ship_length_m=1.0,
        water_density_kg_m3=800.0,
        ship_density_kg_m3=300.0,
        initial_heel_deg=20.0,
        initial_lift_m=0.04,
        push_max_m_s2=10.0,
        slosh_max_m_s2=5.0,
        duration_s=5.0,
    )


def _rim(length: float, width: float, height: float) -> Collider:
    """The pool's rim just outside the water (drawn; the domain's walls hold the water)."""
    t = 0.05
    half_l, half_w = length / 2 + t, width / 2 + t
    parts = (
        Transformed(Box((half_l + t, height / 2, t)), (0.0, height / 2, half_w)),
        Transformed(Box((half_l + t, height / 2, t)), (0.0, height / 2, -half_w)),
        Transformed(Box((t, height / 2, half_w)), (half_l, height / 2, 0.0)),
        Transformed(Box((t, height / 2, half_w)), (-half_l, height / 2, 0.0)),
    )
    return Collider("pool", Union(*parts), friction=0.3, color=(0.72, 0.74, 0.76))


def _waterline(boat, density_ratio: float) -> float:
    """`Ship.waterline_y`, cached on disk like the sampled geometry (`layout_cache`): solving it
    imports scipy.optimize and integrates the hull a dozen times, 0.65 s of this scene's 0.9 s
    ``gym.make``."""
    from ..solvers.layout_cache import cached

    def accept(arrays):
        y = arrays.get("y")
        return float(y) if set(arrays) == {"y"} and y.shape == () and y.dtype == np.float64 else None

    return cached(("ship_waterline", boat, float(density_ratio)),
                  lambda: {"y": np.array(boat.waterline_y(density_ratio), np.float64)}, accept)


def build(config: SceneConfig) -> Scene:
    length, width, depth = config.pool_length_m, config.pool_width_m, config.water_depth_m
    boat = ship(config.ship_length_m)
    waterline = _waterline(boat, config.ship_density_kg_m3 / config.water_density_kg_m3)
    lift = depth - waterline + config.initial_lift_m  # the ship's frame origin (its deck) above the pool floor
    placed = Transformed(boat, (0.0, lift, 0.0), rotation_from_euler_deg(config.initial_heel_deg))
    water = Transformed(Box((length / 2 + 0.1, depth / 2, width / 2 + 0.1)), (0.0, depth / 2, 0.0))
    height = depth + 0.6 * config.ship_length_m + 0.2
    target = (0.0, depth, 0.0)
    return Scene(
        name="Ship",
        materials={
            "water": LiquidMaterial(density_kg_m3=config.water_density_kg_m3),
            "ship": RigidMaterial(density_kg_m3=config.ship_density_kg_m3, friction=0.3),
        },
        bodies=(Liquid("water", "water", shape=water, color=(0.25, 0.45, 0.7)),
                RigidBody("ship", placed, "ship", color=SHIP_COLOR)),
        colliders=(ground(), _rim(length, width, depth + 0.1)),
        actuators=(BodyForce("push", "ship", config.push_max_m_s2), BodyForce("slosh", "water", config.slosh_max_m_s2)),
        camera_rig=CameraRig(target=target, radius_m=3.2, height_m=1.8, fov_y_deg=40.0, coverage="360"),
        lights=three_point_lights(target, 3.0),
        domain_lo_m=(-length / 2, 0.0, -width / 2),
        domain_hi_m=(length / 2, height, width / 2),
        duration_s=config.duration_s,
        description=__doc__.splitlines()[0],
    )
