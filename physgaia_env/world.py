"""World: the solvers a scene needs, advanced frame by frame, with divergence checks.

`World` reads a `Scene`, builds only the solvers its materials name (today: MPM; a scene
with another material is rejected up front instead of half-running), applies the action,
advances one frame in CFL-sized substeps and turns solver failures into
`SimulationDivergedError` / `SimulationLimitError` messages that name the scene, the frame,
the likely cause and a fix. No NaN leaves the world: every frame's state is checked.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from .quality import QualityPreset
from .scene import Muscle, Scene
from .solvers import mpm_scene
from .solvers.mpm import DivergenceError, FrameStats, MPMSolver, SubstepLimitError

IMPLEMENTED_SOLVERS = frozenset({"mpm"})
#: A substep may move a particle at most this many cells; beyond it the explicit step failed.
MAX_REALISED_CFL = 1.0
#: Volume ratio limits (J = det F) beyond which the material has collapsed or exploded.
JACOBIAN_RANGE = (0.02, 50.0)


class SimulationError(RuntimeError):
    """Base class: the simulation could not produce a valid frame."""


class SimulationDivergedError(SimulationError):
    """The state became non-finite or unphysical; the message names scene, frame and cause."""


class SimulationLimitError(SimulationError):
    """The requested parameters need more substeps per frame than the preset allows."""


@dataclass(frozen=True)
class Snapshot:
    """What renderers and ground truth read after a frame (canonical particle order)."""

    positions_m: np.ndarray
    velocities_m_s: np.ndarray
    body_id: np.ndarray
    material_id: np.ndarray
    colors: np.ndarray
    radius_m: float


class World:
    """Compose the solvers of `scene` at `preset`. Build once; `reset(scene, seed)` reuses kernels."""

    def __init__(self, scene: Scene, preset: QualityPreset):
        missing = scene.solvers - IMPLEMENTED_SOLVERS
        if missing:
            raise NotImplementedError(
                f"scene {scene.name!r} needs solver(s) {sorted(missing)}, which are not implemented yet; "
                f"implemented: {sorted(IMPLEMENTED_SOLVERS)}"
            )
        self.preset = preset
        self.scene = scene
        self.layout = mpm_scene.particle_layout(scene, preset)
        self.material_names, _ = mpm_scene.material_table(scene)
        self.solver = self._build_solver(scene)
        self._muscles = [a for a in scene.actuators if isinstance(a, Muscle)]
        self._body_index = {b.name: i for i, b in enumerate(scene.bodies)}
        starts = np.cumsum([0] + [a.action_size for a in scene.actuators])
        self._action_slots = list(zip(scene.actuators, starts[:-1].tolist()))
        self.frame = 0
        self.last_stats: FrameStats | None = None

    def _build_solver(self, scene: Scene) -> MPMSolver:
        return MPMSolver(
            mpm_scene.build_mpm_model(scene, self.preset, self.layout, seed=0),
            cfl=self.preset.cfl,
            max_substeps_per_frame=self.preset.max_substeps_per_frame,
        )

    @property
    def n_particles(self) -> int:
        return self.solver.n

    def reset(self, scene: Scene, seed: int | None) -> None:
        """Restart from frame 0 with `scene`'s parameters (same geometry) and a particle seed."""
        if [b.name for b in scene.bodies] != [b.name for b in self.scene.bodies]:
            raise ValueError("World.reset needs a scene with the same bodies; build a new World for new geometry")
        self.scene = scene
        table = mpm_scene.material_table(scene)[1]
        if not self.solver.accepts(table):  # e.g. viscosity added to an inviscid scene: other kernels
            self.solver = self._build_solver(scene)
        self.solver.set_materials(table)
        self.solver.reset(*mpm_scene.initial_state(scene, self.layout, seed))
        self.frame = 0
        self.last_stats = None

    def _apply_action(self, action: np.ndarray) -> float:
        """Set muscle levels and body forces for this frame; returns the speed they can add."""
        time_s = self.frame * self.scene.frame_dt_s
        levels = np.zeros(max(len(self._muscles), 1))
        accel = np.zeros((len(self.scene.bodies), 3))
        extra = 0.0
        for actuator, start in self._action_slots:
            part = action[start : start + actuator.action_size]
            if isinstance(actuator, Muscle):
                levels[self._muscles.index(actuator)] = np.clip(actuator.canonical_level(time_s) + part[0], -1.0, 1.0)
            else:
                accel[self._body_index[actuator.body]] += part * actuator.max_accel_m_s2
                extra = max(extra, actuator.max_accel_m_s2 * float(np.abs(part).max()) * self.scene.frame_dt_s)
        self.solver.set_actuation(levels, accel)
        return extra

    def advance(self, action: np.ndarray) -> FrameStats:
        """Advance one frame (1 / fps seconds) under `action`; raises SimulationError on failure."""
        extra_speed = self._apply_action(np.asarray(action, dtype=np.float64))
        where = f"scene {self.scene.name!r}, frame {self.frame + 1} (quality {self.preset.name!r})"
        try:
            stats = self.solver.advance(self.scene.frame_dt_s, extra_speed)
        except SubstepLimitError as error:
            raise SimulationLimitError(
                f"{where}: {error}. The materials are too stiff or viscous for explicit integration at this "
                "quality: lower youngs_modulus_pa or the viscosity, or choose a coarser quality preset"
            ) from None
        except DivergenceError as error:
            raise SimulationDivergedError(f"{where}: {error}; {self._likely_cause()}") from None
        self._check(stats, where)
        self.frame += 1
        self.last_stats = stats
        return stats

    def _likely_cause(self) -> str:
        params = ", ".join(
            f"{name}: E={m.youngs_modulus_pa:.3g} Pa, nu={m.poissons_ratio:.3g}" for name, m in self.scene.materials.items()
        )
        return (
            f"likely cause: the explicit time step is unstable for these materials ({params}); "
            "use quality='reference' (smaller CFL number), lower the stiffness, or reduce actuation/forces"
        )

    def _check(self, stats: FrameStats, where: str) -> None:
        realised = stats.dt_s * stats.max_speed_m_s / self.solver.dx
        if realised > MAX_REALISED_CFL:
            raise SimulationDivergedError(
                f"{where}: particles moved {realised:.2f} cells in one substep (max speed {stats.max_speed_m_s:.3g} m/s); "
                f"{self._likely_cause()}"
            )
        lo, hi = JACOBIAN_RANGE
        if stats.min_jacobian < lo or stats.max_jacobian > hi:
            raise SimulationDivergedError(
                f"{where}: volume ratio J = det F reached [{stats.min_jacobian:.3g}, {stats.max_jacobian:.3g}], "
                f"outside [{lo}, {hi}] (material collapsed or exploded); {self._likely_cause()}"
            )

    def snapshot(self) -> Snapshot:
        return Snapshot(
            positions_m=self.solver.positions(),
            velocities_m_s=self.solver.velocities(),
            body_id=self.layout.body_id,
            material_id=self.layout.material_id,
            colors=self.layout.colors,
            radius_m=self.layout.spacing_m * self.preset.render_radius_factor,
        )

    def telemetry(self) -> dict:
        """Last frame's solver telemetry as plain numbers (empty before the first step)."""
        if self.last_stats is None:
            return {"substeps": 0, "dt_s": 0.0, "max_cfl": 0.0, "kinetic_energy_j": 0.0}
        return asdict(self.last_stats)

    def get_state(self) -> dict:
        """Checkpoint of the dynamic state (frame included) for counterfactual runs."""
        return {"frame": self.frame, **self.solver.get_state()}

    def set_state(self, state: dict) -> None:
        self.frame = int(state["frame"])
        self.solver.set_state(state)
