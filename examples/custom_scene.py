"""A scene of your own, without touching the package: a jelly dropped onto a tilted ramp.

A rounded jelly cube (Young's modulus 5e4 Pa) falls onto a static board tilted by 20 degrees,
bounces, slides down it and tumbles onto the ground. The scene is built from the same pieces
as the registered PhysGaia scenes (`Scene`, `Body`, `Collider`, `BodyForce`, a material, SDF
shapes, the PhysGaia camera rig and lights) and passed to `PhysGaiaEnv` directly::

    python examples/custom_scene.py --frames 48 --out out/custom_scene
"""

from __future__ import annotations

import argparse
from pathlib import Path

import imageio.v3 as iio
import numpy as np

from physgaia_env.env import PhysGaiaEnv
from physgaia_env.geometry import Box, Transformed, rotation_from_euler_deg
from physgaia_env.materials import ElasticMaterial
from physgaia_env.render.camera import CameraRig
from physgaia_env.scene import Body, BodyForce, Collider, Scene
from physgaia_env.scenes._common import ground, three_point_lights

RAMP_TILT_DEG = 28.0  # the ramp rises towards +x; its low edge rests on the ground


def build_scene() -> Scene:
    """The jelly-on-a-ramp scene: 2 s at 24 fps, one jelly, the ramp and the ground."""
    ramp = Collider(
        "ramp",
        Transformed(Box((0.32, 0.025, 0.18), rounding=0.01), (0.1, 0.172, 0.0), rotation_from_euler_deg(z_deg=RAMP_TILT_DEG)),
        friction=0.2,
        color=(0.62, 0.45, 0.30),
    )
    jelly = Body(
        "jelly",
        Transformed(Box((0.09, 0.09, 0.09), rounding=0.03), (0.24, 0.6, 0.0), rotation_from_euler_deg(y_deg=25.0, z_deg=10.0)),
        "jelly",
        color=(0.20, 0.72, 0.68),
    )
    target = (0.0, 0.2, 0.0)
    return Scene(
        name="JellyRamp",
        materials={"jelly": ElasticMaterial(youngs_modulus_pa=5.0e4, poissons_ratio=0.4, density_kg_m3=1000.0)},
        bodies=(jelly,),
        colliders=(ground(), ramp),
        actuators=(BodyForce("push_jelly", "jelly"),),
        camera_rig=CameraRig(target=target, radius_m=1.4, height_m=0.75, fov_y_deg=40.0, coverage="360"),
        lights=three_point_lights(target, 1.5),
        domain_lo_m=(-0.6, -0.02, -0.35),
        domain_hi_m=(0.6, 0.8, 0.35),
        duration_s=2.0,
        description="A jelly cube dropped onto a tilted ramp.",
    )


def main(argv=None) -> Path:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=48, help="env steps to run (48 = the whole 2 s scene)")
    parser.add_argument("--out", type=Path, default=Path("out/custom_scene"), help="output folder")
    args = parser.parse_args(argv)

    env = PhysGaiaEnv(build_scene(), quality="draft", width=160, height=180, cameras=["train_0"])
    obs, info = env.reset(seed=0)
    for _ in range(args.frames):
        obs, _, _, _, info = env.step(np.zeros(env.action_space.shape, np.float32))
    env.close()

    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / "jelly_ramp_train_0.png"
    iio.imwrite(path, obs["rgb"]["train_0"])
    lowest, highest = info["positions"][:, 1].min(), info["positions"][:, 1].max()
    print(f"{len(info['positions'])} particles, jelly spans y = {lowest:.2f} .. {highest:.2f} m at t = {info['time_s']:.2f} s; saved {path}")
    return path


if __name__ == "__main__":
    main()
