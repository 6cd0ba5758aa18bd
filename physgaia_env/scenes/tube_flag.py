"""Tube: a tube-shaped flag (a windsock) on a pole, inflated and swung by a gusty wind.

PhysGaia's ``tube_flag`` (Vellum, 180-degree rig with a wall, wind only): an open cloth tube
whose front ring is held on a frame at the pole; the wind blows through it. Cloth parameters
from the paper's Vellum table (stretch 1e10 N, bend 1e-4 N m, damping ratios 1e-3 / 1e-2). The
rest shape is a straight cylinder, so its bending constraints keep the tube round (dihedral
bending of edges curved at rest). Action: a change of the mean wind along x and z.
"""

from __future__ import annotations

from ..config import SceneConfig
from ..geometry import Box, Transformed
from ..materials import ClothMaterial
from ..render.camera import CameraRig
from ..scene import Cloth, Scene, TubeMesh, Wind, WindControl
from ._common import flag_pole, ground, horizontal_wind, three_point_lights, wall


def default_config() -> SceneConfig:
    return SceneConfig(
        "Tube",
        tube_radius_m=0.16,
        tube_length_m=1.1,
        pole_height_m=2.0,
        wind_speed_m_s=7.0,
        wind_direction_deg=-10.0,
        gust_fraction=0.35,
        wind_control_m_s=5.0,
        wall_distance_m=0.9,
        duration_s=5.0,
    )


def build(config: SceneConfig) -> Scene:
    pole_x = -0.6
    axis_y = config.pole_height_m - config.tube_radius_m - 0.08
    front_x = pole_x + 0.06  # the held ring, just downwind of the pole
    centre_x = front_x + config.tube_length_m / 2
    tube = Cloth(
        "tube_flag",
        TubeMesh((centre_x, axis_y, 0.0), config.tube_radius_m, config.tube_length_m, axis=0),
        "tube_flag",
        color=(0.95, 0.55, 0.10),
        pin_region=Transformed(Box((0.01, config.tube_radius_m + 0.02, config.tube_radius_m + 0.02)), (front_x, axis_y, 0.0)),
    )
    target = (centre_x, axis_y - 0.4, 0.0)
    return Scene(
        name="Tube",
        materials={"tube_flag": ClothMaterial()},
        bodies=(tube,),
        colliders=(ground(), wall(config.wall_distance_m), flag_pole("pole", pole_x, config.pole_height_m)),
        actuators=(WindControl("wind", config.wind_control_m_s),),
        camera_rig=CameraRig(target=target, radius_m=3.0, height_m=1.5, fov_y_deg=40.0, coverage="180"),
        lights=three_point_lights(target, 2.5),
        domain_lo_m=(pole_x - 1.5, 0.0, -config.wall_distance_m),
        domain_hi_m=(front_x + 2.5 * config.tube_length_m, config.pole_height_m + 0.5, 2.0),
        wind=Wind(horizontal_wind(config.wind_speed_m_s, config.wind_direction_deg), gust_fraction=config.gust_fraction),
        duration_s=config.duration_s,
        description=__doc__.splitlines()[0],
    )
