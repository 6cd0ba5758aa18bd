"""The liquid family: a scene's `Liquid` as APIC/FLIP particles (`solvers.flip`) with the scene's
MuJoCo `RigidBody`s inside its pressure solve, behind `solvers.family`.

Grid: the scene's domain, `QualityPreset.grid_cells` cells along its longest side, closed walls
(a tank). Particles: 2 x 2 x 2 per cell on a lattice inside the liquid's initial shape and
outside every collider and rigid body, jittered by the episode seed (the oracle is another
seed: another sampling of the same liquid); each `Jet` owns a block of rows, born layer by layer
at its nozzle (persistent ids; rows not yet born are not `alive`). The capacity of a jet is what
it can emit over the scene's duration at its fastest (`JetControl` included).

Rigid bodies (Ship, Cereal) are MuJoCo bodies stepped every liquid substep with the impulse of
the coupled pressure solve; they contribute fixed surface points (`POINT_RIGID_SURFACE`), posed
meshes and poses to the snapshot, as in the cloth family.
"""

from __future__ import annotations

import math
from dataclasses import asdict

import numpy as np

from ..quality import QualityPreset
from ..scene import JetControl, Liquid, RigidBody, Scene
from ..snapshot import POINT_LIQUID, Snapshot, concatenate
from .family import Forcing
from .family_state import checkpoint, restore, rigid_telemetry
from .flip import FAR, FlipModel, FlipSolver, LiquidFrameStats
from .layout_cache import cached, collider_fields
from .rigid_snapshot import RigidSnapshot

#: Initial particles and jet samples are jittered by up to this fraction of their spacing.
JITTER_FRACTION = 0.3
#: Keys of this family's checkpoint start with this.
STATE_PREFIX = "flip/"
ADVICE = {
    "motion": "the liquid's speed sets the step: lower the push, the drop height or the jets' speed",
    "gravity": "gravity's speed gain within a step sets it (fine grids): a coarser preset takes fewer substeps",
    "jet": "the jets' speed sets the step: lower Jet.speed_m_s or the JetControl action",
    "rigid_motion": "a rigid body's speed sets the step: reduce its push or drop height",
}


def _lattice(lo: np.ndarray, hi: np.ndarray, origin: np.ndarray, h: float) -> np.ndarray:
    """Points origin + (i + 1/2) h inside the box [lo, hi]."""
    first = np.ceil((lo - origin) / h - 0.5).astype(int)
    last = np.floor((hi - origin) / h - 0.5).astype(int)
    axes = [origin[d] + (np.arange(first[d], last[d] + 1) + 0.5) * h for d in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
    return grid.reshape(-1, 3)


def _disc(direction: np.ndarray, radius: float, h: float) -> np.ndarray:
    """Offsets of a square lattice of spacing h in the disc of `radius` perpendicular to `direction`."""
    helper = np.eye(3)[int(np.argmin(np.abs(direction)))]
    u = np.cross(direction, helper)
    u /= np.linalg.norm(u)
    w = np.cross(direction, u)
    n = int(math.floor(radius / h))
    steps = (np.arange(-n, n + 1)) * h
    a, b = np.meshgrid(steps, steps, indexing="ij")
    keep = a**2 + b**2 <= radius**2 + 1e-12
    return a[keep][:, None] * u + b[keep][:, None] * w


class LiquidFamily:
    """The scene's `Liquid` in one `FlipSolver`, with its rigid bodies in MuJoCo."""

    points_name = "liquid particles"
    name = "flip"
    #: World checkpoints each frame and reruns one that raises `TimeStepError` with more substeps
    #: (the checkpoint costs about 1 % of a draft Cereal frame).
    retries_time_step = True

    def __init__(self, scene: Scene, preset: QualityPreset):
        liquids = [i for i, b in enumerate(scene.bodies) if isinstance(b, Liquid)]
        if len(liquids) != 1:
            raise ValueError(f"scene {scene.name!r} has {len(liquids)} Liquid bodies; the FLIP solver simulates one "
                             "liquid per scene (one density in its pressure solve): merge them into one Liquid")
        self.liquid_id = liquids[0]
        self.scene = scene
        self.preset = preset
        self.rigid_ids = [i for i, b in enumerate(scene.bodies) if isinstance(b, RigidBody)]
        lo, hi = np.asarray(scene.domain_lo_m), np.asarray(scene.domain_hi_m)
        dx = float((hi - lo).max()) / preset.grid_cells
        shape = tuple(int(n) for n in np.maximum(np.ceil((hi - lo) / dx - 1e-9), 4))
        self.rigid_model = self._rigid_model(scene, dx) if self.rigid_ids else None
        model = self._model(scene, lo, dx, shape)
        self.solver = FlipSolver(model, cfl=preset.liquid_cfl, pressure_tolerance=preset.pressure_tolerance,
                                 max_substeps_per_frame=preset.max_substeps_per_frame)
        self.rigid = None
        if self.rigid_ids:
            from .rigid import RigidSolver

            self.rigid = RigidSolver(self.rigid_model, max_substeps_per_frame=preset.max_substeps_per_frame)
        self._material_id = sorted(scene.materials).index(scene.bodies[self.liquid_id].material)
        self._rigid_part = RigidSnapshot(scene, self.rigid_ids, self.rigid_model) if self.rigid_ids else None
        self._wrench = None
        self._stats: LiquidFrameStats | None = None

    # ------------------------------------------------------------------ building
    def _rigid_model(self, scene: Scene, dx: float):
        from .rigid import DEFAULT_CONTACT_TIME_CONSTANT_S, make_rigid_model

        bodies = [scene.bodies[i] for i in self.rigid_ids]
        return make_rigid_model(bodies, scene.materials, scene.colliders, scene.gravity_m_s2,
                                timestep_s=0.5 * DEFAULT_CONTACT_TIME_CONSTANT_S, sdf_dx_m=dx / 4, sdf_margin_m=2 * dx)

    def _model(self, scene: Scene, origin: np.ndarray, dx: float, shape: tuple) -> FlipModel:
        liquid: Liquid = scene.bodies[self.liquid_id]
        material = scene.materials[liquid.material]
        h = dx / 2
        nodes = tuple(n + 1 for n in shape)
        sdf, _, _ = collider_fields(scene.colliders, origin, dx, nodes)
        if sdf is None:
            sdf = np.full(nodes, FAR, np.float32)
        initial = np.zeros((0, 3)) if liquid.shape is None else self._initial_particles(liquid, origin, dx, shape, sdf)
        rows = [initial]
        jet_rows, centres, directions, speeds, windows = [], [], [], [], []
        start = len(initial)
        disc_size = None
        scale = {a.body: 1.0 + a.max_change_fraction for a in scene.actuators if isinstance(a, JetControl)}
        for jet in liquid.jets:
            direction = np.asarray(jet.direction)
            disc = _disc(direction, jet.radius_m, h)
            if disc_size is not None and len(disc) != disc_size:
                raise ValueError(f"scene {scene.name!r}: the jets of {liquid.name!r} must have the same radius "
                                 "(one disc lattice for all)")
            disc_size = len(disc)
            active = min(jet.stop_s, scene.duration_s) - jet.start_s
            layers = int(math.ceil(jet.speed_m_s * scale.get(liquid.name, 1.0) * max(active, 0.0) / h)) + 2
            rows.append(np.tile(np.asarray(jet.centre_m) + disc, (layers, 1)))
            jet_rows.append((start, start + layers * len(disc)))
            start += layers * len(disc)
            centres.append(jet.centre_m)
            directions.append(direction)
            speeds.append(jet.speed_m_s)
            windows.append((jet.start_s, jet.stop_s))
        birth = np.concatenate(rows).astype(np.float32)
        if not len(birth):
            raise ValueError(f"scene {scene.name!r}: liquid {liquid.name!r} has no particle at this resolution "
                             f"(dx {dx:.3g} m): its shape lies inside colliders or is thinner than a cell")
        return FlipModel(
            origin_m=np.asarray(origin, np.float64), dx_m=dx, shape=shape, density_kg_m3=material.density_kg_m3,
            kinematic_viscosity_m2_s=material.kinematic_viscosity_m2_s, gravity_m_s2=np.asarray(scene.gravity_m_s2),
            birth_position_m=birth, jet_rows=np.asarray(jet_rows, np.int64).reshape(-1, 2), jet_disc=disc_size or 1,
            jet_centre_m=np.asarray(centres, np.float64).reshape(-1, 3),
            jet_direction=np.asarray(directions, np.float64).reshape(-1, 3),
            jet_speed_m_s=np.asarray(speeds, np.float64), jet_window_s=np.asarray(windows, np.float64).reshape(-1, 2),
            static_sdf_nodes=sdf, n_initial=len(initial), rigid=self.rigid_model,
        )

    def _initial_particles(self, liquid: Liquid, origin: np.ndarray, dx: float, shape: tuple, sdf: np.ndarray) -> np.ndarray:
        """(N, 3) float64 lattice points (spacing dx / 2) inside the liquid's shape and the grid, clear
        of colliders and rigid bodies; cached on disk like the MPM layouts (`layout_cache`), keyed by
        the shapes and the grid."""
        h = dx / 2

        def compute() -> dict[str, np.ndarray]:
            s_lo, s_hi = liquid.shape.bounds()
            top = origin + np.asarray(shape) * dx
            points = _lattice(np.maximum(s_lo, origin), np.minimum(s_hi, top), origin, h)
            inside = liquid.shape.sdf(points) < 0.0
            inside &= self._outside_solids(points, sdf, origin, dx, h)
            return {"points": points[inside]}

        def accept(arrays):
            points = arrays.get("points")
            valid = set(arrays) == {"points"} and points.dtype == np.float64 and points.ndim == 2 and points.shape[1] == 3
            return points if valid else None

        solids = ([c.shape for c in self.scene.colliders], [self.scene.bodies[i].shape for i in self.rigid_ids])
        return cached(("flip_initial_particles", liquid.shape, solids, np.asarray(origin, np.float64), float(dx), shape),
                      compute, accept)

    def _outside_solids(self, points: np.ndarray, sdf: np.ndarray, origin, dx: float, h: float) -> np.ndarray:
        """Points at least a quarter of a particle spacing outside every collider and rigid body
        (a lattice point sits half a spacing from a wall it fills up to)."""
        from scipy.ndimage import map_coordinates

        coords = ((points - origin) / dx).T
        keep = map_coordinates(sdf, coords, order=1, mode="nearest") >= 0.25 * h
        for i in self.rigid_ids:
            keep &= self.scene.bodies[i].shape.sdf(points) >= 0.25 * h
        return keep

    # ------------------------------------------------------------------ protocol
    @property
    def n_points(self) -> int:
        return self.solver.n + (self._rigid_part.n_points if self.rigid is not None else 0)

    @property
    def work_per_substep(self) -> int:
        return max(int(self.solver.alive.to_numpy().sum()), 1) if self._stats is None else max(self._stats.particles, 1)

    @property
    def limiting_term(self) -> str:
        return self.solver.limiting_term

    def reset(self, scene: Scene, seed: int | None) -> None:
        old = self.scene.materials
        self.scene = scene
        liquid = scene.bodies[self.liquid_id]
        material = scene.materials[liquid.material]
        if material != old[liquid.material]:
            self.solver.model.density_kg_m3 = material.density_kg_m3
            if material.kinematic_viscosity_m2_s > 0 and self.solver.viscosity is None:  # its kernels are new
                self.solver = FlipSolver(self.solver.model, cfl=self.preset.liquid_cfl,
                                         pressure_tolerance=self.preset.pressure_tolerance,
                                         max_substeps_per_frame=self.preset.max_substeps_per_frame)
            self.solver.model.kinematic_viscosity_m2_s = material.kinematic_viscosity_m2_s
        if self.rigid is not None:
            if any(scene.materials[scene.bodies[i].material] != old[scene.bodies[i].material] for i in self.rigid_ids):
                from .rigid import RigidSolver

                self.rigid_model = self._rigid_model(scene, self.solver.dx)
                self.solver.model.rigid = self.rigid_model
                self.rigid = RigidSolver(self.rigid_model, max_substeps_per_frame=self.preset.max_substeps_per_frame)
            self.rigid.reset()
        rng = np.random.default_rng(0 if seed is None else int(seed))
        h = self.solver.model.spacing_m
        jitter = rng.uniform(-JITTER_FRACTION * h, JITTER_FRACTION * h, size=(self.solver.n, 3))
        self.solver.reset(jitter, liquid.initial_velocity_m_s)
        self.solver.refresh_density(self.rigid)  # the volume telemetry at reset describes this episode
        self._stats = None

    def set_forcing(self, forcing: Forcing) -> None:
        self.solver.set_forcing(forcing.body_accel_m_s2[self.liquid_id], forcing.jet_scale)
        self._extra_speed = forcing.extra_speed_m_s
        self._wrench = None
        if self.rigid is not None:
            wrench = np.zeros((len(self.rigid_ids), 6))
            wrench[:, :3] = self.rigid_model.mass_kg[:, None] * forcing.body_accel_m_s2[self.rigid_ids]
            self._wrench = wrench if np.any(wrench) else None

    def substeps_for_frame(self, frame_dt: float) -> int:
        return self.solver.substeps_for_frame(frame_dt, self._extra_speed, self.rigid)

    def advance(self, frame_dt: float, substeps: int, time_step_factor: int = 1) -> LiquidFrameStats:
        self._stats = self.solver.advance(frame_dt, substeps, self.rigid, self._wrench,
                                          time_step_factor=time_step_factor)
        return self._stats

    def likely_cause(self) -> str:
        return ("likely cause: the liquid (or a body in it) moved too fast or too violently for its substeps; lower "
                "the push, the jets' speed or a body's drop height, or use a preset (or a custom QualityPreset) with "
                "a smaller liquid_cfl")

    def advice(self, cause: str) -> str:
        return ADVICE.get(cause, ADVICE["motion"])

    def snapshot(self) -> Snapshot:
        n = self.solver.n
        liquid = self.scene.bodies[self.liquid_id]
        positions, velocities, alive = self.solver.particles()
        part = Snapshot(
            positions_m=positions,
            velocities_m_s=velocities,
            body_id=np.full(n, self.liquid_id, np.int32),
            material_id=np.full(n, self._material_id, np.int32),
            colors=np.tile(np.float32(liquid.color), (n, 1)),
            radius_m=self.solver.model.spacing_m,
            point_kind=np.full(n, POINT_LIQUID, np.uint8),
            alive=alive,
        )
        if self.rigid is None:
            return part
        return concatenate((part, self._rigid_part(self.rigid, self.scene)))

    def telemetry(self, stats: LiquidFrameStats | None) -> dict:
        if stats is None:
            return {"substeps": 0, "dt_s": 0.0, "pressure_iterations": 0, "pressure_residual": 0.0, "pressure_pockets": 0,
                    "liquid_volume_m3": self.solver.liquid_volume_m3(), "kinetic_energy_j": 0.0}
        out = asdict(stats)
        out.pop("limiting_term")
        out["momentum_kg_m_s"] = list(out["momentum_kg_m_s"])
        if self.rigid is not None:
            out.update(rigid_telemetry(self.rigid))
            out["rigid_fluid_force_n"] = self.solver.last_fluid_wrench[:, :3].tolist()
        return out

    def state_shapes(self) -> dict[str, tuple[int, ...]]:
        return {key: np.shape(value) for key, value in self.get_state().items()}

    def get_state(self) -> dict[str, np.ndarray]:
        return checkpoint(STATE_PREFIX, self.solver, self.rigid)

    def set_state(self, arrays: dict[str, np.ndarray]) -> None:
        restore(STATE_PREFIX, self.solver, self.rigid, arrays)
