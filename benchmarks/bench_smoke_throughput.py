"""Smoke throughput (cell-substeps per second) of our solver next to a peer, in the same process.

Scene, per grid size n (cells per axis of the unit cube, dx = 1/n): a 3000 K sphere source of
radius 0.1 m at (0.5, 0.125, 0.5), floor wall, five open sides, no wind, the default
`SmokeMaterial` constants. Our solver (`solvers.smoke`, clamped MacCormack, MGPCG projection to
relative residual `--tolerance`) runs frames of 1/24 s with its CFL substep count at cfl 1.0.

Peer: Taichi's shipped stable-fluid example (examples/simulation/stable_fluid.py) extended to 3D,
written here from its description (collocated velocity in grid units, clamp-to-edge sampling,
semi-Lagrangian RK3 advection, buoyancy on the smoke, central-difference divergence with
reflective walls, Jacobi on the 7-point Laplacian warm-started from the last step, central-
difference gradient), run twice: Jacobi until its Poisson residual ||b - L p||_2 / ||b||_2 (the
same relative L2 norm our solver's tolerance uses) reaches `--tolerance`, checked every
`CHECK_EVERY` sweeps; and the example's usual fixed 50 sweeps, its residual reported.

Fairness: same process, same Taichi thread count, f32 fields, compile and the plume's start
excluded (`--warmup` steps), `ti.sync()` before the clock stops. The two discretisations differ
(MAC faces vs. collocated cells), so the comparison is at equal Poisson residual, not equal
physics; the peer's cell-steps count one pressure solve per step as ours count one per substep.

    python benchmarks/bench_smoke_throughput.py [--grids 64 128] [--tolerance 1e-4] [--frames 4]

Merges its rows into ``benchmarks/results/smoke_throughput.json`` (atomically; a rerun of one grid
size keeps the others' rows).
"""

# No `from __future__ import annotations`: Taichi reads kernel annotations at runtime.

import argparse
import json
import math
import os
import pathlib
import time

import numpy as np

from physgaia_env.atomic import write_atomic

RESULT = pathlib.Path(__file__).parent / "results" / "smoke_throughput.json"
#: The peer's residual is measured every this many Jacobi sweeps (a residual pass costs about one sweep).
CHECK_EVERY = 50


def ours(n: int, tolerance: float, frames: int, warmup: int) -> dict:
    from physgaia_env.geometry import Sphere, Transformed
    from physgaia_env.materials import SmokeMaterial
    from physgaia_env.solvers.smoke import SmokeModel, SmokeParams, SmokeSolver, local_sdf

    dx = 1.0 / n
    source = local_sdf(Transformed(Sphere(0.1), translation=(0.5, 0.125, 0.5)), dx, 2 * dx)
    model = SmokeModel(
        origin_m=np.zeros(3), dx_m=dx, shape=(n, n, n), static_sdf_nodes=np.full((n + 1,) * 3, 1e6, np.float32),
        open_faces=(True, True, False, True, True, True), gravity_m_s2=np.array([0.0, -9.81, 0.0]),
        source_sdf=[source], source_body=np.array([-1]), source_temperature_k=np.array([3000.0]),
        source_density_rate_per_s=np.array([4.0]), source_velocity_m_s=np.zeros((1, 3)),
        source_window_s=np.array([[0.0, 1e9]]), body_sdf=[], tracer_birth_local_m=np.zeros((0, 3), np.float32),
        tracer_source=np.zeros(0, np.int32), tracer_birth_time_s=np.zeros(0, np.float32))
    solver = SmokeSolver(model, cfl=1.0, pressure_tolerance=tolerance, max_substeps_per_frame=1000)
    solver.reset(SmokeParams.from_material(SmokeMaterial()), np.zeros((0, 7)))
    solver.set_forcing(np.zeros(3), 1.0)
    frame = 1.0 / 24.0
    for _ in range(warmup):
        solver.advance(frame, solver.substeps_for_frame(frame))
    import taichi as ti

    ti.sync()
    substeps, iterations, residual, divergence, wall = 0, [], 0.0, 0.0, 0.0
    for _ in range(frames):
        k = solver.substeps_for_frame(frame)
        start = time.perf_counter()
        stats = solver.advance(frame, k)
        ti.sync()
        wall += time.perf_counter() - start
        substeps += k
        iterations.append(stats.pressure_iterations)
        residual = max(residual, stats.pressure_residual)
        divergence = max(divergence, stats.max_divergence_after_projection)
    return {
        "solver": "physgaia_env.solvers.smoke (MAC, clamped MacCormack, MGPCG)", "grid": [n] * 3,
        "substeps": substeps, "wall_s": wall, "s_per_substep": wall / substeps,
        "cell_substeps_per_s": n**3 * substeps / wall, "pressure_tolerance": tolerance,
        "pressure_iterations_max": max(iterations), "poisson_rel_residual_max": residual,
        "divergence_after_over_before_max": divergence, "max_speed_m_s": stats.max_speed_m_s,
    }


def peer(n: int, tolerance: float | None, steps: int, warmup: int, fixed: int = 50, budget_s: float = 600.0) -> dict:
    """The 3D stable-fluid peer; `tolerance` None: `fixed` Jacobi sweeps, else sweeps until the residual."""
    import taichi as ti

    res = (n, n, n)
    dt, buoyancy, src_v, src_r = 0.2, 1.0, 4.0, n / 10.0
    src_c = ti.Vector([n / 2.0, n / 8.0, n / 2.0])
    vel = [ti.Vector.field(3, ti.f32, shape=res) for _ in range(2)]
    rho = [ti.field(ti.f32, shape=res) for _ in range(2)]
    prs = [ti.field(ti.f32, shape=res) for _ in range(2)]
    div = ti.field(ti.f32, shape=res)
    rows = ti.Vector.field(2, ti.f64, shape=(n, n))

    @ti.func
    def at(qf: ti.template(), I):
        return qf[ti.max(0, ti.min(n - 1, I))]

    @ti.func
    def lerp3(qf: ti.template(), p):
        s = p - 0.5
        b = ti.floor(s)
        f = s - b
        bi = ti.cast(b, ti.i32)
        out = qf[0, 0, 0] * 0.0
        for o in ti.static(ti.grouped(ti.ndrange(2, 2, 2))):
            w = 1.0
            for d in ti.static(range(3)):
                w *= f[d] if o[d] == 1 else 1.0 - f[d]
            out += w * at(qf, bi + o)
        return out

    @ti.kernel
    def advect(vf: ti.template(), qf: ti.template(), out: ti.template()):
        for I in ti.grouped(vf):
            p = I + 0.5
            v1 = lerp3(vf, p)
            v2 = lerp3(vf, p - 0.5 * dt * v1)
            v3 = lerp3(vf, p - 0.75 * dt * v2)
            out[I] = lerp3(qf, p - dt * (2.0 / 9.0 * v1 + 1.0 / 3.0 * v2 + 4.0 / 9.0 * v3))

    @ti.kernel
    def forces(vf: ti.template(), rf: ti.template()):
        for I in ti.grouped(vf):
            if (I + 0.5 - src_c).norm() < src_r:
                rf[I] = 1.0
                vf[I].y = src_v
            vf[I].y += dt * buoyancy * rf[I]

    @ti.kernel
    def divergence(vf: ti.template()):
        for i, j, k in vf:
            c = vf[i, j, k]
            lo = ti.Vector([at(vf, ti.Vector([i - 1, j, k])).x, at(vf, ti.Vector([i, j - 1, k])).y, at(vf, ti.Vector([i, j, k - 1])).z])
            hi = ti.Vector([at(vf, ti.Vector([i + 1, j, k])).x, at(vf, ti.Vector([i, j + 1, k])).y, at(vf, ti.Vector([i, j, k + 1])).z])
            for d in ti.static(range(3)):
                idx = ti.Vector([i, j, k])
                if idx[d] == 0:
                    lo[d] = -c[d]
                if idx[d] == n - 1:
                    hi[d] = -c[d]
            div[i, j, k] = 0.5 * (hi - lo).sum()

    @ti.func
    def neighbours(pf: ti.template(), i, j, k):
        return (at(pf, ti.Vector([i - 1, j, k])) + at(pf, ti.Vector([i + 1, j, k])) + at(pf, ti.Vector([i, j - 1, k]))
                + at(pf, ti.Vector([i, j + 1, k])) + at(pf, ti.Vector([i, j, k - 1])) + at(pf, ti.Vector([i, j, k + 1])))

    @ti.kernel
    def jacobi(pf: ti.template(), out: ti.template()):
        for i, j, k in pf:
            out[i, j, k] = (neighbours(pf, i, j, k) - div[i, j, k]) / 6.0

    @ti.kernel
    def residual(pf: ti.template()) -> ti.types.vector(2, ti.f64):
        """(||b - L p||^2, ||b||^2) with the clamped 7-point operator Jacobi iterates on, row sums in a fixed order."""
        for i, j in ti.ndrange(n, n):
            s = ti.Vector.zero(ti.f64, 2)
            for k in range(n):
                r = div[i, j, k] - (neighbours(pf, i, j, k) - 6.0 * pf[i, j, k])
                s += ti.Vector([ti.cast(r, ti.f64) ** 2, ti.cast(div[i, j, k], ti.f64) ** 2])
            rows[i, j] = s
        total = ti.Vector.zero(ti.f64, 2)
        ti.loop_config(serialize=True)
        for i in range(n):
            for j in range(n):
                total += rows[i, j]
        return total

    @ti.kernel
    def subtract_gradient(vf: ti.template(), pf: ti.template()):
        for i, j, k in vf:
            g = ti.Vector([at(pf, ti.Vector([i + 1, j, k])) - at(pf, ti.Vector([i - 1, j, k])),
                           at(pf, ti.Vector([i, j + 1, k])) - at(pf, ti.Vector([i, j - 1, k])),
                           at(pf, ti.Vector([i, j, k + 1])) - at(pf, ti.Vector([i, j, k - 1]))])
            vf[i, j, k] -= 0.5 * g

    cur = [0]

    def relative(pf) -> float:
        r2, b2 = residual(pf)
        return math.sqrt(r2 / b2) if b2 > 0 else 0.0

    def step(measure=False):
        a = cur[0]
        advect(vel[a], vel[a], vel[1 - a])
        advect(vel[a], rho[a], rho[1 - a])
        a = cur[0] = 1 - a
        forces(vel[a], rho[a])
        divergence(vel[a])
        sweeps, rel = 0, None
        while True:
            for _ in range((fixed if tolerance is None else CHECK_EVERY) // 2):
                jacobi(prs[0], prs[1])
                jacobi(prs[1], prs[0])
                sweeps += 2
            if tolerance is None:
                if measure:
                    rel = relative(prs[0])
                break
            rel = relative(prs[0])
            if rel <= tolerance or sweeps > 10**6:
                break
        subtract_gradient(vel[a], prs[0])
        return sweeps, rel

    for _ in range(warmup):
        step()
    ti.sync()
    wall, sweeps, done = 0.0, [], 0
    while done < steps and wall < budget_s:
        start = time.perf_counter()
        count, _ = step()
        ti.sync()
        wall += time.perf_counter() - start
        sweeps.append(count)
        done += 1
    _, final = step(measure=True)  # one more, untimed: the residual its solve leaves
    label = f"Jacobi to relative residual {tolerance:g} (checked every {CHECK_EVERY} sweeps)" if tolerance else f"Jacobi, fixed {fixed} sweeps"
    out = {
        "peer": "Taichi stable_fluid.py extended to 3D (collocated, semi-Lagrangian RK3, Jacobi), written in this script",
        "grid": [n] * 3, "pressure": label, "steps": done, "wall_s": wall, "s_per_step": wall / max(done, 1),
        "cell_steps_per_s": n**3 * done / wall if wall > 0 else 0.0, "jacobi_sweeps_per_step": sweeps,
    }
    out["poisson_rel_residual_after_solve"] = final
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--grids", type=int, nargs="+", default=[64])
    parser.add_argument("--tolerance", type=float, default=1e-4)
    parser.add_argument("--frames", type=int, default=4, help="timed frames of our solver")
    parser.add_argument("--warmup", type=int, default=6, help="untimed frames / peer steps first")
    parser.add_argument("--peer-steps", type=int, default=4)
    parser.add_argument("--peer-budget-s", type=float, default=300.0, help="stop timing the converged peer after this")
    parser.add_argument("--threads", type=int, default=0)
    args = parser.parse_args()
    import taichi as ti

    options = dict(arch=ti.cpu, default_fp=ti.f32, log_level=ti.WARN)
    if args.threads:
        options["cpu_max_num_threads"] = args.threads
    ti.init(**options)
    rows = []
    for n in args.grids:
        mine = ours(n, args.tolerance, args.frames, args.warmup)
        converged = peer(n, args.tolerance, args.peer_steps, args.warmup, budget_s=args.peer_budget_s)
        fixed = peer(n, None, max(args.peer_steps, 10), args.warmup)
        row = {"n": n, "ours": mine, "peer_converged": converged, "peer_fixed_50": fixed,
               "speedup_at_equal_residual": mine["cell_substeps_per_s"] / converged["cell_steps_per_s"]
               if converged["cell_steps_per_s"] > 0 else None}
        rows.append(row)
        print(json.dumps(row, indent=1))
    for row in rows:
        row.update(threads=args.threads or os.cpu_count(), load_average=os.getloadavg(), warmup=args.warmup,
                   measured_utc=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()))
    earlier = json.loads(RESULT.read_text())["rows"] if RESULT.exists() else []
    merged = sorted([r for r in earlier if r["n"] not in args.grids] + rows, key=lambda r: r["n"])
    out = {"note": "measured on a shared machine under load (other jobs running); each row has its own load average",
           "rows": merged}
    RESULT.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(RESULT, (json.dumps(out, indent=1) + "\n").encode())


if __name__ == "__main__":
    main()
