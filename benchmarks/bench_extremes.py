"""Stability at the parameter extremes, for every solver: does each extreme case run, stay finite,
and at what cost, or which clear error refuses it? The sweeps of the tests, as a table.

Each case is one registered scene with small config overrides (the scales of the solver's tests:
JellyParty with two jellies for MPM, SingleFlag for XPBD cloth, Cereal with one loop and Hanok's
pour for the FLIP liquid, SingleSmoke in a cubic domain for smoke), one parameter set to an
extreme, simulated by `World` at the ``draft`` preset (rendering off: the world is what the
extremes stress) for a few frames under a zero action. A push case accelerates the scene's
first `BodyForce` body along +x every frame, as `tests/test_extremes.py` does: by an action of
a / max_accel_m_s2 given to `World.advance`, since an env bounds both (`BodyForce.max_accel_m_s2`
to 1000 m/s^2, actions to [-1, 1]; one case shows the first bound refusing). Every case runs in
its own Python subprocess with a wall-clock timeout, so no case can hang this script: a child
past the timeout is killed and reported as a hang (with the last stage it reported reaching).
Recorded per case: whether it completed, whether it stayed finite (every frame's points and
velocities, and at the end of a completed run every array of the world's state), the
substeps each frame needed (``World.telemetry()``, what an env returns as
``info["telemetry"]``), the wall time (the child's, and its build and per-frame parts), its
peak memory, or the exact error class and the first line of its message.

Every case carries an expectation, "run" or "refuse" (with the error class), and its basis: the
test that asserts it (the tests run the same physics at the solver level or on smaller scenes),
or for the values no test covers, the time-step rule it follows from. An outcome that contradicts
its expectation, a non-finite state, an error outside the clear ones (`CLEAR_ERRORS`), a child
that died without a result, or a hang is a MISMATCH: listed loudly at the end, and the exit
status is 1.

The hard substep cap: `QualityPreset.max_substeps_per_frame` (draft 2000, default 4000,
reference 16000). Before a frame runs, `World.advance` asks every family for the substeps its
stable time-step rule needs (`substeps_for_frame`: MPM's elastic-wave, velocity and viscosity
CFL; cloth's motion, wind and stiffness rules with the coupled rigid bodies'; the liquid's and
the smoke's CFL); a count above the cap raises `SubstepLimitError`, which the world turns into a
`SimulationLimitError` naming the scene, the frame, the limiting term and the fix, before any of
the frame is simulated. The liquid re-applies its rule each substep (a splash that speeds up
within a frame gets shorter steps) and raises the same error as soon as the count passes the cap;
the pressure solves stop at 1000 iterations. A frame therefore never takes more than the cap's
substeps, and the subprocess timeout bounds whatever remains.

    python benchmarks/bench_extremes.py [--solvers mpm cloth liquid smoke] [--cases SUBSTRING ...]
                                        [--timeout 240] [--markdown]

On the shared 2-core development machine under a load of 7 - 15 the 47 cases took 33 min of wall
time in all, 30 of it building worlds and compiling kernels in first frames (each process compiles
what the kernel cache lacks; every smoke grid size compiles its own), the 256^3 smoke case 5 min.

Writes ``benchmarks/results/extremes.json`` atomically (rows of a partial run replace those of
the same cases and keep the others), with the load average and the UTC time; ``--markdown``
alone prints the README table from that file without running anything.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import pathlib
import signal
import subprocess
import sys
import time
import warnings
from dataclasses import dataclass, field

from physgaia_env.allocation import peak_rss_mb

RESULTS = pathlib.Path(__file__).parent / "results" / "extremes.json"
PRESET = "draft"
MARKER = "EXTREMES-RESULT "  # the child's result line on stdout (Taichi prints its banner there too)
PROGRESS = "EXTREMES-PROGRESS "  # the child's progress lines: what a killed child had reached
#: Errors that refuse a case clearly (each names the cause and the fix); anything else is a crash.
CLEAR_ERRORS = ("SimulationLimitError", "SimulationDivergedError", "ParameterError", "SceneError")
DEFAULT_TIMEOUT_S = 240.0
SOLVERS = {"mpm": "MPM", "cloth": "XPBD cloth", "liquid": "FLIP liquid", "smoke": "smoke"}

JELLY = {"n_jellies": 2, "lowest_drop_height_m": 0.05}  # tests/test_extremes.py's env
PAPER_JELLY = {"youngs_modulus_pa": 8e4, "poissons_ratio": 0.45}
CEREAL = {"n_loops": 1}
SMOKE = {"half_width_m": 1.2}  # a 2.4 m cube: grid_cells N gives an N^3 grid
#: MPM's CFL rule (solvers.mpm) at draft on JellyParty: a frame needs ceil(frame_dt (c + |v|max) /
#: (cfl dx)) substeps, with frame_dt 1/24 s, cfl 0.6 and dx = 1.22 m / 32, about 1.82 s/m x (c + |v|);
#: c = sqrt((lambda + 2 mu) / rho) the P-wave speed (116 m/s at E 1e7 Pa, nu 0.3; 17.4 m/s for the
#: paper's jelly). A push of a m/s^2 adds a / 24 m/s to |v| every frame it lasts.
MPM_RULE = "no test; CFL rule: ~1.82 s/m x (c + |v|) substeps a frame"


@dataclass(frozen=True)
class Case:
    """One extreme: `parameter` = `value` on `scene` (config overrides `config`, material or wind
    parameters `params`, preset fields `preset` changed from draft, an optional push)."""

    solver: str  # a key of SOLVERS
    parameter: str
    value: str
    scene: str
    expect: str  # "run" or "refuse"
    basis: str  # the test that asserts the expectation, or the rule it follows from
    frames: int
    config: dict = field(default_factory=dict)
    params: dict = field(default_factory=dict)
    preset: dict = field(default_factory=dict)
    push_m_s2: float | None = None  # +x acceleration of the scene's first BodyForce
    push_via: str = "action"  # "action": a / max_accel_m_s2 as World takes it; "actuator": max_accel_m_s2 = a
    error: str | None = None  # the error class a "refuse" case must raise
    timeout_s: float = DEFAULT_TIMEOUT_S

    @property
    def id(self) -> str:
        return f"{self.solver}/{self.parameter}={self.value}"


def _mpm(parameter, value, params, expect, basis, error=None, push=None, push_via="action") -> Case:
    return Case("mpm", parameter, value, "JellyParty", expect, basis, 10, JELLY, {"jelly": params},
                push_m_s2=push, push_via=push_via, error=error)


def _cloth(parameter, value, params, expect="run", basis="test_xpbd_physics::test_stiffness_damping_and_wind_extremes_run_finite",
           error=None, preset=None) -> Case:
    return Case("cloth", parameter, value, "SingleFlag", expect, basis, 6, {}, params, preset or {}, error=error)


def _liquid(parameter, value, scene, config, params, expect="run",
            basis="test_flip_physics::test_extreme_liquids_run_and_stay_finite", error=None, preset=None) -> Case:
    return Case("liquid", parameter, value, scene, expect, basis, 3, config, params, preset or {}, error=error)


def _smoke(parameter, value, config=None, params=None, frames=4, expect="run",
           basis="test_smoke_physics::test_extreme_smoke_runs_finite_and_bounded", error=None, preset=None,
           timeout_s=DEFAULT_TIMEOUT_S) -> Case:
    return Case("smoke", parameter, value, "SingleSmoke", expect, basis, frames, {**SMOKE, **(config or {})},
                params or {}, preset or {}, error=error, timeout_s=timeout_s)


LIMIT, DIVERGED = "SimulationLimitError", "SimulationDivergedError"
COLLAPSE = "test_extremes::test_stiffness_and_poisson_extremes (COLLAPSE)"
STIFFNESS = "test_extremes::test_stiffness_and_poisson_extremes"
WIND_50 = {"wind": {"speed_m_s": 50.0}}
CASES: tuple[Case, ...] = (
    # MPM: stiffness and Poisson's ratio, density, viscosity, pushes
    _mpm("youngs_modulus_pa", "1e3 (nu 0.3)", {"youngs_modulus_pa": 1e3, "poissons_ratio": 0.3}, "refuse", COLLAPSE, DIVERGED),
    _mpm("youngs_modulus_pa", "1e5 (nu 0.3)", {"youngs_modulus_pa": 1e5, "poissons_ratio": 0.3}, "run", STIFFNESS),
    _mpm("youngs_modulus_pa", "1e7 (nu 0.3)", {"youngs_modulus_pa": 1e7, "poissons_ratio": 0.3}, "run", STIFFNESS),
    _mpm("youngs_modulus_pa", "1e9 (nu 0.3)", {"youngs_modulus_pa": 1e9, "poissons_ratio": 0.3}, "refuse",
         MPM_RULE + ": c 1160 m/s at E 1e9, ~2110 > cap 2000", LIMIT),
    _mpm("poissons_ratio", "0 (E 1e5)", {"youngs_modulus_pa": 1e5, "poissons_ratio": 0.0}, "run", STIFFNESS),
    _mpm("poissons_ratio", "0.49 (E 1e5)", {"youngs_modulus_pa": 1e5, "poissons_ratio": 0.49}, "run", STIFFNESS),
    _mpm("poissons_ratio", "0.4999 (E 1e5)", {"youngs_modulus_pa": 1e5, "poissons_ratio": 0.4999}, "run",
         "volumetric term capped at nu 0.49 (ElasticMaterial.lame_lambda_pa): as 0.49, which the test runs"),
    _mpm("poissons_ratio", "0.5 (E 1e5)", {"youngs_modulus_pa": 1e5, "poissons_ratio": 0.5}, "run", STIFFNESS),
    _mpm("density_kg_m3", "1", {**PAPER_JELLY, "density_kg_m3": 1.0}, "refuse",
         MPM_RULE + "; the scene's 20 Pa s jelly viscosity's dt <= cfl rho dx^2 / (6 eta) needs ~5700 at rho 1", LIMIT),
    _mpm("density_kg_m3", "1 (inviscid)", {**PAPER_JELLY, "density_kg_m3": 1.0, "shear_viscosity_pa_s": 0.0}, "run",
         MPM_RULE + ": c 551 m/s at rho 1, ~1000 substeps"),
    _mpm("density_kg_m3", "2e4", {**PAPER_JELLY, "density_kg_m3": 2e4}, "run",
         MPM_RULE + ": c 3.9 m/s, under 10 substeps; sag rho g h / E ~ 0.3, J far above the 0.02 collapse bound"),
    _mpm("shear = bulk viscosity_pa_s", "0", {"shear_viscosity_pa_s": 0.0, "bulk_viscosity_pa_s": 0.0}, "run",
         "test_extremes::test_viscosities_up_to_1e3_pa_s_run"),
    _mpm("shear = bulk viscosity_pa_s", "1e3", {"shear_viscosity_pa_s": 1e3, "bulk_viscosity_pa_s": 1e3}, "run",
         "test_extremes::test_viscosities_up_to_1e3_pa_s_run"),
    _mpm("shear = bulk viscosity_pa_s", "1e6", {"shear_viscosity_pa_s": 1e6, "bulk_viscosity_pa_s": 1e6}, "refuse",
         "test_extremes::test_a_viscosity_of_1e6_pa_s_is_refused_before_it_runs", LIMIT),
    _mpm("push_m_s2", "1e3", PAPER_JELLY, "run", MPM_RULE + ": +42 m/s a frame, ~800 by frame 10", push=1e3),
    _mpm("push_m_s2", "1e4", PAPER_JELLY, "refuse", MPM_RULE + ": +420 m/s a frame, past 2000 by frame 3", LIMIT, push=1e4),
    _mpm("push_m_s2", "1e5", PAPER_JELLY, "refuse", MPM_RULE + ": +4200 m/s a frame, ~7600 in frame 1", LIMIT, push=1e5),
    _mpm("push_m_s2", "1e6", PAPER_JELLY, "refuse",
         "test_extremes::test_the_substep_limit_names_the_action_when_a_push_causes_it", LIMIT, push=1e6),
    _mpm("push_m_s2", "1e4 as max_accel_m_s2", PAPER_JELLY, "refuse",
         "no test; scene.BodyForce bounds max_accel_m_s2 to (0, 1000] m/s^2", "SceneError", push=1e4, push_via="actuator"),
    # XPBD cloth: stretch stiffness, damping, wind, bending, the corners, a cap too tight for a gale
    _cloth("stretch_stiffness_n", "1e2", {"flag": {"stretch_stiffness_n": 1e2}}),
    _cloth("stretch_stiffness_n", "1e13", {"flag": {"stretch_stiffness_n": 1e13}}),
    _cloth("damping_ratio", "0", {"flag": {"stretch_damping_ratio": 0.0, "bend_damping_ratio": 0.0}}),
    _cloth("damping_ratio", "1", {"flag": {"stretch_damping_ratio": 1.0, "bend_damping_ratio": 1.0}}),
    _cloth("wind_m_s", "0", {"wind": {"speed_m_s": 0.0}}),
    _cloth("wind_m_s", "50", WIND_50),
    _cloth("bend_stiffness_nm", "1e-8 @ 50 m/s", {**WIND_50, "flag": {"bend_stiffness_nm": 1e-8}}),
    _cloth("bend_stiffness_nm", "1e2 @ 50 m/s", {**WIND_50, "flag": {"bend_stiffness_nm": 1e2}}),
    _cloth("soft, critical, gale", "k 1e2, zeta 1, 50 m/s",
           {**WIND_50, "flag": {"stretch_stiffness_n": 1e2, "stretch_damping_ratio": 1.0, "bend_damping_ratio": 1.0}}),
    _cloth("hard, undamped, gale", "k 1e13, zeta 0, 50 m/s",
           {**WIND_50, "flag": {"stretch_stiffness_n": 1e13, "stretch_damping_ratio": 0.0, "bend_damping_ratio": 0.0}}),
    _cloth("max_substeps_per_frame", "20 @ 50 m/s, 1 mm", {**WIND_50, "flag": {"thickness_m": 0.001}}, "refuse",
           "test_xpbd_physics::test_impossible_settings_raise_clear_errors", LIMIT, {"max_substeps_per_frame": 20}),
    # FLIP liquid: density, viscosity, a body 100x denser, a 50 m/s jet and a cap too tight for it
    _liquid("density_kg_m3", "1", "Cereal", CEREAL, {"water": {"density_kg_m3": 1.0}}),
    _liquid("density_kg_m3", "2e4", "Cereal", CEREAL, {"water": {"density_kg_m3": 2e4}}),
    _liquid("kinematic_viscosity_m2_s", "0", "Cereal", CEREAL, {"water": {"kinematic_viscosity_m2_s": 0.0}}),
    _liquid("kinematic_viscosity_m2_s", "1e4", "Cereal", CEREAL, {"water": {"kinematic_viscosity_m2_s": 1e4}}),
    _liquid("body_density", "100x the liquid", "Cereal", CEREAL, {"cereal": {"density_kg_m3": 1e5}},
            basis="test_flip_physics::test_a_body_a_hundred_times_denser_sinks_to_the_floor"),
    _liquid("jet_speed_m_s", "50", "Hanok", {"pour_speed_m_s": 50.0}, {},
            basis="test_flip_physics::test_a_50_m_s_jet_runs_in_more_substeps_and_a_tight_cap_refuses"),
    _liquid("max_substeps_per_frame", "5 @ 50 m/s jet", "Hanok", {"pour_speed_m_s": 50.0}, {}, "refuse",
            "test_flip_physics::test_a_50_m_s_jet_runs_in_more_substeps_and_a_tight_cap_refuses", LIMIT,
            {"max_substeps_per_frame": 5}),
    # smoke: source temperature, wind, vorticity confinement, a tight cap, the grid
    _smoke("source_temperature_k", "1e4", {"source_temperature_k": 1e4}),
    _smoke("wind_m_s", "50", params=WIND_50),
    _smoke("vorticity_confinement", "0", params={"smoke": {"vorticity_confinement": 0.0}}),
    _smoke("vorticity_confinement", "100", params={"smoke": {"vorticity_confinement": 100.0}}),
    _smoke("max_substeps_per_frame", "10 @ 50 m/s", params=WIND_50, frames=1, expect="refuse",
           basis="test_smoke_physics::test_a_tight_substep_cap_refuses_a_50_m_s_wind_naming_the_wind", error=LIMIT,
           preset={"max_substeps_per_frame": 10}),
    *(_smoke("grid", f"{n}^3", frames=2, preset={"grid_cells": n},
             basis="issue 12's sweep: grid 16^3-256^3 ends in a valid run or a clear error (tests run 16^3)")
      for n in (16, 32, 64, 128)),
    _smoke("grid", "256^3", frames=1, preset={"grid_cells": 256}, timeout_s=570.0,
           basis="issue 12's sweep: grid 16^3-256^3 ends in a valid run or a clear error (tests run 16^3)"),
)


# ------------------------------------------------------------------ the child: one case
def run_child(case: Case) -> dict:
    """Simulate `case` in this process; the result as plain data (never raises for the case's own errors)."""
    started = time.perf_counter()
    result = {"frames_done": 0, "substeps": [], "frame_wall_s": [], "finite": True, "error": None, "warnings": []}
    world = None
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            world, action = _build(case)
            result["build_s"] = time.perf_counter() - started
            result["points"] = int(world.n_points)
            _progress(started, "built", points=result["points"])
            for _ in range(case.frames):
                tick = time.perf_counter()
                world.advance(action)
                result["frame_wall_s"].append(time.perf_counter() - tick)
                result["substeps"].append(_substeps(world.telemetry()))
                result["frames_done"] += 1
                _progress(started, f"frame {result['frames_done']}", substeps=result["substeps"][-1])
                if not _snapshot_finite(world):
                    result["finite"] = False
                    break
            result["finite"] = result["finite"] and _state_finite(world)
        except Exception as error:  # the case's outcome, reported, not raised
            lines = str(error).strip().splitlines()
            result["error"] = {"class": type(error).__name__, "module": type(error).__module__,
                               "first_line": lines[0] if lines else "",
                               "frame": (world.frame + 1) if world is not None else None}
    result["warnings"] = [f"{w.category.__name__}: {str(w.message).splitlines()[0]}" for w in caught
                          if w.category.__module__.startswith("physgaia_env")]  # e.g. SlowFrameWarning
    result["child_wall_s"] = time.perf_counter() - started
    result["peak_rss_mib"] = peak_rss_mb()
    return result


def _progress(started: float, stage: str, **values) -> None:
    """One progress line: the stage reached, seconds since the start and the peak memory so far."""
    peak = peak_rss_mb()
    print(PROGRESS + json.dumps({"stage": stage, "s": time.perf_counter() - started, "peak_rss_mib": peak, **values}), flush=True)


def _build(case: Case):
    """The case's World at draft (with the case's preset changes), reset with seed 0, and its action."""
    import numpy as np

    from physgaia_env.quality import PRESETS
    from physgaia_env.runtime import ensure_taichi
    from physgaia_env.scene import BodyForce
    from physgaia_env.scenes import load_scene
    from physgaia_env.world import World

    ensure_taichi("cpu")
    scene = load_scene(case.scene, case.config).with_parameters(case.params or None)
    action = np.zeros(scene.action_size)
    if case.push_m_s2 is not None:
        slot = 0
        for index, actuator in enumerate(scene.actuators):
            if isinstance(actuator, BodyForce):
                if case.push_via == "actuator":
                    actuators = list(scene.actuators)
                    actuators[index] = dataclasses.replace(actuator, max_accel_m_s2=float(case.push_m_s2))
                    scene = dataclasses.replace(scene, actuators=tuple(actuators))
                    action[slot] = 1.0
                else:
                    action[slot] = case.push_m_s2 / actuator.max_accel_m_s2
                break
            slot += actuator.action_size
        else:
            raise ValueError(f"case {case.id}: scene {case.scene!r} has no BodyForce actuator to push with")
    preset = dataclasses.replace(PRESETS[PRESET], **case.preset)
    world = World(scene, preset)
    world.reset(scene, seed=0)
    return world, action


def _substeps(telemetry: dict) -> int:
    """The frame's substeps from `World.telemetry()` (top level for one family, nested for several)."""
    if "substeps" in telemetry:
        return int(telemetry["substeps"])
    return max(int(part["substeps"]) for part in telemetry.values() if isinstance(part, dict) and "substeps" in part)


def _snapshot_finite(world) -> bool:
    import numpy as np

    snap = world.snapshot()
    alive = snap.alive_rows
    arrays = [snap.positions_m[alive], snap.velocities_m_s[alive], snap.rigid_poses]
    return all(np.isfinite(a).all() for a in arrays)


def _state_finite(world) -> bool:
    """Every floating array of the world's checkpoint (particles, fields, rigid bodies) finite."""
    import numpy as np

    for value in world.get_state().values():
        if isinstance(value, np.ndarray) and value.dtype.kind == "f" and not np.isfinite(value).all():
            return False
    return True


# ------------------------------------------------------------------ the parent: run, classify, report
def run_case(case: Case, timeout_s: float | None = None) -> dict:
    """Run `case` in a fresh subprocess; killed (a hang) after `timeout_s` (default its own)."""
    timeout_s = case.timeout_s if timeout_s is None else timeout_s
    command = [sys.executable, str(pathlib.Path(__file__).resolve()), "--child", json.dumps(dataclasses.asdict(case))]
    load = os.getloadavg()
    started = time.perf_counter()
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    timed_out = False
    try:
        stdout, stderr = process.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        timed_out = True
        os.killpg(process.pid, signal.SIGKILL)  # the child and anything it started
        stdout, stderr = process.communicate()
    wall = time.perf_counter() - started
    child, progress = None, []
    for line in stdout.splitlines():
        if line.startswith(MARKER):
            child = json.loads(line[len(MARKER):])
        elif line.startswith(PROGRESS):
            progress.append(json.loads(line[len(PROGRESS):]))
    row = classify(case, child, timed_out=timed_out, returncode=process.returncode, timeout_s=timeout_s,
                   stderr_tail=stderr.strip().splitlines()[-1] if stderr.strip() else "")
    row.update(wall_s=wall, timeout_s=timeout_s, load_average=list(load), progress=progress)
    return row


def classify(case: Case, child: dict | None, *, timed_out: bool, returncode: int | None, timeout_s: float | None = None,
             stderr_tail: str = "") -> dict:
    """One table row from a child's result: outcome (ran / refused / non-finite / crashed / hang)
    and whether it contradicts the case's expectation (``mismatch`` with the reason)."""
    error = child.get("error") if child else None
    if timed_out:
        outcome, why = "hang", f"no result within {case.timeout_s if timeout_s is None else timeout_s:g} s: killed"
    elif child is None:
        outcome, why = "crashed", f"the child exited {returncode} without a result: {stderr_tail}"
    elif error is None:
        outcome, why = ("ran", "") if child["finite"] else ("non-finite", "a state array became non-finite")
    elif error["class"] in CLEAR_ERRORS:
        outcome, why = "refused", ""
    else:
        outcome, why = "crashed", f"{error['class']} is not one of the clear errors {list(CLEAR_ERRORS)}"
    if outcome in ("ran", "refused") and not (child["finite"]):
        outcome, why = "non-finite", "a state array became non-finite before the refusal"
    if outcome == "ran":
        mismatch = "" if case.expect == "run" else f"expected a refusal ({case.error}), it ran"
    elif outcome == "refused":
        if case.expect == "run":
            mismatch = f"expected to run, refused with {error['class']}"
        elif case.error is not None and error["class"] != case.error:
            mismatch = f"expected {case.error}, refused with {error['class']}"
        else:
            mismatch = ""
    else:
        mismatch = why
    substeps = child["substeps"] if child else []
    later = child["frame_wall_s"][1:] if child else []  # the first frame also compiles the kernels
    return {
        "id": case.id, "solver": SOLVERS[case.solver], "parameter": case.parameter, "value": case.value,
        "scene": case.scene, "config": case.config, "params": case.params, "preset_changes": case.preset,
        "push_m_s2": case.push_m_s2, "frames": case.frames, "expect": case.expect, "expected_error": case.error,
        "basis": case.basis, "outcome": outcome, "completed": outcome == "ran",
        "finite": bool(child and child["finite"]), "frames_done": child["frames_done"] if child else 0,
        "substeps_per_frame": substeps, "max_substeps_per_frame": max(substeps) if substeps else None,
        "sim_s_per_frame_after_first": sum(later) / len(later) if later else None,
        "error": error, "mismatch": mismatch,
        "child": {k: child[k] for k in ("build_s", "child_wall_s", "frame_wall_s", "points", "peak_rss_mib", "warnings")
                  if k in child} if child else None,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--solvers", nargs="+", choices=sorted(SOLVERS), default=sorted(SOLVERS))
    parser.add_argument("--cases", nargs="+", default=None, help="run only cases whose id contains one of these")
    parser.add_argument("--timeout", type=float, default=None, help="seconds per case (default: each case's own)")
    parser.add_argument("--markdown", action="store_true", help=f"print the README table from {RESULTS.name} and exit")
    parser.add_argument("--child", help=argparse.SUPPRESS)  # internal: one case, as JSON
    args = parser.parse_args()
    if args.child is not None:
        result = run_child(Case(**json.loads(args.child)))
        print(MARKER + json.dumps(result), flush=True)
        return
    if args.markdown:
        print(markdown(json.loads(RESULTS.read_text())))
        return
    cases = [c for c in CASES if c.solver in args.solvers and (args.cases is None or any(s in c.id for s in args.cases))]
    if not cases:
        raise SystemExit(f"no case matches --solvers {args.solvers} --cases {args.cases}; ids: {[c.id for c in CASES]}")
    load_before = os.getloadavg()
    rows = []
    for case in cases:
        row = run_case(case, args.timeout)
        rows.append(row)
        print(f"{row['id']:<55} {row['outcome']:<10} substeps {row['max_substeps_per_frame']} wall {row['wall_s']:.1f} s"
              + (f"  {row['error']['class']}" if row["error"] else "") + (f"  MISMATCH: {row['mismatch']}" if row["mismatch"] else ""),
              flush=True)
    data = _merge(rows, load_before)
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    from physgaia_env.atomic import write_atomic

    write_atomic(RESULTS, (json.dumps(data, indent=1) + "\n").encode())
    bad = [r for r in rows if r["mismatch"]]
    if bad:
        print("\n" + "!" * 72 + f"\nMISMATCH in {len(bad)} case(s):", file=sys.stderr)
        for r in bad:
            print(f"  {r['id']}: {r['mismatch']} (expected {r['expect']}: {r['basis']})", file=sys.stderr)
        print("!" * 72, file=sys.stderr)
        sys.exit(1)


def _merge(rows: list[dict], load_before) -> dict:
    """The stored file with `rows` replacing the rows of the same cases, in `CASES` order."""
    from physgaia_env.quality import PRESETS

    old = {}
    if RESULTS.exists():
        old = {r["id"]: r for r in json.loads(RESULTS.read_text()).get("rows", [])}
    old.update({r["id"]: r for r in rows})
    order = {c.id: i for i, c in enumerate(CASES)}
    return {
        "measured_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "load_average_before": list(load_before), "load_average_after": list(os.getloadavg()),
        "cpu_count": os.cpu_count(),
        "note": "wall times measured on a shared 2-core machine under load; each case in a fresh process "
                "(its wall time includes importing and compiling the kernels)",
        "preset": dataclasses.asdict(PRESETS[PRESET]),
        "max_substeps_per_frame": {name: p.max_substeps_per_frame for name, p in PRESETS.items()},
        "rows": sorted((r for r in old.values() if r["id"] in order), key=lambda r: order[r["id"]]),
    }


def markdown(data: dict) -> str:
    """The README table of a stored results file."""
    lines = ["| Solver | Parameter | Value | Expected | Outcome | Frames run | Finite | Substeps/frame (max) | s/frame | Wall s | "
             "Peak MiB | Error raised |", "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in data["rows"]:
        error, progress = r["error"], r.get("progress") or []
        text = f"`{error['class']}`: {_short(_cause(error['first_line']))}" if error else ""
        if r["outcome"] == "hang" and progress:
            last = progress[-1]
            text = f"killed at {r['timeout_s']:.0f} s; reached {last['stage']} at {last['s']:.0f} s"
        peak = r["child"]["peak_rss_mib"] if r.get("child") else (progress[-1]["peak_rss_mib"] if progress else None)
        outcome = r["outcome"] + (f" **MISMATCH: {r['mismatch']}**" if r["mismatch"] else "")
        lines.append(f"| {r['solver']} | {r['parameter']} | {r['value']} | {r['expect']} | {outcome} | {r['frames_done']}/{r['frames']} | "
                     f"{'yes' if r['finite'] else 'no'} | {r['max_substeps_per_frame'] or '-'} | {_seconds(r['sim_s_per_frame_after_first'])} | "
                     f"{r['wall_s']:.0f} | {'-' if peak is None else f'{peak:.0f}'} | {text} |")
    loads = [r["load_average"][0] for r in data["rows"]] or data["load_average_before"][:1]
    lines.append(f"\n{len(data['rows'])} cases at `{data['preset']['name']}`, last measured {data['measured_utc']} "
                 f"(1-minute load average {min(loads):.1f} - {max(loads):.1f} at the cases' starts, on {data['cpu_count']} "
                 f"shared cores). s/frame: simulation seconds per frame after the "
                 "first (which compiles the kernels); wall: the case's whole process, start and compilation included.")
    return "\n".join(lines)


def _cause(message: str) -> str:
    """A world error's message without its "scene 'X', frame N (quality 'q'): " prefix (the table
    gives the scene and the frames run), or the message unchanged."""
    head, sep, rest = message.partition("): ")
    return rest if sep and head.startswith("scene '") else message


def _seconds(value: float | None) -> str:
    return "-" if value is None else f"{value:.2g}"


def _short(text: str, limit: int = 110) -> str:
    text = text.replace("|", "\\|")  # a literal bar inside a table cell
    return text if len(text) <= limit else text[: limit - 3] + "..."


if __name__ == "__main__":
    main()
