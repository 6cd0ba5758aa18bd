"""The smoke family: a scene's `Smoke` on a MAC grid (`solvers.smoke`), with the MuJoCo
`RigidBody`s that carry its sources or move through it, behind `solvers.family`.

Grid: the scene's domain, `QualityPreset.grid_cells` cells along its longest side. The floor
(the domain's lowest y face) is a wall, the five other faces are open to the far field: still
air, or the scene's `Wind` (plus `WindControl`), which blows in through them.

Sources: each `SmokeSource`'s shape is sampled once as a signed distance in its own frame: the
world for a static source; for a source `attached_to` a rigid body, the body's rest frame (the
shape is given where it is at t = 0 and moves with the body).

Tracers (the ground truth that TD and AUOP score): each source seeds `tracers_per_frame` new
tracers at the start of every frame it is active, at points drawn uniformly inside its shape
from the episode seed (the oracle is another seed: another sampling of the same smoke). Each
source owns a block of rows in birth order, so ids are persistent and the alive set grows, as
the release stores its smoke; a row not yet born holds its birth point (in the source's frame at
t = 0).

Rigid bodies (Falling) are stepped by MuJoCo over the frame at their own stable step; the smoke
sees them move from the frame's start pose to its end pose (one-way coupling: the air's drag on a
falling object is neglected, about 1 % of the weight of a 10 cm wooden block at 5 m/s).
"""

from __future__ import annotations

from dataclasses import asdict

import numpy as np

from ..quality import QualityPreset
from ..scene import RigidBody, Scene, Smoke
from ..snapshot import POINT_SMOKE_TRACER, SmokeVolume, Snapshot, concatenate
from .family import Forcing
from .family_state import checkpoint, restore, rigid_telemetry
from .flip import FAR
from .layout_cache import collider_fields
from .rigid_snapshot import RigidSnapshot
from .smoke import LocalSdf, SmokeFrameStats, SmokeModel, SmokeParams, SmokeSolver, local_sdf

#: Keys of this family's checkpoint start with this.
STATE_PREFIX = "smoke/"
#: Rejection sampling of tracer births draws this many candidates per accepted point at most.
MAX_SAMPLING_ROUNDS = 64
ADVICE = {
    "motion": "the smoke's speed sets the step: lower the sources' temperature or velocity, the buoyancy or the wind",
    "wind": "the wind sets the step: lower Wind.velocity_m_s or the WindControl action",
    "buoyancy": "the buoyant acceleration sets the step: lower buoyancy_m_s2_k or the source temperature",
    "body": "a rigid body's speed sets the step: lower its push or drop height",
}


def sample_inside(shape, count: int, rng: np.random.Generator) -> np.ndarray:
    """`count` points (count, 3) uniformly inside `shape`, by rejection from its bounding box."""
    lo, hi = (np.asarray(b, np.float64) for b in shape.bounds())
    found: list[np.ndarray] = []
    have = 0
    for _ in range(MAX_SAMPLING_ROUNDS):
        if have >= count:
            break
        candidates = rng.uniform(lo, hi, size=(max(2 * (count - have), 16), 3))
        inside = candidates[shape.sdf(candidates) < 0.0]
        found.append(inside)
        have += len(inside)
    if have < count:
        raise ValueError(f"a smoke source's shape (bounds {lo.round(3).tolist()} .. {hi.round(3).tolist()}) holds "
                         f"almost none of its bounding box: give it a volume (a sphere or box of a few cells)")
    return np.concatenate(found)[:count]


class SmokeFamily:
    """The scene's `Smoke` in one `SmokeSolver`, with the rigid bodies that move through it."""

    points_name = "grid cells"
    name = "smoke"
    retries_time_step = False  # semi-Lagrangian advection has no realised-CFL failure

    def __init__(self, scene: Scene, preset: QualityPreset):
        smokes = [i for i, b in enumerate(scene.bodies) if isinstance(b, Smoke)]
        if len(smokes) != 1:
            raise ValueError(f"scene {scene.name!r} has {len(smokes)} Smoke bodies; the smoke solver simulates one "
                             "smoke per scene (one velocity field): merge them into one Smoke with several sources")
        self.smoke_id = smokes[0]
        self.scene = scene
        self.preset = preset
        self.rigid_ids = [i for i, b in enumerate(scene.bodies) if isinstance(b, RigidBody)]
        lo, hi = np.asarray(scene.domain_lo_m, np.float64), np.asarray(scene.domain_hi_m, np.float64)
        dx = float((hi - lo).max()) / preset.grid_cells
        shape = tuple(int(n) for n in np.maximum(np.ceil((hi - lo) / dx - 1e-9), 4))
        self.rigid = None
        self.rigid_model = None
        if self.rigid_ids:
            self._build_rigid(scene, dx)
        self.solver = SmokeSolver(self._model(scene, lo, dx, shape, seed=0), cfl=preset.smoke_cfl,
                                  pressure_tolerance=preset.pressure_tolerance,
                                  max_substeps_per_frame=preset.max_substeps_per_frame)
        self._material_id = sorted(scene.materials).index(scene.bodies[self.smoke_id].material)
        self._rigid_part = RigidSnapshot(scene, self.rigid_ids, self.rigid_model) if self.rigid_ids else None
        self._wrench = None
        self._extra_speed = 0.0
        self._stats: SmokeFrameStats | None = None

    # ------------------------------------------------------------------ building
    def _build_rigid(self, scene: Scene, dx: float) -> None:
        """The MuJoCo model and solver of the scene's rigid bodies for these materials."""
        from .rigid import DEFAULT_CONTACT_TIME_CONSTANT_S, RigidSolver, make_rigid_model

        bodies = [scene.bodies[i] for i in self.rigid_ids]
        self.rigid_model = make_rigid_model(bodies, scene.materials, scene.colliders, scene.gravity_m_s2,
                                            timestep_s=0.5 * DEFAULT_CONTACT_TIME_CONSTANT_S,
                                            sdf_dx_m=dx / 2, sdf_margin_m=2 * dx)
        self.rigid = RigidSolver(self.rigid_model, max_substeps_per_frame=self.preset.max_substeps_per_frame)

    def _carrier(self, source) -> int:
        """Index among the rigid bodies of the body carrying `source`, -1 for a static source."""
        if source.attached_to is None:
            return -1
        return [self.scene.bodies[i].name for i in self.rigid_ids].index(source.attached_to)

    def _model(self, scene: Scene, origin: np.ndarray, dx: float, shape: tuple, seed: int) -> SmokeModel:
        smoke: Smoke = scene.bodies[self.smoke_id]
        nodes = tuple(n + 1 for n in shape)
        sdf, _, _ = collider_fields(scene.colliders, origin, dx, nodes)
        if sdf is None:
            sdf = np.full(nodes, FAR, np.float32)
        carriers = np.array([self._carrier(s) for s in smoke.sources], np.int64)
        source_sdf = []
        for source, carrier in zip(smoke.sources, carriers):
            field = local_sdf(source.shape, dx, 2 * dx)
            if carrier >= 0:  # the shape is given at t = 0: move it into the carrier's rest frame
                field = LocalSdf(field.origin_m - self.rigid_model.com_rest_m[carrier], field.dx_m, field.values)
            source_sdf.append(field)
        body_sdf = []
        if self.rigid_model is not None:
            m = self.rigid_model
            body_sdf = [LocalSdf(np.asarray(m.sdf_origin_m[b], np.float64), float(m.sdf_dx_m[b]), m.sdf_m[b])
                        for b in range(m.n_bodies)]
        local, owner, born = self._tracer_births(scene, smoke, carriers, seed)
        return SmokeModel(
            origin_m=np.asarray(origin, np.float64), dx_m=dx, shape=shape, static_sdf_nodes=sdf,
            open_faces=(True, True, False, True, True, True), gravity_m_s2=np.asarray(scene.gravity_m_s2, np.float64),
            source_sdf=source_sdf, source_body=carriers,
            source_temperature_k=np.array([s.temperature_k for s in smoke.sources], np.float64),
            source_density_rate_per_s=np.array([s.density_rate_per_s for s in smoke.sources], np.float64),
            source_velocity_m_s=np.array([s.velocity_m_s for s in smoke.sources], np.float64).reshape(-1, 3),
            source_window_s=np.array([(s.start_s, min(s.stop_s, 1e30)) for s in smoke.sources], np.float64),
            body_sdf=body_sdf, tracer_birth_local_m=local, tracer_source=owner, tracer_birth_time_s=born,
        )

    def _tracer_births(self, scene: Scene, smoke: Smoke, carriers: np.ndarray, seed: int):
        """Rows of every source's tracers: birth point in the source's frame, source, birth time."""
        local, owner, born = [], [], []
        frame_starts = np.arange(scene.n_frames) * scene.frame_dt_s
        for index, (source, carrier) in enumerate(zip(smoke.sources, carriers)):
            times = frame_starts[[source.active(t) for t in frame_starts]]
            count = len(times) * source.tracers_per_frame
            rng = np.random.default_rng([int(seed), index])
            points = sample_inside(source.shape, count, rng) if count else np.zeros((0, 3))
            if carrier >= 0:
                points = points - self.rigid_model.com_rest_m[carrier]
            local.append(points)
            owner.append(np.full(count, index, np.int32))
            born.append(np.repeat(times, source.tracers_per_frame))
        return (np.concatenate(local).astype(np.float32), np.concatenate(owner).astype(np.int32),
                np.concatenate(born).astype(np.float64))

    def _params(self, scene: Scene) -> SmokeParams:
        material = scene.materials[scene.bodies[self.smoke_id].material]
        return SmokeParams.from_material(material)

    # ------------------------------------------------------------------ protocol
    @property
    def n_points(self) -> int:
        return self.solver.n_tracers + (self._rigid_part.n_points if self.rigid is not None else 0)

    @property
    def work_per_substep(self) -> int:
        return int(np.prod(self.solver.model.shape))

    @property
    def limiting_term(self) -> str:
        return self.solver.limiting_term

    def reset(self, scene: Scene, seed: int | None) -> None:
        old = self.scene.materials
        self.scene = scene
        if any(scene.materials[scene.bodies[i].material] != old[scene.bodies[i].material] for i in self.rigid_ids):
            self._build_rigid(scene, self.solver.dx)  # a new density or friction: new MuJoCo masses (same shapes)
        local, _, _ = self._tracer_births(scene, scene.bodies[self.smoke_id], self.solver.model.source_body,
                                          0 if seed is None else int(seed))
        self.solver.set_tracer_births(local)  # this seed's sampling (same rows, sources and birth times)
        poses = None
        if self.rigid is not None:
            self.rigid.reset()
            poses = self.rigid.poses()
        self.solver.reset(self._params(scene), poses)
        self._stats = None

    def set_forcing(self, forcing: Forcing) -> None:
        self.solver.set_forcing(np.asarray(forcing.wind_velocity_m_s, np.float64), forcing.source_scale)
        self._extra_speed = forcing.extra_speed_m_s
        self._wrench = None
        if self.rigid is not None:
            wrench = np.zeros((len(self.rigid_ids), 6))
            wrench[:, :3] = self.rigid_model.mass_kg[:, None] * forcing.body_accel_m_s2[self.rigid_ids]
            self._wrench = wrench if np.any(wrench) else None

    def substeps_for_frame(self, frame_dt: float) -> int:
        velocities = None if self.rigid is None else self.rigid.velocities()
        return self.solver.substeps_for_frame(frame_dt, self._extra_speed, velocities)

    def advance(self, frame_dt: float, substeps: int) -> SmokeFrameStats:
        start = end = velocities = None
        if self.rigid is not None:
            start = self.rigid.poses()
            steps = self.rigid.stable_substeps(frame_dt)
            for _ in range(steps):
                self.rigid.step(frame_dt / steps, self._wrench)
            end, velocities = self.rigid.poses(), self.rigid.velocities()
        self._stats = self.solver.advance(frame_dt, substeps, start, end, velocities)
        return self._stats

    def likely_cause(self) -> str:
        return ("likely cause: the smoke moved too fast for its substeps (a very hot source, strong buoyancy, wind or "
                "vorticity confinement); lower them, or use a preset (or a custom QualityPreset) with a smaller smoke_cfl")

    def advice(self, cause: str) -> str:
        return ADVICE.get(cause, ADVICE["motion"])

    def snapshot(self) -> Snapshot:
        smoke: Smoke = self.scene.bodies[self.smoke_id]
        n = self.solver.n_tracers
        model = self.solver.model
        volume = SmokeVolume(self.smoke_id, self.solver.density(), np.asarray(model.origin_m, np.float64), model.dx_m,
                             smoke.color, smoke.extinction_per_m)
        positions, velocities, alive = self.solver.tracers()
        part = Snapshot(
            positions_m=positions,
            velocities_m_s=velocities,
            body_id=np.full(n, self.smoke_id, np.int32),
            material_id=np.full(n, self._material_id, np.int32),
            colors=np.tile(np.float32(smoke.color), (n, 1)),
            radius_m=0.5 * model.dx_m,
            point_kind=np.full(n, POINT_SMOKE_TRACER, np.uint8),
            alive=alive,
            volumes=(volume,),
        )
        if self.rigid is None:
            return part
        return concatenate((part, self._rigid_part(self.rigid, self.scene)))

    def telemetry(self, stats: SmokeFrameStats | None) -> dict:
        if stats is None:
            return {"substeps": 0, "dt_s": 0.0, "pressure_iterations": 0, "pressure_residual": 0.0, "pressure_pockets": 0,
                    "smoke_mass": 0.0, "tracers_alive": int(self.solver.tracer_alive().sum())}
        out = asdict(stats)
        out.pop("limiting_term", None)
        if self.rigid is not None:
            out.update(rigid_telemetry(self.rigid))
        return out

    def state_shapes(self) -> dict[str, tuple[int, ...]]:
        return {key: np.shape(value) for key, value in self.get_state().items()}

    def get_state(self) -> dict[str, np.ndarray]:
        return checkpoint(STATE_PREFIX, self.solver, self.rigid)

    def set_state(self, arrays: dict[str, np.ndarray]) -> None:
        restore(STATE_PREFIX, self.solver, self.rigid, arrays)
