"""World: the solver families a scene needs, advanced frame by frame, with divergence checks.

`World` reads a `Scene` and builds only the families its materials name (`solvers.family`: MPM
for `Body`s; XPBD cloth with the MuJoCo rigid bodies it is coupled to; FLIP for a `Liquid` with
the MuJoCo bodies inside its pressure solve; smoke for a `Smoke` with the MuJoCo bodies that
carry its sources), splits the action into a
`Forcing`, advances every family one frame in its own stable substeps and turns solver failures
into `SimulationDivergedError` / `SimulationLimitError` messages that name the scene, the
frame, the likely cause and a fix. No NaN leaves the world: every family checks its frame. A
frame that fails its time step (`TimeStepError`) in a family that checkpoints is rerun from its
start with more substeps (`TIME_STEP_FACTORS`) before it is reported.
`snapshot()` concatenates the families' ground truth (`physgaia_env.snapshot`).
"""

from __future__ import annotations

import numbers
import os
import time
import warnings
from collections.abc import Mapping

import numpy as np

from .quality import PRESETS, QualityPreset
from .scene import BodyForce, JetControl, Muscle, Scene, SourceControl, WindControl
from .snapshot import Snapshot, concatenate
from .solvers.family import Forcing
from .solvers.common import DivergenceError, SubstepLimitError, TimeStepError

#: Solver-family combinations World can simulate (a family's solvers, coupled inside it).
IMPLEMENTED_SOLVER_SETS = (
    frozenset({"mpm"}), frozenset({"xpbd"}), frozenset({"xpbd", "rigid"}), frozenset({"flip"}), frozenset({"flip", "rigid"}),
    frozenset({"smoke"}), frozenset({"smoke", "rigid"}),
)

#: Substep factors a frame that fails its time step (`TimeStepError`) is tried with, in order, by a
#: family that checkpoints (``retries_time_step``): the frame's own count, then twice and four times it.
TIME_STEP_FACTORS = (1, 2, 4)
#: A frame whose estimated simulation time exceeds this many seconds warns before it runs.
SLOW_FRAME_WARNING_S = 60.0
#: Point-substeps per second assumed per CPU core before the first frame is measured (the MPM
#: kernels reach about 1e7 on 2 cores, README); on CUDA a conservative 1e9 in all.
PRIOR_RATE_PER_CPU_CORE = 5e6
PRIOR_RATE_CUDA = 1e9


class SlowFrameWarning(UserWarning):
    """The next frame is estimated to take longer than `SLOW_FRAME_WARNING_S` to simulate."""


class SimulationError(RuntimeError):
    """Base class: the simulation could not produce a valid frame."""


class SimulationDivergedError(SimulationError):
    """The state became non-finite or unphysical; the message names scene, frame and cause."""


class SimulationLimitError(SimulationError):
    """The requested parameters need more substeps per frame than the preset allows."""


class World:
    """Compose the solver families of `scene` at `preset`. Build once; `reset(scene, seed)` reuses kernels."""

    def __init__(self, scene: Scene, preset: QualityPreset):
        if scene.solvers not in IMPLEMENTED_SOLVER_SETS:
            raise NotImplementedError(
                f"scene {scene.name!r} needs solver(s) {sorted(scene.solvers)}, a combination that is not implemented "
                f"yet; implemented: {[sorted(s) for s in IMPLEMENTED_SOLVER_SETS]}"
            )
        self.preset = preset
        self.scene = scene
        self.families = self._build_families(scene, preset)
        self._muscles = [a for a in scene.actuators if isinstance(a, Muscle)]
        self._body_index = {b.name: i for i, b in enumerate(scene.bodies)}
        starts = np.cumsum([0] + [a.action_size for a in scene.actuators])
        self._action_slots = list(zip(scene.actuators, starts[:-1].tolist()))
        self.frame = 0
        self.last_stats: dict | None = None
        self.time_step_retries: dict[str, int] = {}  # last frame's reruns per family that checkpoints
        self._rate = _prior_rate()  # point-substeps per second, measured after each frame
        self._compiled = False
        self._warned_slow = False

    @staticmethod
    def _build_families(scene: Scene, preset: QualityPreset) -> tuple:
        """One family per solver group; each imported only when the scene needs it (an MPM scene
        imports no MuJoCo, a cloth scene allocates no MPM grid)."""
        families = []
        if "mpm" in scene.solvers:
            from .solvers.mpm_family import MPMFamily

            families.append(MPMFamily(scene, preset))
        if "xpbd" in scene.solvers:
            from .solvers.cloth_family import ClothFamily

            families.append(ClothFamily(scene, preset))
        if "flip" in scene.solvers:
            from .solvers.liquid_family import LiquidFamily

            families.append(LiquidFamily(scene, preset))
        if "smoke" in scene.solvers:
            from .solvers.smoke_family import SmokeFamily

            families.append(SmokeFamily(scene, preset))
        return tuple(families)

    def family(self, name: str):
        """The family named `name` ("mpm", "xpbd", "flip", "smoke"); KeyError naming the scene's families."""
        for family in self.families:
            if family.name == name:
                return family
        raise KeyError(f"scene {self.scene.name!r} has no {name!r} solver family; it has {[f.name for f in self.families]}")

    @property
    def n_points(self) -> int:
        """Rows of the ground-truth point cloud (particles, cloth vertices, rigid surface points)."""
        return sum(family.n_points for family in self.families)

    @property
    def n_particles(self) -> int:
        """Alias of `n_points` (the ground truth is one point cloud whatever the solvers)."""
        return self.n_points

    def reset(self, scene: Scene, seed: int | None) -> None:
        """Restart from frame 0 with `scene`'s parameters (same geometry) and a seed."""
        if [b.name for b in scene.bodies] != [b.name for b in self.scene.bodies]:
            raise ValueError("World.reset needs a scene with the same bodies; build a new World for new geometry")
        self.scene = scene
        for family in self.families:
            family.reset(scene, seed)
        self.frame = 0
        self.last_stats = None
        self.time_step_retries = {}
        self._warned_slow = False

    def _forcing(self, action: np.ndarray) -> Forcing:
        """Muscle levels, body accelerations and the wind this frame's action asks for."""
        scene = self.scene
        time_s = self.frame * scene.frame_dt_s
        levels = np.zeros(max(len(self._muscles), 1))
        accel = np.zeros((len(scene.bodies), 3))
        wind = np.zeros(3) if scene.wind is None else np.asarray(scene.wind.velocity_m_s, dtype=np.float64)
        extra = 0.0
        jet = source = 1.0
        for actuator, start in self._action_slots:
            part = action[start : start + actuator.action_size]
            if isinstance(actuator, Muscle):
                levels[self._muscles.index(actuator)] = np.clip(actuator.canonical_level(time_s) + part[0], -1.0, 1.0)
            elif isinstance(actuator, WindControl):
                wind = wind + actuator.max_change_m_s * np.array([part[0], 0.0, part[1]])
            elif isinstance(actuator, JetControl):
                jet = 1.0 + actuator.max_change_fraction * float(part[0])
            elif isinstance(actuator, SourceControl):
                source = 1.0 + actuator.max_change_fraction * float(part[0])
            elif isinstance(actuator, BodyForce):
                accel[self._body_index[actuator.body]] += part * actuator.max_accel_m_s2
                extra = max(extra, actuator.max_accel_m_s2 * float(np.abs(part).max()) * scene.frame_dt_s)
        return Forcing(levels, accel, wind, extra, jet, source)

    def advance(self, action: np.ndarray) -> dict:
        """Advance one frame (1 / fps seconds) under `action`; raises SimulationError on failure.

        Before the frame runs, its cost is estimated from its substep count and the measured
        throughput: a frame estimated above `SLOW_FRAME_WARNING_S` warns (`SlowFrameWarning`,
        once per episode) with the estimate and what makes it slow. Returns each family's
        frame statistics by family name.
        """
        forcing = self._forcing(np.asarray(action, dtype=np.float64))
        where = f"scene {self.scene.name!r}, frame {self.frame + 1} (quality {self.preset.name!r})"
        stats = {}
        work = 0
        start = time.perf_counter()
        for family in self.families:
            family.set_forcing(forcing)
            try:
                stats[family.name], substeps = self._advance_family(family, where)
            except SubstepLimitError as error:
                raise SimulationLimitError(f"{where}: {error}. {self._limit_advice(family, error.cause)}") from None
            except DivergenceError as error:
                raise SimulationDivergedError(f"{where}: {error}; {family.likely_cause()}") from None
            work += substeps * family.work_per_substep
        if self._compiled:  # a world's first frame compiles its kernels: it says nothing about throughput
            self._rate = work / max(time.perf_counter() - start, 1e-9)
        self._compiled = True
        self.frame += 1
        self.last_stats = stats
        return stats

    def _advance_family(self, family, where: str):
        """One frame of `family`; returns its statistics and the substeps run (retries included).

        A frame that raises `TimeStepError` (a substep moved particles too far) in a family that
        checkpoints is restored to its start and rerun with each factor of `TIME_STEP_FACTORS` on
        the substeps its rule asks for, the factor passed as ``time_step_factor`` (a rate the family
        sets per substep stays the same per second); the count of reruns is in
        ``time_step_retries``. The same state gives the same reruns, so runs stay reproducible."""
        frame_dt = self.scene.frame_dt_s
        start = family.get_state() if family.retries_time_step else None
        factors = TIME_STEP_FACTORS if start is not None else TIME_STEP_FACTORS[:1]
        run = 0
        for retries, factor in enumerate(factors):
            if retries:
                family.set_state(start)
            substeps = family.substeps_for_frame(frame_dt) * factor  # the rule reads the restored state
            if not retries:
                self._warn_if_slow(family, substeps, where)
            try:
                if start is None:
                    stats = family.advance(frame_dt, substeps)
                else:
                    stats = family.advance(frame_dt, substeps, time_step_factor=factor)
            except TimeStepError as error:
                if factor == factors[-1]:
                    if retries:
                        reruns = " and ".join(f"{f}x" for f in factors[1:])
                        raise TimeStepError(f"{error}, also when rerun from the frame's start with {reruns} the substeps") from None
                    raise
                run += substeps
                continue
            self.time_step_retries[family.name] = retries
            return stats, run + substeps

    def estimated_frame_seconds(self, substeps: int, family=None) -> float:
        """Simulation seconds `substeps` substeps of `family` (default: the first) will take, from
        the last frame's throughput."""
        family = family or self.families[0]
        return substeps * family.work_per_substep / self._rate

    def _warn_if_slow(self, family, substeps: int, where: str) -> None:
        seconds = self.estimated_frame_seconds(substeps, family)
        if seconds > SLOW_FRAME_WARNING_S and not self._warned_slow:
            self._warned_slow = True
            warnings.warn(
                f"{where} needs {substeps} substeps for {family.work_per_substep} {family.points_name}: about "
                f"{seconds:.0f} s to simulate, and later frames likely as long. "
                f"{self._limit_advice(family, family.limiting_term)}",
                SlowFrameWarning,
                stacklevel=4,  # the caller of World.advance
            )

    def _limit_advice(self, family, cause: str) -> str:
        """What to change when `cause` makes `family`'s substep count too large."""
        coarser = [p for p in PRESETS.values() if p.grid_cells < self.preset.grid_cells]
        if coarser:
            next_coarser = max(coarser, key=lambda p: p.grid_cells)
            preset = f"or choose quality={next_coarser.name!r} (a coarser preset takes fewer, longer substeps)"
        else:
            preset = (
                f"{self.preset.name!r} is already the coarsest preset; a custom QualityPreset with a larger "
                "max_substeps_per_frame accepts the cost"
            )
        return f"Fix: {family.advice(cause)}, {preset}"

    def snapshot(self) -> Snapshot:
        return concatenate(family.snapshot() for family in self.families)

    def telemetry(self) -> dict:
        """Last frame's solver telemetry as plain numbers (zeros before the first step). A single
        family's keys are top level (as MPM scenes always had); several are nested by family."""
        stats = self.last_stats or {}
        parts = {f.name: f.telemetry(stats.get(f.name)) for f in self.families}
        for f in self.families:
            if f.retries_time_step:
                parts[f.name]["time_step_retries"] = self.time_step_retries.get(f.name, 0)
        return next(iter(parts.values())) if len(parts) == 1 else parts

    def _state_shapes(self) -> dict[str, tuple[int, ...]]:
        shapes = {}
        for family in self.families:
            shapes.update(family.state_shapes())
        return shapes

    def get_state(self) -> dict:
        """Checkpoint of the dynamic state for counterfactual runs: the scene and preset it belongs
        to, the frame, and every family's arrays (canonical order)."""
        state = {"scene": self.scene.name, "quality": self.preset.name, "frame": self.frame}
        for family in self.families:
            state.update(family.get_state())
        return state

    def set_state(self, state: Mapping) -> None:
        """Restore a `get_state` checkpoint of this scene and preset; anything else is refused
        (ValueError naming the key) before any solver's state is touched."""
        if not isinstance(state, Mapping):
            raise ValueError(f"set_state needs the dict returned by get_state(), got {type(state).__name__}")
        shapes = self._state_shapes()
        missing = sorted({"scene", "quality", "frame", *shapes} - set(state))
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
        for key, expected in shapes.items():
            value = np.asarray(state[key])
            if value.shape != expected or value.dtype.kind not in "fiu":
                raise ValueError(
                    f"set_state: {key!r} must be a numeric array of shape {expected} for this scene, "
                    f"got {value.dtype} {value.shape}"
                )
            if not np.isfinite(value).all():
                raise ValueError(f"set_state: {key!r} holds non-finite values; the checkpoint is corrupt")
            arrays[key] = value
        self.frame = int(frame)
        for family in self.families:
            family.set_state({key: arrays[key] for key in family.state_shapes()})


def _prior_rate() -> float:
    """Throughput assumed before a world has measured its own (see PRIOR_RATE_*)."""
    import taichi as ti

    if ti.lang.impl.current_cfg().arch in (ti.x64, ti.arm64):
        return PRIOR_RATE_PER_CPU_CORE * (os.cpu_count() or 1)
    return PRIOR_RATE_CUDA
