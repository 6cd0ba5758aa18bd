"""The cloth family: a scene's `Cloth`s in one XPBD solver (`solvers.xpbd`), with its MuJoCo
`RigidBody`s (`solvers.rigid`) coupled every substep (`solvers.cloth_rigid`), behind `solvers.family`.

All cloths of a scene share one `XPBDClothSolver` (one compile, one substep loop): their meshes
are concatenated in scene order, each keeping its vertex group, so each cloth keeps its own
stretch and bend stiffness. Each cloth is meshed at the preset's edge length: the longest side
of the scene's largest cloth divided by `QualityPreset.cloth_edges`, so the ground-truth vertex
count depends on the preset as MPM's particle count does. Pins are the vertices inside the
cloth's `pin_region`; static colliders are the scene's (the ground plane exact, the rest
sampled on a grid of half an edge, clipped to [`MIN_COLLIDER_DX_M`, `MAX_COLLIDER_DX_M`]).

Shared by all cloths of a scene (one value in the solver; a scene whose cloths differ in them is
refused with the reason): areal density, damping ratios, thickness, cloth-cloth friction.
The action's push on a cloth is an extra acceleration added to gravity, so only a scene with
one cloth may push it (refused otherwise); on a rigid body it is a force m a at its centre of mass. The wind is
the scene's `Wind` (its gusts drawn from the episode seed) plus the `WindControl` action.

Rigid bodies (only with cloth: MuJoCo is imported only then) contribute a fixed sample of surface
points (`POINT_RIGID_SURFACE`, moved by the pose) to the ground truth, and their posed meshes and
poses to the snapshot. A change of a rigid material (density, friction) at reset rebuilds the
MuJoCo model (milliseconds), not the cloth's kernels.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import asdict

import numpy as np

from ..quality import QualityPreset
from ..scene import BodyForce, Cloth, RigidBody, Scene
from ..snapshot import POINT_CLOTH_VERTEX, MeshPart, Snapshot, concatenate
from .family import Forcing
from .rigid_snapshot import RigidSnapshot
from .xpbd import ClothFrameStats, WindField, XPBDClothSolver, make_cloth_model

#: Collider grid spacing (m): half an edge, within these bounds (fine enough for a 2.5 cm statue wing).
MIN_COLLIDER_DX_M = 0.005
MAX_COLLIDER_DX_M = 0.01
#: Parameters every cloth of one scene must share (one value in the solver).
SHARED_PARAMETERS = ("areal_density_kg_m2", "stretch_damping_ratio", "bend_damping_ratio", "thickness_m", "friction")
ADVICE = {
    "min_substeps": "the cloth's size in edges sets the substeps (Gauss-Seidel convergence of stiff stretch)",
    "motion": "the cloth moves fast next to a collider: lower the wind, the push or the drop height",
    "wind": "explicit air drag sets the step: lower the wind or the drag/lift coefficients",
}
#: Prefix of this family's checkpoint keys (disjoint from the other families').
STATE_PREFIX = "xpbd/"


class ClothFamily:
    """Every `Cloth` of a scene, simulated together by one `XPBDClothSolver`."""

    points_name = "cloth vertices"  # what `work_per_substep` counts, in messages
    name = "xpbd"
    retries_time_step = False  # its checks (finite, speed) are not time-step failures

    def __init__(self, scene: Scene, preset: QualityPreset):
        self.preset = preset
        self.scene = scene
        self.cloth_ids = [i for i, body in enumerate(scene.bodies) if isinstance(body, Cloth)]
        cloths = [scene.bodies[i] for i in self.cloth_ids]
        pushed = sorted({a.body for a in scene.actuators if isinstance(a, BodyForce)} & {c.name for c in cloths})
        if pushed and len(cloths) > 1:
            raise ValueError(
                f"scene {scene.name!r} pushes cloth {pushed}, one of its {len(cloths)} cloths: the XPBD solver adds a "
                "push to its one gravity, so only a scene with a single cloth can push it; push a rigid body instead"
            )
        self.edge_m = max(c.mesh.longest_side_m for c in cloths) / preset.cloth_edges
        vertices, triangles, pins, groups, self.rows = [], [], [], [], []
        start = 0
        for group, cloth in enumerate(cloths):
            v, t, p = cloth.build(self.edge_m)
            vertices.append(v)
            triangles.append(t + start)
            pins.append(p + start)
            groups.append(np.full(len(v), group, np.int32))
            self.rows.append((start, start + len(v)))
            start += len(v)
        self._triangles = [t - r[0] for t, r in zip(triangles, self.rows)]
        self.vertex_group = np.concatenate(groups)
        self.n_vertices = start
        self.body_id = np.concatenate([np.full(r[1] - r[0], i, np.int32) for i, r in zip(self.cloth_ids, self.rows)])
        names = sorted(scene.materials)
        self.material_id = np.concatenate(
            [np.full(r[1] - r[0], names.index(c.material), np.int32) for c, r in zip(cloths, self.rows)]
        )
        self.colors = np.concatenate([np.tile(np.float32(c.color), (r[1] - r[0], 1)) for c, r in zip(cloths, self.rows)])
        self.rigid_ids = [i for i, body in enumerate(scene.bodies) if isinstance(body, RigidBody)]
        self._rigid_key = None
        rigid_model = self._rigid_model(scene) if self.rigid_ids else None
        model = make_cloth_model(
            np.concatenate(vertices),
            np.concatenate(triangles),
            pin_ids=np.concatenate(pins),
            colliders=scene.colliders,
            collider_dx_m=float(np.clip(self.edge_m / 2, MIN_COLLIDER_DX_M, MAX_COLLIDER_DX_M)),
            self_collision=any(c.self_collision for c in cloths),
            attachments=any(c.attachments for c in cloths),
            rigid_colliders=rigid_model,
            **self._model_keywords(self._physics(scene)),
        )
        self.solver = XPBDClothSolver(
            model,
            cfl=preset.cloth_cfl,
            min_substeps=self._min_substeps(scene, model.diameter_edges),
            max_substeps_per_frame=preset.max_substeps_per_frame,
        )
        self.coupling = self._couple(rigid_model) if self.rigid_ids else None
        self._gravity = np.asarray(scene.gravity_m_s2, np.float64)
        self._wind_seed = 0
        self._stats: ClothFrameStats | None = None
        self._term = "min_substeps"

    # ------------------------------------------------------------------ building
    def _rigid_model(self, scene: Scene):
        """The MuJoCo model of the scene's rigid bodies (and static colliders) for these materials."""
        from .rigid import DEFAULT_CONTACT_TIME_CONSTANT_S, make_rigid_model  # imports MuJoCo: only scenes with rigid bodies

        bodies = [scene.bodies[i] for i in self.rigid_ids]
        self._rigid_key = self._rigid_materials(scene)
        # the largest step MuJoCo may take is half its contact time constant; the coupling's rule picks the substep
        return make_rigid_model(bodies, scene.materials, scene.colliders, scene.gravity_m_s2,
                                timestep_s=0.5 * DEFAULT_CONTACT_TIME_CONSTANT_S)

    def _rigid_materials(self, scene: Scene) -> tuple:
        return tuple(sorted((b.material, tuple(scene.materials[b.material].parameters().items()))
                            for b in (scene.bodies[i] for i in self.rigid_ids)))

    def _couple(self, rigid_model):
        from .cloth_rigid import ClothRigidCoupling
        from .rigid import RigidSolver

        rigid = RigidSolver(rigid_model, max_substeps_per_frame=self.preset.max_substeps_per_frame)
        self._rigid_part = RigidSnapshot(self.scene, self.rigid_ids, rigid_model)
        return ClothRigidCoupling(self.solver, rigid)

    def _physics(self, scene: Scene) -> dict:
        """Solver parameters from the cloths' materials and the scene's wind (one value each)."""
        cloths = [scene.bodies[i] for i in self.cloth_ids]
        materials = [scene.materials[c.material] for c in cloths]
        for name in SHARED_PARAMETERS:
            values = {getattr(m, name) for m in materials}
            if len(values) > 1:
                raise ValueError(
                    f"scene {scene.name!r}: its cloths have different {name} {sorted(values)}; the XPBD solver holds "
                    f"one value per scene for {list(SHARED_PARAMETERS)}: give the cloths one value"
                )
        stretch = [m.stretch_stiffness_n for m in materials]
        bend = [m.bend_stiffness_nm for m in materials]
        first = materials[0]
        several = len(materials) > 1  # one stiffness per cloth (vertex group)
        physics = {
            "stretch_stiffness_n": stretch if several else stretch[0],
            "bend_stiffness_nm": bend if several else bend[0],
            "stretch_damping_ratio": first.stretch_damping_ratio,
            "bend_damping_ratio": first.bend_damping_ratio,
        }
        wind = scene.wind
        if wind is not None:
            physics.update(air_density_kg_m3=wind.air_density_kg_m3, drag_normal=wind.drag_normal,
                           drag_tangent=wind.drag_tangent, lift=wind.lift)
        return physics

    def _model_keywords(self, physics: dict) -> dict:
        first = self.scene.materials[self.scene.bodies[self.cloth_ids[0]].material]
        keywords = dict(physics)
        keywords.update(
            areal_density_kg_m2=first.areal_density_kg_m2,
            thickness_m=first.thickness_m,
            friction=first.friction,
            gravity_m_s2=self.scene.gravity_m_s2,
            wind=self._wind_field(self.scene.wind.velocity_m_s if self.scene.wind else (0.0, 0.0, 0.0), 0),
        )
        if len(self.cloth_ids) > 1:
            keywords["vertex_group"] = self.vertex_group
        if self.scene.wind is None:
            keywords.update(air_density_kg_m3=0.0)
        return keywords

    @staticmethod
    def _min_substeps(scene: Scene, diameter_edges: int) -> int | None:
        """The solver's default minimum substeps (twice the cloth's diameter in edges, at least 4)
        times the scene's ``metadata["cloth_substep_factor"]`` (Lucy: 5, as the paper ran its
        statue collisions); None keeps the default."""
        factor = scene.metadata.get("cloth_substep_factor", 1)
        if not isinstance(factor, int) or not 1 <= factor <= 100:
            raise ValueError(f"scene {scene.name!r}: metadata cloth_substep_factor must be an int in [1, 100], got {factor!r}")
        return None if factor == 1 else factor * max(4, 2 * diameter_edges)

    def _wind_field(self, velocity, seed: int) -> WindField:
        wind = self.scene.wind
        if wind is None:
            return WindField()
        return WindField(tuple(float(c) for c in velocity), wind.gust_fraction, wind.gust_period_s,
                         wind.turbulence_length_m, seed)

    # ------------------------------------------------------------------ protocol
    @property
    def n_points(self) -> int:
        return self.n_vertices + (self._rigid_part.n_points if self.coupling else 0)

    @property
    def work_per_substep(self) -> int:
        return self.n_vertices

    @property
    def limiting_term(self) -> str:
        return self._stats.limiting_term if self._stats is not None else "min_substeps"

    def reset(self, scene: Scene, seed: int | None) -> None:
        self.scene = scene
        physics = self._physics(scene)
        self._wind_seed = 0 if seed is None else int(seed)
        physics["wind"] = self._wind_field(scene.wind.velocity_m_s if scene.wind else (0.0, 0.0, 0.0), self._wind_seed)
        physics["gravity_m_s2"] = scene.gravity_m_s2
        if scene.wind is None:
            physics.pop("wind")
        self.solver.set_physics(**physics)
        velocities = np.concatenate(
            [np.tile(np.float32(scene.bodies[i].initial_velocity_m_s), (r[1] - r[0], 1)) for i, r in zip(self.cloth_ids, self.rows)]
        )
        velocities[self.solver.model.pin_ids] = 0.0
        if self.coupling is None:
            self.solver.reset(None, velocities)
        else:
            if self._rigid_materials(scene) != self._rigid_key:  # density or friction changed: new MuJoCo model
                self.coupling = self._couple(self._rigid_model(scene))
            self.coupling.reset(None, velocities)
        self._stats = None

    def set_forcing(self, forcing: Forcing) -> None:
        if self.coupling is not None:
            wrench = np.zeros((len(self.rigid_ids), 6))
            wrench[:, :3] = self.coupling.rigid.model.mass_kg[:, None] * forcing.body_accel_m_s2[self.rigid_ids]
            self.coupling.set_applied_wrench(wrench)
        push = forcing.body_accel_m_s2[self.cloth_ids[0]]  # a pushed cloth is the scene's only one (__init__)
        changes = {"gravity_m_s2": self._gravity + push}
        if self.scene.wind is not None:
            changes["wind"] = self._wind_field(forcing.wind_velocity_m_s, self._wind_seed)
        self.solver.set_physics(**changes)

    def substeps_for_frame(self, frame_dt: float) -> int:
        source = self.solver if self.coupling is None else self.coupling
        substeps, self._term = source.substeps_for_frame(frame_dt)
        return substeps

    def advance(self, frame_dt: float, substeps: int) -> ClothFrameStats:
        if self.coupling is None:
            stats = self.solver.advance(frame_dt, substeps)
        else:
            stats, self._rigid_stats = self.coupling.advance(frame_dt, substeps)
        self._stats = dataclasses.replace(stats, limiting_term=self._term)
        return self._stats

    def likely_cause(self) -> str:
        wind = "" if self.scene.wind is None else f", wind {math.hypot(*self.scene.wind.velocity_m_s):.3g} m/s"
        return (
            f"likely cause: the cloth moved too fast for its substeps{wind}; use quality='reference' (smaller "
            "cloth CFL), lower the wind or the push"
        )

    def advice(self, cause: str) -> str:
        if cause.startswith("rigid_"):
            return "the rigid bodies' speed or contacts set the step: reduce the push or the drop height"
        return ADVICE.get(cause, ADVICE["motion"])

    def snapshot(self) -> Snapshot:
        x = self.solver.positions()
        meshes = tuple(
            MeshPart(body, x[r[0] : r[1]], t, self.scene.bodies[body].color, r)
            for body, r, t in zip(self.cloth_ids, self.rows, self._triangles)
        )
        cloth = Snapshot(
            positions_m=x,
            velocities_m_s=self.solver.velocities(),
            body_id=self.body_id,
            material_id=self.material_id,
            colors=self.colors,
            radius_m=0.0,
            point_kind=np.full(self.n_vertices, POINT_CLOTH_VERTEX, np.uint8),
            meshes=meshes,
        )
        if self.coupling is None:
            return cloth
        return concatenate((cloth, self._rigid_part(self.coupling.rigid, self.scene)))

    def telemetry(self, stats: ClothFrameStats | None) -> dict:
        if stats is None:
            return {"substeps": 0, "dt_s": 0.0, "mean_strain": 0.0, "max_strain": 0.0, "kinetic_energy_j": 0.0}
        out = asdict(stats)
        out.pop("limiting_term")  # a name, not a number (telemetry is recorded as numbers); see `limiting_term`
        out["momentum_kg_m_s"] = list(out["momentum_kg_m_s"])
        if self.coupling is not None:
            rigid = asdict(self._rigid_stats)
            out.update({f"rigid_{key}": list(value) if isinstance(value, tuple) else value for key, value in rigid.items()})
            out["rigid_contact_force_n"] = self.coupling.frame_mean_contact_wrench[:, :3].tolist()
        return out

    def state_shapes(self) -> dict[str, tuple[int, ...]]:
        return {key: np.shape(value) for key, value in self.get_state().items()}

    def get_state(self) -> dict[str, np.ndarray]:
        source = self.solver if self.coupling is None else self.coupling
        return {STATE_PREFIX + key: value for key, value in source.get_state().items()}

    def set_state(self, arrays: dict[str, np.ndarray]) -> None:
        source = self.solver if self.coupling is None else self.coupling
        source.set_state({key[len(STATE_PREFIX):]: value for key, value in arrays.items()})
