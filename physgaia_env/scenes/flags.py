"""Flags: a small and a big flag on two poles, fluttering in a gusty wind.

PhysGaia's ``flags`` (Vellum, 360-degree rig: 4 training cameras around the scene). Two
rectangular flags pinned along their pole edges; from the paper's Vellum table the small flag's
stretch stiffness is 1e10 N and the big flag's 1e11 N (both hard at this resolution; a parameter
inference task sees them as separate unknowns), bend 1e-4 N m, damping ratios 1e-3 / 1e-2.
Action: a change of the mean wind along x and z.
"""

from __future__ import annotations

from ..config import SceneConfig
from ..materials import ClothMaterial
from ..render.camera import CameraRig
from ..scene import Cloth, Scene, SheetMesh, Wind, WindControl
from ._common import POLE_CLEARANCE_M, flag_pin_region, flag_pole, ground, horizontal_wind, three_point_lights


def default_config() -> SceneConfig:
    return SceneConfig(
        "Flags",
        small_flag_m=(0.6, 0.4),
        big_flag_m=(1.0, 0.66),
        small_pole_height_m=1.4,
        big_pole_height_m=1.9,
        pole_spacing_m=0.9,
        wind_speed_m_s=6.0,
        wind_direction_deg=20.0,
        gust_fraction=0.35,
        wind_control_m_s=5.0,
        duration_s=5.0,
    )


def _flag(name: str, pole_x: float, pole_z: float, pole_height: float, size, color) -> Cloth:
    edge_x = pole_x + POLE_CLEARANCE_M
    top = pole_height - 0.05
    length, height = size
    return Cloth(
        name,
        SheetMesh((edge_x, top, pole_z), length, height, (1.0, 0.0, 0.0), (0.0, -1.0, 0.0)),
        name,
        color=color,
        pin_region=flag_pin_region(edge_x, top - height, top, pole_z),
    )


def build(config: SceneConfig) -> Scene:
    half = config.pole_spacing_m / 2
    small = _flag("flag_small", -0.7, half, config.small_pole_height_m, config.small_flag_m, (0.10, 0.30, 0.75))
    big = _flag("flag_big", -0.7, -half, config.big_pole_height_m, config.big_flag_m, (0.92, 0.82, 0.15))
    target = (-0.2, 1.1, 0.0)
    return Scene(
        name="Flags",
        materials={
            "flag_small": ClothMaterial(stretch_stiffness_n=1e10),
            "flag_big": ClothMaterial(stretch_stiffness_n=1e11),
        },
        bodies=(small, big),
        colliders=(
            ground(),
            flag_pole("pole_small", -0.7, config.small_pole_height_m, half),
            flag_pole("pole_big", -0.7, config.big_pole_height_m, -half),
        ),
        actuators=(WindControl("wind", config.wind_control_m_s),),
        camera_rig=CameraRig(target=target, radius_m=3.4, height_m=1.5, fov_y_deg=40.0, coverage="360"),
        lights=three_point_lights(target, 2.5),
        domain_lo_m=(-2.5, 0.0, -2.5),
        domain_hi_m=(2.5, 2.5, 2.5),
        wind=Wind(horizontal_wind(config.wind_speed_m_s, config.wind_direction_deg), gust_fraction=config.gust_fraction),
        duration_s=config.duration_s,
        description=__doc__.splitlines()[0],
    )
