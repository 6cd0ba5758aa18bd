"""Basin: rigid boxes falling into a cloth held at its edges on a frame, sagging it as they land.

PhysGaia's ``box_falling_into_cloth`` (Vellum, 360-degree rig). A square cloth (stretch 1e13 N:
hard, as in the paper's Vellum table; bend 1e-4 N m) is held along its four edges on a frame of
posts and bars, hanging in a shallow basin (`cloth_sag_m`: an inextensible cloth stretched flat
between its edges could not give under a load); boxes dropped one after another land in it,
slide into the sag and rest there.
The paper's boxes are Vellum shape-matched cloth boxes (stretch 1e10); here they are MuJoCo rigid
bodies (exact rigid-body mechanics, box-box and box-frame contact) coupled to the cloth every
substep (`solvers.cloth_rigid`). Action: a push on the first box (`BodyForce`).
"""

from __future__ import annotations

from ..config import SceneConfig
from ..geometry import Box, Transformed, Union
from ..materials import ClothMaterial, RigidMaterial
from ..render.camera import CameraRig
from ..scene import BodyForce, Cloth, Collider, RigidBody, Scene, SheetMesh
from ._common import ground, three_point_lights

BOX_COLORS = ((0.85, 0.35, 0.20), (0.20, 0.55, 0.35), (0.25, 0.35, 0.75))


def default_config() -> SceneConfig:
    return SceneConfig(
        "Basin",
        cloth_size_m=1.0,
        cloth_height_m=0.6,
        cloth_sag_m=0.2,
        box_size_m=0.16,
        box_density_kg_m3=300.0,
        n_boxes=3,
        first_drop_height_m=0.35,
        drop_spacing_m=0.3,
        push_max_m_s2=20.0,
        duration_s=5.0,
    )


def _frame(size: float, height: float) -> Collider:
    """Four posts and four bars just outside the cloth's edges (what holds it, drawn)."""
    half, bar = size / 2 + 0.03, 0.02
    parts = []
    for sx in (-1, 1):
        for sz in (-1, 1):
            parts.append(Transformed(Box((bar, height / 2, bar)), (sx * half, height / 2, sz * half)))
    for s in (-1, 1):
        parts.append(Transformed(Box((half + bar, bar, bar)), (0.0, height, s * half)))
        parts.append(Transformed(Box((bar, bar, half + bar)), (s * half, height, 0.0)))
    return Collider("frame", Union(*parts), friction=0.5, color=(0.45, 0.33, 0.22))


def _edges(size: float, height: float) -> Union:
    """Where the cloth is held: a thin band along each of its four edges."""
    half, band = size / 2, 0.01
    return Union(
        Transformed(Box((half + band, band, band)), (0.0, height, -half)),
        Transformed(Box((half + band, band, band)), (0.0, height, half)),
        Transformed(Box((band, band, half + band)), (-half, height, 0.0)),
        Transformed(Box((band, band, half + band)), (half, height, 0.0)),
    )


def build(config: SceneConfig) -> Scene:
    size, height = config.cloth_size_m, config.cloth_height_m
    half = size / 2
    cloth = Cloth(
        "cloth",
        SheetMesh((-half, height, -half), size, size, (1.0, 0.0, 0.0), (0.0, 0.0, 1.0), sag_m=config.cloth_sag_m),
        "cloth",
        color=(0.85, 0.82, 0.72),
        pin_region=_edges(size, height),
    )
    offsets = ((0.0, 0.0), (0.12, -0.08), (-0.10, 0.10))
    boxes = tuple(
        RigidBody(
            f"box_{i}",
            Transformed(
                Box((config.box_size_m / 2,) * 3, rounding=0.1 * config.box_size_m),
                (offsets[i % 3][0], height + config.first_drop_height_m + i * config.drop_spacing_m, offsets[i % 3][1]),
            ),
            "box",
            color=BOX_COLORS[i % 3],
        )
        for i in range(config.n_boxes)
    )
    top = height + config.first_drop_height_m + config.n_boxes * config.drop_spacing_m
    target = (0.0, 0.55 * height, 0.0)
    return Scene(
        name="Basin",
        materials={
            "cloth": ClothMaterial(stretch_stiffness_n=1e13),
            "box": RigidMaterial(density_kg_m3=config.box_density_kg_m3, friction=0.5),
        },
        bodies=(cloth, *boxes),
        colliders=(ground(), _frame(size, height)),
        actuators=(BodyForce("push", "box_0", config.push_max_m_s2),),
        camera_rig=CameraRig(target=target, radius_m=2.4, height_m=1.4, fov_y_deg=40.0, coverage="360"),
        lights=three_point_lights(target, 2.2),
        domain_lo_m=(-half - 0.5, 0.0, -half - 0.5),
        domain_hi_m=(half + 0.5, top + 0.3, half + 0.5),
        duration_s=config.duration_s,
        description=__doc__.splitlines()[0],
    )
