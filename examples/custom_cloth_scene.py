"""A cloth scene of your own: a crate set down in a hammock held along two edges.

A 1 m x 0.6 m cloth hangs in a shallow sag between two bars (its two short edges pinned); a
wooden crate (MuJoCo rigid body) is released just above it and the two exchange forces every
substep. (The pair keeps bobbing: see the README's known limits of the cloth-rigid coupling.) Built
from the same pieces as the registered textile scenes (`Cloth` with a `SheetMesh` and a pin
region, `RigidBody`, `ClothMaterial`, `RigidMaterial`) and passed to `PhysGaiaEnv` directly::

    python examples/custom_cloth_scene.py --frames 48 --out out/custom_cloth_scene
"""

from __future__ import annotations

import argparse
from pathlib import Path

import imageio.v3 as iio
import numpy as np

from physgaia_env.env import PhysGaiaEnv
from physgaia_env.geometry import Box, Transformed, Union
from physgaia_env.materials import ClothMaterial, RigidMaterial
from physgaia_env.render.camera import CameraRig
from physgaia_env.scene import BodyForce, Cloth, Collider, RigidBody, Scene, SheetMesh
from physgaia_env.scenes._common import ground, three_point_lights

HEIGHT_M = 0.5  # of the bars


def build_scene() -> Scene:
    """The hammock scene: 2 s at 24 fps, the cloth, the crate, two bars and the ground."""
    edges = Union(*(Transformed(Box((0.01, 0.01, 0.32)), (x, HEIGHT_M, 0.0)) for x in (-0.5, 0.5)))
    hammock = Cloth(
        "hammock",
        SheetMesh((-0.5, HEIGHT_M, -0.3), 1.0, 0.6, (1.0, 0.0, 0.0), (0.0, 0.0, 1.0), sag_m=0.08),
        "canvas",
        color=(0.85, 0.55, 0.25),
        pin_region=edges,
        attachments=True,
    )
    crate = RigidBody("crate", Transformed(Box((0.07, 0.07, 0.07), rounding=0.01), (0.0, HEIGHT_M + 0.01, 0.0)), "wood",
                      color=(0.35, 0.25, 0.6))
    bars = Collider(
        "bars",
        Union(*(Transformed(Box((0.015, 0.015, 0.35)), (x * 1.04, HEIGHT_M, 0.0)) for x in (-0.5, 0.5))),
        color=(0.4, 0.4, 0.42),
    )
    target = (0.0, 0.35, 0.0)
    return Scene(
        name="Hammock",
        materials={"canvas": ClothMaterial(stretch_stiffness_n=1e10), "wood": RigidMaterial(density_kg_m3=600.0)},
        bodies=(hammock, crate),
        colliders=(ground(), bars),
        actuators=(BodyForce("push_crate", "crate"),),
        camera_rig=CameraRig(target=target, radius_m=1.6, height_m=0.9, fov_y_deg=40.0, coverage="360"),
        lights=three_point_lights(target, 1.5),
        domain_lo_m=(-0.8, 0.0, -0.6),
        domain_hi_m=(0.8, 1.2, 0.6),
        duration_s=2.0,
        description="A crate dropped into a hammock.",
    )


def main(argv=None) -> Path:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=48, help="env steps to run (48 = the whole 2 s scene)")
    parser.add_argument("--out", type=Path, default=Path("out/custom_cloth_scene"), help="output folder")
    args = parser.parse_args(argv)

    env = PhysGaiaEnv(build_scene(), quality="draft", width=160, height=180, cameras=["train_0"])
    obs, info = env.reset(seed=0)
    for _ in range(args.frames):
        obs, _, _, _, info = env.step(np.zeros(env.action_space.shape, np.float32))
    env.close()

    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / "hammock_train_0.png"
    iio.imwrite(path, obs["rgb"]["train_0"])
    crate_height = info["rigid_poses"][0, 1]
    print(f"{len(info['positions'])} points (cloth vertices and crate surface), crate centre at y = {crate_height:.2f} m "
          f"at t = {info['time_s']:.2f} s; saved {path}")
    return path


if __name__ == "__main__":
    main()
