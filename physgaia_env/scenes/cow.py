"""Cow: an elastic Holstein cow (E = 5e4 Pa, nu = 0.45) moved by its own muscles.

PhysGaia's ``cow`` (MPM, 180-degree rig: a wall behind the scene, 2 training cameras). Four leg
muscles contract along the legs in a bounding stride: the front pair and the hind pair alternate,
left and right in step, so the cow rocks from its forelegs to its hind legs and back on the spot:
that internal force is the scene's motion. Action: 4 extra muscle activations (front-left,
front-right, back-left, back-right) added to the stride; the zero action reproduces the canonical
gait. The paper gives no density for the cow. At E = 5e4 Pa a cow of any animal-like density
buckles its legs under its own weight (Euler load of a 4 cm thick, 37 cm long leg about 2 N), so
the cow is a light foam of 30 kg/m^3.

The stride is chosen so that the motion is decided by the physics, not by the particle sampling
(two samplings of the cow must move alike, or the forecasting oracle is mere sampling noise):

* the muscles only pull (activation 0 to 2 ``gait_amplitude``, up to ``muscle_max_stress_pa``): a
  pushing muscle compresses the thin legs past their Euler load;
* left and right legs move together: the earlier diagonal trot (1.5 Hz) pumped the roll of the
  narrow-legged cow until it toppled onto its side, a quarter second earlier or later in each sampling;
* the hooves grip (``ground_friction`` 10: no slip where they press): on a 0.6 floor the hooves
  creep a sampling-dependent way and two samplings rock apart by 5 cm;
* a slow stride (1 Hz), so the rocking is large against the sampling's offset.
"""

from __future__ import annotations

import math

from ..config import SceneConfig
from ..geometry import HalfSpace, Transformed, make_cow
from ..materials import ElasticMaterial
from ..render.camera import CameraRig
from ..scene import Body, Collider, Muscle, Scene, Sinusoid
from ._common import ground, three_point_lights

LEGS = ("leg_front_left", "leg_front_right", "leg_back_left", "leg_back_right")
#: Bound: the front pair and the hind pair each share a phase, half a stride apart.
LEG_PHASE_RAD = {"leg_front_left": 0.0, "leg_front_right": 0.0, "leg_back_left": math.pi, "leg_back_right": math.pi}


def default_config() -> SceneConfig:
    return SceneConfig(
        "Cow",
        scale=0.8,
        drop_height_m=0.01,
        gait_amplitude=0.5,
        gait_frequency_hz=1.0,
        muscle_max_stress_pa=5.0e3,
        ground_friction=10.0,
        wall_distance_m=0.45,
        duration_s=5.0,
    )


def build(config: SceneConfig) -> Scene:
    cow = make_cow(config.scale)
    shape = Transformed(cow.shape, (0.0, config.drop_height_m, 0.0))
    offset = (0.0, config.drop_height_m, 0.0)

    def shifted(fn):
        return lambda points: fn(points - offset)

    body = Body(
        "cow",
        shape,
        "cow",
        color=(0.94, 0.93, 0.90),
        color_fn=shifted(cow.color),
        part_fn=shifted(cow.label),
        part_names=cow.part_names,
    )
    muscles = tuple(
        Muscle(
            f"muscle_{leg}",
            "cow",
            parts=(leg,),
            fibre_direction=(0.0, 1.0, 0.0),
            max_stress_pa=config.muscle_max_stress_pa,
            # offset = amplitude: the activation stays in [0, 2 amplitude], the muscle only pulls
            canonical=Sinusoid(config.gait_amplitude, config.gait_frequency_hz, LEG_PHASE_RAD[leg], config.gait_amplitude),
        )
        for leg in LEGS
    )
    wall = Collider("wall", HalfSpace((0.0, 0.0, 1.0), -config.wall_distance_m), friction=0.3, color=(0.72, 0.70, 0.66))
    lo, hi = shape.bounds()
    target = (0.0, 0.3 * config.scale / 0.8, 0.0)
    return Scene(
        name="Cow",
        materials={"cow": ElasticMaterial(youngs_modulus_pa=5.0e4, poissons_ratio=0.45, density_kg_m3=30.0)},
        bodies=(body,),
        colliders=(ground(config.ground_friction), wall),
        actuators=muscles,
        camera_rig=CameraRig(target=target, radius_m=1.7, height_m=0.7, fov_y_deg=38.0, coverage="180"),
        lights=three_point_lights(target, 1.6),
        domain_lo_m=(float(lo[0]) - 0.15, -0.02, -config.wall_distance_m - 0.02),
        domain_hi_m=(float(hi[0]) + 0.15, float(hi[1]) + 0.25, float(hi[2]) + 0.2),
        duration_s=config.duration_s,
        description=__doc__.splitlines()[0],
    )
