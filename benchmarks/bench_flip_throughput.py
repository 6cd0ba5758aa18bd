"""FLIP liquid throughput (particle-substeps per second) next to our MPM on the same grid, with
a per-phase profile of the FLIP substep.

Per grid size n (cells per axis of the unit cube, dx = 1/n): a block of about half the domain's
cells, 8 particles per cell (a 2 x 2 x 2 lattice, jittered by 0.3 spacings as the liquid family
does), standing on a floor 3 cells above the grid's bottom, 3 cells from the side walls:

- FLIP: a water dam (the block is the domain's depth and height and about half its width), which
  collapses under gravity; run frame by frame (1/24 s) with the solver's CFL substep count at
  cfl 0.8 (the default preset), pressure to relative residual 1e-4; the floor is a static collider.
- MPM: an elastic (fixed-corotated, E = 80 kPa) block of the same particles on n^3 grid nodes of
  the same dx with ground contact, dt = 0.1 dx s (below its elastic CFL limit), sorted once every
  25 substeps as an env does (`bench_mpm_throughput.py`'s material and ground).

The FLIP block first falls for `--settle` substeps untimed (the dam is moving when timed). Then
the two sides are timed `--rounds` times over at least `--substeps` substeps each (FLIP: whole frames), rounds interleaved (a
change in machine load hits both); medians with min-max. Last, `--profile` substeps of FLIP are
run with every kernel call between two `ti.sync()`s (the solver's own methods wrapped, not a
copy of its loop), so the table shows where a substep's time goes; the syncs cost a little, so
the profile's total exceeds the unprofiled time per substep.

    python benchmarks/bench_flip_throughput.py [--grids 32 64] [--substeps 10] [--rounds 3] [--profile 10]

Writes ``benchmarks/results/flip_throughput.json`` (atomically).
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import time
from collections import defaultdict

import numpy as np

from physgaia_env.atomic import write_atomic
from physgaia_env.runtime import ensure_taichi

RESULTS = pathlib.Path(__file__).parent / "results" / "flip_throughput.json"
MARGIN_CELLS = 3
MPM_SORT_EVERY = 25
FRAME_S = 1.0 / 24.0
#: FLIP phases in substep order: (label, attribute path on the solver).
PHASES = (
    ("emit (jets)", "_emit"),
    ("sort", "_sort"),
    ("solids", "_solids"),
    ("P2G", "_p2g"),
    ("liquid cells", "_liquid_cells"),
    ("pressure: assembly", "_pressure_system"),
    ("pressure: MGPCG solve", "pressure.solve"),
    ("projection", "_project"),
    ("extrapolation", "_extrapolate"),
    ("G2P + advection", "_g2p"),
    ("max speed", "_reduce_vmax"),
    ("finite check", "_check_finite"),
    ("frame statistics", "_stats"),
)


def block_particles(n: int, seed: int = 0) -> tuple[np.ndarray, tuple[int, int, int]]:
    """Lattice points (2 per cell and axis, jittered) of a block of about n^3 / 2 cells: the domain's
    height and depth less the margins, and as wide as that volume needs."""
    side = n - 2 * MARGIN_CELLS
    width = int(min(side, round(0.5 * n**3 / side**2)))
    cells = (width, side, side)
    dx, h = 1.0 / n, 0.5 / n
    axes = [(MARGIN_CELLS + (np.arange(2 * c) + 0.5) / 2) * dx for c in cells]
    points = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    points += np.random.default_rng(seed).uniform(-0.3 * h, 0.3 * h, points.shape)
    return points.astype(np.float32), cells


def floor_sdf(n: int, nodes: int) -> np.ndarray:
    y = np.arange(nodes) / n
    return np.broadcast_to((y - MARGIN_CELLS / n)[None, :, None], (nodes,) * 3).astype(np.float32).copy()


def build_flip(n: int, positions: np.ndarray):
    from physgaia_env.solvers.flip import FlipModel, FlipSolver

    model = FlipModel(
        origin_m=np.zeros(3), dx_m=1.0 / n, shape=(n, n, n), density_kg_m3=1000.0, kinematic_viscosity_m2_s=0.0,
        gravity_m_s2=np.array([0.0, -9.81, 0.0]), birth_position_m=positions, jet_rows=np.zeros((0, 2), np.int64),
        jet_disc=1, jet_centre_m=np.zeros((0, 3)), jet_direction=np.zeros((0, 3)), jet_speed_m_s=np.zeros(0),
        jet_window_s=np.zeros((0, 2)), static_sdf_nodes=floor_sdf(n, n + 1), n_initial=len(positions),
    )
    return FlipSolver(model, cfl=0.8, pressure_tolerance=1e-4)


def build_mpm(n: int, positions: np.ndarray):
    from physgaia_env.solvers.mpm import KIND_ELASTIC, MPMMaterialTable, MPMModel, MPMSolver

    count, dx = len(positions), 1.0 / n
    e, nu = 8e4, 0.3
    one = lambda value: np.array([value], np.float64)
    materials = MPMMaterialTable(
        kind=np.array([KIND_ELASTIC], np.int32), mu_pa=one(e / (2 * (1 + nu))),
        lambda_pa=one(e * nu / ((1 + nu) * (1 - 2 * nu))), shear_viscosity_pa_s=one(0.0),
        bulk_viscosity_pa_s=one(0.0), density_kg_m3=one(1000.0), critical_compression=one(0.0),
        critical_stretch=one(0.0),
    )
    sdf = floor_sdf(n, n)
    normal = np.zeros(sdf.shape + (3,), np.float32)
    normal[..., 1] = 1.0
    model = MPMModel(
        grid_origin_m=np.zeros(3), dx_m=dx, grid_shape=(n,) * 3, particle_volume_m3=(dx / 2) ** 3,
        positions_m=positions, velocities_m_s=np.zeros_like(positions),
        material_id=np.zeros(count, np.int32), body_id=np.zeros(count, np.int32),
        actuator_id=np.full(count, -1, np.int32), materials=materials, n_bodies=1,
        actuator_fibre=np.zeros((0, 3)), actuator_max_stress_pa=np.zeros(0),
        collider_sdf_m=sdf, collider_normal=normal, collider_friction=np.full(sdf.shape, 0.5, np.float32),
    )
    return MPMSolver(model)


def flip_substeps(solver, count: int, stats: list) -> int:
    """At least `count` substeps, frame by frame (1/24 s, each with the CFL rule's substep count,
    as the env runs them); returns the substeps done."""
    done = 0
    while done < count:
        substeps = solver.substeps_for_frame(FRAME_S)
        stats.append(solver.advance(FRAME_S, substeps))
        done += substeps
    return done


def mpm_substeps(solver, n: int, count: int) -> None:
    done = 0
    while done < count:
        batch = min(MPM_SORT_EVERY, count - done)
        solver.run_substeps(0.1 / n, batch)
        done += batch


def timed(fn) -> tuple[float, object]:
    """(seconds `fn()` took, its result), the device synchronised on both sides."""
    import taichi as ti

    ti.sync()
    start = time.perf_counter()
    out = fn()
    ti.sync()
    return time.perf_counter() - start, out


class Profile:
    """Wraps the solver's phase methods on the instance: each call is timed between `ti.sync()`s."""

    def __init__(self, solver):
        import taichi as ti

        self.seconds, self.calls = defaultdict(float), defaultdict(int)
        for label, path in PHASES:
            *parents, name = path.split(".")
            owner = solver
            for parent in parents:
                owner = getattr(owner, parent)
            original = getattr(owner, name)

            def wrapper(*args, _original=original, _label=label, **kwargs):
                ti.sync()
                start = time.perf_counter()
                out = _original(*args, **kwargs)
                ti.sync()
                self.seconds[_label] += time.perf_counter() - start
                self.calls[_label] += 1
                return out

            setattr(owner, name, wrapper)


def measure(n: int, substeps: int, rounds: int, settle: int, profile_substeps: int) -> dict:
    positions, cells = block_particles(n)
    count = len(positions)
    print(f"\n{n}^3: block of {cells[0]}x{cells[1]}x{cells[2]} cells ({np.prod(cells) / n**3:.1%} of the domain), "
          f"{count:,} particles", flush=True)
    flip, mpm = build_flip(n, positions), build_mpm(n, positions)
    flip_stats: list = []
    compile_s, _ = timed(lambda: (flip_substeps(flip, 1, flip_stats), mpm_substeps(mpm, n, 2)))
    flip_substeps(flip, settle, flip_stats)
    first_timed = len(flip_stats)
    rates_flip, rates_mpm = [], []
    for _ in range(rounds):
        t, done = timed(lambda: flip_substeps(flip, substeps, flip_stats))
        rates_flip.append(count * done / t)
        t, _ = timed(lambda: mpm_substeps(mpm, n, substeps))
        rates_mpm.append(count * substeps / t)
    timed_stats = flip_stats[first_timed:]
    profile = Profile(flip)
    t_profiled, profile_substeps = timed(lambda: flip_substeps(flip, profile_substeps, flip_stats))
    for solver, name in ((flip, "FLIP"), (mpm, "MPM")):
        if not np.isfinite(solver.positions()).all():
            raise RuntimeError(f"{name} at {n}^3 left non-finite positions")
    rates_flip, rates_mpm = np.array(rates_flip), np.array(rates_mpm)
    last = flip_stats[-1]
    result = {
        "grid_cells": n, "block_cells": list(cells), "particles": count,
        "flip_substeps_per_s_median": float(np.median(rates_flip)), "flip_substeps_per_s_all": rates_flip.tolist(),
        "mpm_substeps_per_s_median": float(np.median(rates_mpm)), "mpm_substeps_per_s_all": rates_mpm.tolist(),
        "mpm_over_flip": float(np.median(rates_mpm) / np.median(rates_flip)),
        "flip_dt_s": [s.dt_s for s in timed_stats], "flip_pressure_iterations_max": [s.pressure_iterations for s in timed_stats],
        "flip_max_speed_m_s": last.max_speed_m_s, "flip_time_s": flip.time_s, "first_call_s": compile_s,
        "profile_substeps": profile_substeps, "profile_total_s": t_profiled,
        "profile_s_per_substep": {k: v / profile_substeps for k, v in profile.seconds.items()},
        "profile_calls": dict(profile.calls),
    }
    return result


def report(r: dict) -> None:
    n, count = r["grid_cells"], r["particles"]
    f, m = r["flip_substeps_per_s_median"], r["mpm_substeps_per_s_median"]
    print(f"FLIP liquid dam:   {f:.3e} particle-substeps/s (min {min(r['flip_substeps_per_s_all']):.3e}, "
          f"max {max(r['flip_substeps_per_s_all']):.3e}); {count / f * 1e3:.0f} ms/substep; "
          f"pressure iterations per substep up to {max(r['flip_pressure_iterations_max'])}; "
          f"dt {min(r['flip_dt_s']) * 1e3:.2f}-{max(r['flip_dt_s']) * 1e3:.2f} ms; "
          f"t = {r['flip_time_s']:.2f} s, max speed {r['flip_max_speed_m_s']:.2f} m/s")
    print(f"MPM elastic block: {m:.3e} particle-substeps/s (min {min(r['mpm_substeps_per_s_all']):.3e}, "
          f"max {max(r['mpm_substeps_per_s_all']):.3e}); {count / m * 1e3:.0f} ms/substep")
    print(f"MPM / FLIP: {r['mpm_over_flip']:.2f}x")
    total = sum(r["profile_s_per_substep"].values())
    print(f"FLIP substep profile ({r['profile_substeps']} substeps, each kernel call between ti.sync()s; "
          f"{total * 1e3:.0f} ms per substep profiled):")
    for label, _ in PHASES:
        s = r["profile_s_per_substep"].get(label, 0.0)
        print(f"  {label:<22} {s * 1e3:9.1f} ms  {s / total:6.1%}  ({r['profile_calls'].get(label, 0)} calls)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--grids", type=int, nargs="+", default=[32, 64])
    parser.add_argument("--substeps", type=int, default=10, help="substeps per timed round and side")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--settle", type=int, default=10, help="FLIP substeps before timing (the dam starts moving)")
    parser.add_argument("--profile", type=int, default=10, help="FLIP substeps of the per-phase profile")
    parser.add_argument("--arch", default="cpu", choices=["cpu", "cuda"])
    args = parser.parse_args()
    if min(args.grids) < 2 * MARGIN_CELLS + 4:
        parser.error(f"--grids: each grid needs at least {2 * MARGIN_CELLS + 4} cells per axis")
    ensure_taichi(args.arch)
    import taichi as ti

    load = os.getloadavg()
    print(f"backend {args.arch}, threads {ti.lang.impl.current_cfg().cpu_max_num_threads}, "
          f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} at start; "
          f"{args.rounds} interleaved rounds of {args.substeps} substeps a side, medians")
    results = []
    for n in args.grids:
        results.append(measure(n, args.substeps, args.rounds, args.settle, args.profile))
        report(results[-1])
    load_end = os.getloadavg()
    print(f"load average {load_end[0]:.2f} {load_end[1]:.2f} {load_end[2]:.2f} at the end")
    RESULTS.parent.mkdir(exist_ok=True)
    payload = {"arch": args.arch, "threads": ti.lang.impl.current_cfg().cpu_max_num_threads,
               "load_average_start": load, "load_average_end": load_end,
               "measured_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "grids": results}
    write_atomic(RESULTS, (json.dumps(payload, indent=1) + "\n").encode())
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
