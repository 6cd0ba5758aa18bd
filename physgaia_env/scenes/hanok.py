"""Hanok: a viscous snow-like liquid pouring onto a Korean hanok house, sliding down its curved
tiled roof and dripping off the upturned eaves.

PhysGaia's ``hanok`` (FLIP, 360-degree rig, static colliders): density 1000 kg/m^3 and the
paper's viscosity 10, which is Houdini's kinematic viscosity, so 10 m^2/s here (a very thick
liquid, 1e4 Pa s: implicit viscosity, `solvers.viscosity`). Two pours above the roof's front and
back slopes (`Jet`s) run for `pour_seconds`; the liquid creeps down the roof and off its eaves onto
the ground. The house (`geometry.hanok`) is drawn part by part (platform, columns, walls, doors,
beams, tiles, ridges). The ground lies inside the liquid's grid, so the liquid sticks to it
(no-slip) rather than to a free-slip domain wall. Actions: the pours' rate (`JetControl`) and a
push on the liquid.
"""

from __future__ import annotations

from ..config import SceneConfig
from ..geometry.hanok import HANOK_COLORS, hanok
from ..materials import LiquidMaterial
from ..render.camera import CameraRig
from ..scene import BodyForce, Collider, Jet, JetControl, Liquid, Scene
from ._common import ground, three_point_lights


def default_config() -> SceneConfig:
    return SceneConfig(
        "Hanok",
        house_width_m=2.0,
        density_kg_m3=1000.0,
        kinematic_viscosity_m2_s=10.0,
        pour_height_m=0.45,
        pour_radius_m=0.12,
        pour_speed_m_s=1.2,
        pour_seconds=3.0,
        pour_offset_m=0.35,
        push_max_m_s2=5.0,
        duration_s=5.0,
    )


def build(config: SceneConfig) -> Scene:
    house = hanok(config.house_width_m)
    k = config.house_width_m / 2.0
    ridge = 1.47 * k
    jets = tuple(
        Jet(centre_m=(0.0, ridge + config.pour_height_m, side * config.pour_offset_m * k), direction=(0.0, -1.0, 0.0),
            radius_m=config.pour_radius_m, speed_m_s=config.pour_speed_m_s, stop_s=config.pour_seconds)
        for side in (-1.0, 1.0)
    )
    parts = tuple(Collider(name, shape, friction=0.5, color=HANOK_COLORS[name]) for name, shape in house.parts.items())
    half_x, half_z = 1.3 * k, 1.0 * k
    target = (0.0, 0.8 * k, 0.0)
    return Scene(
        name="Hanok",
        materials={"snow": LiquidMaterial(config.density_kg_m3, config.kinematic_viscosity_m2_s)},
        bodies=(Liquid("snow", "snow", jets=jets, color=(0.93, 0.95, 0.98), turbidity_per_m=80.0),),
        colliders=(ground(), *parts),
        actuators=(JetControl("pour", "snow"), BodyForce("push", "snow", config.push_max_m_s2)),
        camera_rig=CameraRig(target=target, radius_m=4.2 * k, height_m=2.0 * k, fov_y_deg=40.0, coverage="360"),
        lights=three_point_lights(target, 3.5 * k),
        domain_lo_m=(-half_x, -0.1, -half_z),
        domain_hi_m=(half_x, ridge + config.pour_height_m + 0.1, half_z),
        duration_s=config.duration_s,
        description=__doc__.splitlines()[0],
    )
