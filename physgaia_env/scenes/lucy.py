"""Lucy: a cloth dropped onto a statue of a winged figure raising a torch, draping over it.

PhysGaia's ``cloth_falling_onto_statue`` (Vellum, 360-degree rig). The release drapes a cloth
over the Stanford Lucy scan; no scan can be downloaded, so the statue is the procedural winged
figure of `geometry.statue` (plinth, robe, raised torch, two wings), a static collider. The
paper ran this scene at 5x Vellum's default substeps for the collisions with the statue; so do
we (``metadata["cloth_substep_factor"]``). Cloth parameters from the paper's Vellum table
(stretch 1e10 N, bend 1e-4 N m, damping ratios 1e-3 / 1e-2), with self-collision so folds do not
pass through each other. Action: a push on the cloth (`BodyForce`, up to `push_max_m_s2`).
"""

from __future__ import annotations

from ..config import SceneConfig
from ..geometry import Statue
from ..materials import ClothMaterial
from ..render.camera import CameraRig
from ..scene import BodyForce, Cloth, Collider, Scene, SheetMesh
from ._common import ground, three_point_lights


def default_config() -> SceneConfig:
    return SceneConfig(
        "Lucy",
        statue_height_m=0.8,
        cloth_size_m=1.0,
        drop_clearance_m=0.12,
        cloth_offset_m=(0.05, 0.0),
        push_max_m_s2=10.0,
        duration_s=5.0,
    )


def build(config: SceneConfig) -> Scene:
    statue = Statue(height=config.statue_height_m)
    half = config.cloth_size_m / 2
    ox, oz = config.cloth_offset_m
    height = config.statue_height_m + config.drop_clearance_m
    cloth = Cloth(
        "cloth",
        SheetMesh((ox - half, height, oz - half), config.cloth_size_m, config.cloth_size_m, (1.0, 0.0, 0.0), (0.0, 0.0, 1.0)),
        "cloth",
        color=(0.30, 0.55, 0.80),
        self_collision=True,
    )
    target = (0.0, 0.45 * config.statue_height_m, 0.0)
    reach = half + 0.3
    return Scene(
        name="Lucy",
        materials={"cloth": ClothMaterial()},
        bodies=(cloth,),
        colliders=(ground(), Collider("statue", statue, friction=0.4, color=(0.86, 0.84, 0.80))),
        actuators=(BodyForce("push", "cloth", config.push_max_m_s2),),
        camera_rig=CameraRig(target=target, radius_m=2.2, height_m=1.2, fov_y_deg=40.0, coverage="360"),
        lights=three_point_lights(target, 2.0),
        domain_lo_m=(-reach, 0.0, -reach),
        domain_hi_m=(reach, height + 0.3, reach),
        duration_s=config.duration_s,
        description=__doc__.splitlines()[0],
        metadata={"cloth_substep_factor": 5},
    )
