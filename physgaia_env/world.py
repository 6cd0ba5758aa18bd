"""World: the solvers a scene needs, advanced frame by frame, with divergence checks.

`World` reads a `Scene`, builds only the solvers its materials name (today: MPM; a scene
with another material is rejected up front instead of half-running), applies the action,
advances one frame in CFL-sized substeps and turns solver failures into
`SimulationDivergedError` / `SimulationLimitError` messages that name the scene, the frame,
the likely cause and a fix. No NaN leaves the world: every frame's state is checked.
"""

from __future__ import annotations

import numbers
import os
import time
import warnings
from collections.abc import Mapping
from dataclasses import asdict, dataclass

import numpy as np

from .quality import PRESETS, QualityPreset
from .scene import Muscle, Scene
from .solvers import mpm_scene
from .solvers.mpm import DivergenceError, FrameStats, MPMSolver, SubstepLimitError

IMPLEMENTED_SOLVERS = frozenset({"mpm"})
#: A substep may move a particle at most this many cells; beyond it the explicit step failed.
MAX_REALISED_CFL = 1.0
#: Volume ratio limits (J = det F) beyond which the material has collapsed or exploded.
JACOBIAN_RANGE = (0.02, 50.0)


#: A frame whose estimated simulation time exceeds this many seconds warns before it runs.
SLOW_FRAME_WARNING_S = 60.0
#: Particle-substeps per second assumed per CPU core before the first frame is measured (the MPM
#: kernels reach about 1e7 on 2 cores, README); on CUDA a conservative 1e9 in all.
PRIOR_RATE_PER_CPU_CORE = 5e6
PRIOR_RATE_CUDA = 1e9
_ADVICE = {
    "stiffness": "the materials' elastic wave speed sets the step: lower youngs_modulus_pa (or raise the density)",
    "viscosity": "explicit viscosity sets the step: lower shear_viscosity_pa_s / bulk_viscosity_pa_s",
    "motion": "the particles' speed sets the step: bodies move unusually fast (thrown too hard, or the run is blowing up)",
    "forcing": "the speed gravity and this frame's action can add sets the step: reduce the action (push) magnitude",
}
#: Keys of a `World.get_state` checkpoint and each array's shape for n particles.
_STATE_SHAPES = {"x": (3,), "v": (3,), "C": (3, 3), "F": (3, 3), "q": (4,)}


class SlowFrameWarning(UserWarning):
    """The next frame is estimated to take longer than `SLOW_FRAME_WARNING_S` to simulate."""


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
        self._rate = _prior_rate()  # particle-substeps per second, measured after each frame
        self._warned_slow = False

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
        self._warned_slow = False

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
        """Advance one frame (1 / fps seconds) under `action`; raises SimulationError on failure.

        Before the frame runs, its cost is estimated from its substep count and the measured
        throughput: a frame estimated above `SLOW_FRAME_WARNING_S` warns (`SlowFrameWarning`,
        once per episode) with the estimate and what makes it slow.
        """
        extra_speed = self._apply_action(np.asarray(action, dtype=np.float64))
        where = f"scene {self.scene.name!r}, frame {self.frame + 1} (quality {self.preset.name!r})"
        try:
            substeps = self.solver.substeps_for_frame(self.scene.frame_dt_s, extra_speed)
            self._warn_if_slow(substeps, where)
            start = time.perf_counter()
            stats = self.solver.advance(self.scene.frame_dt_s, substeps=substeps)
        except SubstepLimitError as error:
            raise SimulationLimitError(f"{where}: {error}. {self._limit_advice(error.cause)}") from None
        except DivergenceError as error:
            raise SimulationDivergedError(f"{where}: {error}; {self._likely_cause()}") from None
        self._rate = substeps * self.n_particles / max(time.perf_counter() - start, 1e-9)
        self._check(stats, where)
        self.frame += 1
        self.last_stats = stats
        return stats

    def estimated_frame_seconds(self, substeps: int) -> float:
        """Simulation seconds a frame of `substeps` substeps will take, from the last frame's throughput."""
        return substeps * self.n_particles / self._rate

    def _warn_if_slow(self, substeps: int, where: str) -> None:
        seconds = self.estimated_frame_seconds(substeps)
        if seconds > SLOW_FRAME_WARNING_S and not self._warned_slow:
            self._warned_slow = True
            warnings.warn(
                f"{where} needs {substeps} substeps for {self.n_particles} particles: about {seconds:.0f} s "
                f"to simulate, and later frames likely as long. {self._limit_advice(self.solver.limiting_term)}",
                SlowFrameWarning,
                stacklevel=3,
            )

    def _limit_advice(self, cause: str) -> str:
        """What to change when `cause` makes the substep count too large (see SubstepLimitError)."""
        coarser = [p for p in PRESETS.values() if p.grid_cells < self.preset.grid_cells]
        if coarser:
            next_coarser = max(coarser, key=lambda p: p.grid_cells)
            preset = f"or choose quality={next_coarser.name!r} (a coarser grid takes fewer, longer substeps)"
        else:
            preset = (
                f"{self.preset.name!r} is already the coarsest preset; a custom QualityPreset with a larger "
                "max_substeps_per_frame accepts the cost"
            )
        return f"Fix: {_ADVICE[cause]}, {preset}"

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
        if stats.min_jacobian < lo:
            raise SimulationDivergedError(
                f"{where}: volume ratio J = det F fell to {stats.min_jacobian:.3g}, below {lo}: the material "
                f"collapsed. It is too soft to carry its load (its weight, impacts or the push): raise "
                f"youngs_modulus_pa or poissons_ratio, or reduce the push; {self._likely_cause()}"
            )
        if stats.max_jacobian > hi:
            raise SimulationDivergedError(
                f"{where}: volume ratio J = det F reached {stats.max_jacobian:.3g}, above {hi}: the material "
                f"exploded; {self._likely_cause()}"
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
        """Checkpoint of the dynamic state for counterfactual runs: the scene and preset it belongs
        to, the frame, and the particle arrays in canonical order."""
        return {"scene": self.scene.name, "quality": self.preset.name, "frame": self.frame, **self.solver.get_state()}

    def set_state(self, state: Mapping) -> None:
        """Restore a `get_state` checkpoint of this scene and preset; anything else is refused
        (ValueError naming the key) before the solver's state is touched."""
        if not isinstance(state, Mapping):
            raise ValueError(f"set_state needs the dict returned by get_state(), got {type(state).__name__}")
        missing = sorted({"scene", "quality", "frame", *_STATE_SHAPES} - set(state))
        if missing:
            raise ValueError(f"set_state: the state lacks {missing}; pass a dict returned by get_state() of this env")
        if (state["scene"], state["quality"]) != (self.scene.name, self.preset.name):
            raise ValueError(
                f"set_state: the state is from scene {state['scene']!r} at quality {state['quality']!r}, this world "
                f"simulates {self.scene.name!r} at {self.preset.name!r}; restore it into an env made like the one that saved it"
            )
        frame = state["frame"]
        if isinstance(frame, (bool, np.bool_)) or not isinstance(frame, numbers.Integral) or frame < 0:
            raise ValueError(f"set_state: 'frame' must be a non-negative integer, got {frame!r}")
        arrays = {}
        for key, shape in _STATE_SHAPES.items():
            value = np.asarray(state[key])
            expected = (self.n_particles, *shape)
            if value.shape != expected or value.dtype.kind not in "fiu":
                raise ValueError(
                    f"set_state: {key!r} must be a numeric array of shape {expected} for this scene's "
                    f"{self.n_particles} particles, got {value.dtype} {value.shape}"
                )
            if not np.isfinite(value).all():
                raise ValueError(f"set_state: {key!r} holds non-finite values; the checkpoint is corrupt")
            arrays[key] = value
        self.frame = int(frame)
        self.solver.set_state(arrays)


def _prior_rate() -> float:
    """Throughput assumed before a world has measured its own (see PRIOR_RATE_*)."""
    import taichi as ti

    if ti.lang.impl.current_cfg().arch in (ti.x64, ti.arm64):
        return PRIOR_RATE_PER_CPU_CORE * (os.cpu_count() or 1)
    return PRIOR_RATE_CUDA
