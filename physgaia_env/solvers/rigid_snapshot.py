"""The ground-truth part of a scene's MuJoCo rigid bodies, for any family that steps them.

A `RigidSolver`'s bodies contribute to the `Snapshot` their fixed surface samples moved by the
pose (`POINT_RIGID_SURFACE` rows, with the rigid velocity at each point), their posed meshes (with
the body-frame rest mesh) and their poses. The cloth family (bodies the cloth touches) and the
liquid family (bodies inside its pressure solve) both read them here.
"""

from __future__ import annotations

import numpy as np

from ..snapshot import POINT_RIGID_SURFACE, MeshPart, Snapshot


class RigidSnapshot:
    """Builds the rigid rows of a snapshot for the bodies `rigid_ids` (indices into `scene.bodies`)."""

    def __init__(self, scene, rigid_ids, rigid_model):
        names = sorted(scene.materials)
        self.rigid_ids = list(rigid_ids)
        self.body_id = np.asarray(self.rigid_ids, np.int32)[rigid_model.surface_body_index]
        self.material_id = np.array([names.index(scene.bodies[b].material) for b in self.body_id], np.int32)
        self.colors = np.array([scene.bodies[b].color for b in self.body_id], np.float32).reshape(-1, 3)

    @property
    def n_points(self) -> int:
        return len(self.body_id)

    def __call__(self, rigid, scene) -> Snapshot:
        """The snapshot part of `rigid` (a `RigidSolver`) now."""
        model = rigid.model
        poses = rigid.poses()
        points = rigid.surface_points().astype(np.float32)
        velocity = rigid.velocities()
        index = model.surface_body_index
        r = points.astype(np.float64) - poses[index, :3]
        v = velocity[index, :3] + np.cross(velocity[index, 3:], r)
        meshes = tuple(
            MeshPart(body, rigid.mesh_vertices(i).astype(np.float32), model.mesh_triangles[i],
                     scene.bodies[body].color, None, model.mesh_vertices_body_m[i])
            for i, body in enumerate(self.rigid_ids)
        )
        return Snapshot(
            positions_m=points, velocities_m_s=v.astype(np.float32), body_id=self.body_id,
            material_id=self.material_id, colors=self.colors, radius_m=0.0,
            point_kind=np.full(len(points), POINT_RIGID_SURFACE, np.uint8), meshes=meshes,
            rigid_body_ids=np.asarray(self.rigid_ids, np.int32), rigid_poses=poses.astype(np.float32),
        )
