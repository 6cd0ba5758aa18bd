"""SingleFlag: one flag on a pole, fluttering in a gusty wind, in front of a wall.

PhysGaia's ``pinned_flag`` (Vellum, 180-degree rig: a wall behind, 2 training cameras): a
rectangular flag pinned along its pole edge, driven by wind only. Cloth parameters from the
paper's Vellum table (stretch 1e10 N, damping 1e-3; bend 1e-4 N m, damping 1e-2). Action: a
change of the mean wind along x and z (`WindControl`, up to `wind_control_m_s`).
"""

from __future__ import annotations

from ..config import SceneConfig
from ..materials import ClothMaterial
from ..render.camera import CameraRig
from ..scene import Cloth, Scene, SheetMesh, Wind, WindControl
from ._common import POLE_CLEARANCE_M, flag_pin_region, flag_pole, ground, horizontal_wind, three_point_lights, wall


def default_config() -> SceneConfig:
    return SceneConfig(
        "SingleFlag",
        flag_length_m=1.2,
        flag_height_m=0.8,
        pole_height_m=2.0,
        wind_speed_m_s=6.0,
        wind_direction_deg=-15.0,
        gust_fraction=0.35,
        wind_control_m_s=5.0,
        wall_distance_m=0.9,
        duration_s=5.0,
    )


def build(config: SceneConfig) -> Scene:
    pole_x = -0.6
    edge_x = pole_x + POLE_CLEARANCE_M  # the flag's pole edge, just outside the pole
    top = config.pole_height_m - 0.05
    flag = Cloth(
        "flag",
        SheetMesh((edge_x, top, 0.0), config.flag_length_m, config.flag_height_m, (1.0, 0.0, 0.0), (0.0, -1.0, 0.0)),
        "flag",
        color=(0.78, 0.12, 0.14),
        pin_region=flag_pin_region(edge_x, top - config.flag_height_m, top),
    )
    target = (pole_x + 0.55 * config.flag_length_m, top - 0.6 * config.flag_height_m, 0.0)
    return Scene(
        name="SingleFlag",
        materials={"flag": ClothMaterial()},
        bodies=(flag,),
        colliders=(ground(), wall(config.wall_distance_m), flag_pole("pole", pole_x, config.pole_height_m)),
        actuators=(WindControl("wind", config.wind_control_m_s),),
        camera_rig=CameraRig(target=target, radius_m=3.2, height_m=1.5, fov_y_deg=40.0, coverage="180"),
        lights=three_point_lights(target, 2.5),
        domain_lo_m=(pole_x - 1.5, 0.0, -config.wall_distance_m),
        domain_hi_m=(pole_x + 2.5 * config.flag_length_m, config.pole_height_m + 0.5, 2.0),
        wind=Wind(horizontal_wind(config.wind_speed_m_s, config.wind_direction_deg), gust_fraction=config.gust_fraction),
        duration_s=config.duration_s,
        description=__doc__.splitlines()[0],
    )

