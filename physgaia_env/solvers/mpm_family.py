"""The MPM family: a scene's `Body`s as MLS-MPM particles (`solvers.mpm`), behind `solvers.family`.

Owns the particle layout (`mpm_scene`), the solver, the muscles' and pushes' forcing, and the
checks that turn a failing explicit step into a `DivergenceError` naming the cause: particles
moving more than `MAX_REALISED_CFL` cells per substep, or det F leaving `JACOBIAN_RANGE`
(collapse: too soft for its load; explosion).
"""

from __future__ import annotations

from dataclasses import asdict

import numpy as np

from ..quality import QualityPreset
from ..scene import Scene
from ..snapshot import Snapshot
from . import mpm_scene
from .family import Forcing
from .mpm import DivergenceError, FrameStats, MPMSolver

#: A substep may move a particle at most this many cells; beyond it the explicit step failed.
MAX_REALISED_CFL = 1.0
#: Volume ratio limits (J = det F) beyond which the material has collapsed or exploded.
JACOBIAN_RANGE = (0.02, 50.0)
ADVICE = {
    "stiffness": "the materials' elastic wave speed sets the step: lower youngs_modulus_pa (or raise the density)",
    "viscosity": "explicit viscosity sets the step: lower shear_viscosity_pa_s / bulk_viscosity_pa_s",
    "motion": "the particles' speed sets the step: bodies move unusually fast (thrown too hard, or the run is blowing up)",
    "forcing": "the speed gravity and this frame's action can add sets the step: reduce the action (push) magnitude",
}
#: Keys of the MPM part of a `World.get_state` checkpoint and each array's shape per particle.
STATE_SHAPES = {"x": (3,), "v": (3,), "C": (3, 3), "F": (3, 3), "q": (4,)}


class MPMFamily:
    """All `Body`s of a scene in one `MPMSolver` (one grid over the scene's domain)."""

    points_name = "particles"  # what `work_per_substep` counts, in messages
    name = "mpm"
    #: No frame retry: the substep rule includes the speed the frame's gravity and actuation can
    #: add, no measured case has failed the realised-CFL check, and a checkpoint would cost 2 - 3 %
    #: of a draft frame.
    retries_time_step = False

    def __init__(self, scene: Scene, preset: QualityPreset):
        self.preset = preset
        self.scene = scene
        self.layout = mpm_scene.particle_layout(scene, preset)
        self.solver = self._build_solver(scene)
        self._extra_speed = 0.0

    def _build_solver(self, scene: Scene) -> MPMSolver:
        return MPMSolver(
            mpm_scene.build_mpm_model(scene, self.preset, self.layout, seed=0),
            cfl=self.preset.cfl,
            max_substeps_per_frame=self.preset.max_substeps_per_frame,
        )

    @property
    def n_points(self) -> int:
        return self.solver.n

    @property
    def work_per_substep(self) -> int:
        return self.solver.n

    @property
    def limiting_term(self) -> str:
        return self.solver.limiting_term

    def reset(self, scene: Scene, seed: int | None) -> None:
        self.scene = scene
        table = mpm_scene.material_table(scene)[1]
        if not self.solver.accepts(table):  # e.g. viscosity added to an inviscid scene: other kernels
            self.solver = self._build_solver(scene)
        self.solver.set_materials(table)
        self.solver.reset(*mpm_scene.initial_state(scene, self.layout, seed))

    def set_forcing(self, forcing: Forcing) -> None:
        self.solver.set_actuation(forcing.muscle_levels, forcing.body_accel_m_s2)
        self._extra_speed = forcing.extra_speed_m_s

    def substeps_for_frame(self, frame_dt: float) -> int:
        return self.solver.substeps_for_frame(frame_dt, self._extra_speed)

    def advance(self, frame_dt: float, substeps: int) -> FrameStats:
        stats = self.solver.advance(frame_dt, substeps=substeps)
        self._check(stats)
        return stats

    def _check(self, stats: FrameStats) -> None:
        realised = stats.dt_s * stats.max_speed_m_s / self.solver.dx
        if realised > MAX_REALISED_CFL:
            raise DivergenceError(
                f"particles moved {realised:.2f} cells in one substep (max speed {stats.max_speed_m_s:.3g} m/s)"
            )
        lo, hi = JACOBIAN_RANGE
        if stats.min_jacobian < lo:
            raise DivergenceError(
                f"volume ratio J = det F fell to {stats.min_jacobian:.3g}, below {lo}: the material collapsed. It is "
                "too soft to carry its load (its weight, impacts or the push): raise youngs_modulus_pa or "
                "poissons_ratio, or reduce the push"
            )
        if stats.max_jacobian > hi:
            raise DivergenceError(f"volume ratio J = det F reached {stats.max_jacobian:.3g}, above {hi}: the material exploded")

    def likely_cause(self) -> str:
        params = ", ".join(
            f"{name}: E={m.youngs_modulus_pa:.3g} Pa, nu={m.poissons_ratio:.3g}"
            for name, m in self.scene.materials.items()
            if m.solver == "mpm"
        )
        return (
            f"likely cause: the explicit time step is unstable for these materials ({params}); "
            "use quality='reference' (smaller CFL number), lower the stiffness, or reduce actuation/forces"
        )

    def advice(self, cause: str) -> str:
        return ADVICE[cause]

    def snapshot(self) -> Snapshot:
        return Snapshot(
            positions_m=self.solver.positions(),
            velocities_m_s=self.solver.velocities(),
            body_id=self.layout.body_id,
            material_id=self.layout.material_id,
            colors=self.layout.colors,
            radius_m=self.layout.spacing_m * self.preset.render_radius_factor,
        )

    def telemetry(self, stats: FrameStats | None) -> dict:
        if stats is None:
            return {"substeps": 0, "dt_s": 0.0, "max_cfl": 0.0, "kinetic_energy_j": 0.0}
        return asdict(stats)

    def state_shapes(self) -> dict[str, tuple[int, ...]]:
        return {key: (self.solver.n, *shape) for key, shape in STATE_SHAPES.items()}

    def get_state(self) -> dict[str, np.ndarray]:
        return self.solver.get_state()

    def set_state(self, arrays: dict[str, np.ndarray]) -> None:
        self.solver.set_state(arrays)
