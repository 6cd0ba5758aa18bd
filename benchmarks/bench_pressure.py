"""Pressure solve: residual reduction per second next to Taichi's shipped MGPCG example.

Both solvers run in this process on the same backend and thread count, f32 fields, compile
excluded (one warm-up solve each), ``ti.sync()`` before every clock stops:

* the peer, ``taichi/examples/algorithm/mgpcg_advanced.py`` read from the installed taichi
  package and patched only to run at grid size N without its GUI (its ``__main__`` block and
  pixel buffer dropped) and to record (r.r, time) where it prints its per-iteration residual
  (it already reads r.r back every iteration, so this adds no synchronisation). Everything else
  is the example's: 4-level V-cycle with 2 << level red-black sweeps, 50 bottom sweeps, its
  right-hand side 5 prod_d cos(5 pi I_d / N), zero Dirichlet outside the N^3 box, its stop rule
  ||r|| / ||r0|| < 1e-6 on the recursively updated residual;
* ours (``physgaia_env.solvers.pressure.PressureSolver``) on the peer's exact problem (mask 1
  everywhere, every face coefficient 1, so the domain faces are Dirichlet), and on a free-surface
  pool of the same grid and right-hand side (lower half liquid, upper half air, walls of
  coefficient 0 at the sides and bottom), solved once to 1e-4 and once to 1e-6 (true residual
  ||b - A x|| / ||b||, the same norm) from p = 0.

Reported per solver and problem: iterations and seconds to 1e-4 and 1e-6, residual reduction per
second (log10(r0 / r_final) / seconds of the solve to 1e-6) and cell-iterations per second
(unknown cells x iterations / seconds). The peer's *true* final residual is recomputed in f64 from
its solution. Rounds are interleaved (load changes hit both) and medians reported.

    python benchmarks/bench_pressure.py [--n 128] [--threads 0] [--rounds 3] [--arch cpu|cuda]
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import math
import os
import pathlib
import tempfile
import time

import numpy as np
import taichi as ti

RESULTS = pathlib.Path(__file__).parent / "results" / "pressure.json"
TOLERANCES = (1e-4, 1e-6)


def load_taichi_mgpcg():
    """The installed taichi's mgpcg_advanced.py, patched for size N, no GUI and residual recording."""
    source = pathlib.Path(ti.__file__).parent.joinpath("examples", "algorithm", "mgpcg_advanced.py").read_text()
    main = 'if __name__ == "__main__":'
    if main not in source:
        raise RuntimeError("the installed mgpcg_advanced.py changed: its __main__ block was not found")
    source = source[: source.index(main)]
    replacements = {
        'print(f"iter {it}, |residual|_2={math.sqrt(rTr)}")': "self._hist.append((rTr, time.perf_counter()))",
        "def __init__(self):\n        super().__init__(dim=3, N=128, n_mg_levels=4)":
            "def __init__(self, N=128):\n        super().__init__(dim=3, N=N, n_mg_levels=4)",
        "self.pixels = ti.field(dtype=float, shape=(self.N_gui, self.N_gui))": "pass  # GUI buffer not needed",
    }
    for old, new in replacements.items():
        if old not in source:
            raise RuntimeError(f"the installed mgpcg_advanced.py changed: {old.splitlines()[0].strip()!r} not found")
        source = source.replace(old, new)
    path = pathlib.Path(tempfile.mkdtemp()) / "taichi_mgpcg_advanced_patched.py"
    path.write_text(source)
    spec = importlib.util.spec_from_file_location("taichi_mgpcg_advanced_patched", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def peer_rhs(n: int) -> np.ndarray:
    """The example's right-hand side, 5 prod_d cos(5 pi I_d / N), evaluated as it does (f32)."""
    c = np.cos(np.float32(5 * math.pi) * np.arange(n, dtype=np.float32) / np.float32(n)).astype(np.float32)
    return (np.float32(5.0) * c[:, None, None] * c[None, :, None] * c[None, None, :]).astype(np.float32)


def dirichlet_box_apply(x: np.ndarray) -> np.ndarray:
    """6 x - sum of the 6 neighbours, zero outside the box (the peer's operator), in float64."""
    padded = np.pad(x.astype(np.float64), 1)
    c = padded[1:-1, 1:-1, 1:-1]
    return 6 * c - (
        padded[:-2, 1:-1, 1:-1] + padded[2:, 1:-1, 1:-1] + padded[1:-1, :-2, 1:-1]
        + padded[1:-1, 2:, 1:-1] + padded[1:-1, 1:-1, :-2] + padded[1:-1, 1:-1, 2:]
    )


def first_below(rel: list[float], times: list[float], tol: float):
    for i, value in enumerate(rel):
        if value < tol:
            return i + 1, times[i]
    return None, None


def run_peer(peer, n: int, max_iterations: int) -> dict:
    peer._hist = []
    peer.init()  # the example's right-hand side; x = 0
    peer.reduce(peer.r[0], peer.r[0])
    r0 = math.sqrt(peer.sum[None])
    ti.sync()
    start = time.perf_counter()
    peer.solve(max_iters=max_iterations, verbose=True)
    ti.sync()
    wall = time.perf_counter() - start
    rel = [math.sqrt(max(h[0], 0.0)) / r0 for h in peer._hist]
    times = [h[1] - start for h in peer._hist]
    out = {"iterations": len(rel), "seconds": wall, "final_relative_residual_recursive": rel[-1]}
    for tol in TOLERANCES:
        out[f"iterations_to_{tol:g}"], out[f"seconds_to_{tol:g}"] = first_below(rel, times, tol)
    solution = ti.field(ti.f32, shape=(n, n, n))
    peer.get_result(solution)
    b = peer_rhs(n).astype(np.float64)
    out["final_relative_residual_true"] = float(
        np.linalg.norm(b - dirichlet_box_apply(solution.to_numpy())) / np.linalg.norm(b)
    )
    out["residual_reduction_per_s"] = math.log10(1.0 / out["final_relative_residual_true"]) / wall
    out["residual_reduction_per_s_recursive"] = math.log10(1.0 / rel[-1]) / wall
    out["cell_iterations_per_s"] = n**3 * len(rel) / wall
    return out


def build_ours(n: int, problem: str):
    from physgaia_env.solvers.pressure import PressureSolver

    solver = PressureSolver((n, n, n))
    rhs = peer_rhs(n)
    mask = np.ones((n, n, n), np.int8)
    coefs = [np.ones((n + 1, n, n), np.float32), np.ones((n, n + 1, n), np.float32), np.ones((n, n, n + 1), np.float32)]
    if problem == "free_surface":
        mask[:, n // 2 :, :] = 0  # y is up: upper half air (its faces to the liquid stay Dirichlet)
        coefs[0][[0, -1]] = 0.0  # walls at x-, x+, y- (bottom), z-, z+
        coefs[1][:, 0] = 0.0
        coefs[2][:, :, [0, -1]] = 0.0
    solver.mask.from_numpy(mask)
    for field, c in zip((solver.coef_x, solver.coef_y, solver.coef_z), coefs):
        field.from_numpy(c)
    solver.rhs.from_numpy(rhs)
    return solver, int(mask.sum())


def run_ours(solver, unknowns: int, max_iterations: int) -> dict:
    out = {}
    for tol in TOLERANCES:
        ti.sync()
        stats = solver.solve(tolerance=tol, max_iterations=max_iterations, warm_start=False)
        ti.sync()
        if not stats.converged:
            raise RuntimeError(f"our solver did not reach {tol:g}: {stats}")
        out[f"iterations_to_{tol:g}"], out[f"seconds_to_{tol:g}"] = stats.iterations, stats.seconds
        out["final_relative_residual_true"] = stats.relative_residual
    out["iterations"], out["seconds"] = out[f"iterations_to_{TOLERANCES[-1]:g}"], out[f"seconds_to_{TOLERANCES[-1]:g}"]
    out["residual_reduction_per_s"] = math.log10(1.0 / out["final_relative_residual_true"]) / out["seconds"]
    out["cell_iterations_per_s"] = unknowns * out["iterations"] / out["seconds"]
    return out


def median_record(rounds: list[dict]) -> dict:
    out = {}
    for key in rounds[0]:
        values = [r[key] for r in rounds]
        out[key] = None if any(v is None for v in values) else float(np.median(values))
        if key in ("seconds", "residual_reduction_per_s") and None not in values:
            out[key + "_range"] = [float(min(values)), float(max(values))]
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=128, help="grid cells per axis (the example's own size is 128)")
    parser.add_argument("--threads", type=int, default=0, help="cpu_max_num_threads (0: Taichi's default, all cores)")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--arch", default="cpu", choices=["cpu", "cuda"])
    parser.add_argument("--max-iterations", type=int, default=400, help="the example's own cap")
    parser.add_argument("--no-write", action="store_true", help=f"print only; do not write {RESULTS.name}")
    args = parser.parse_args()

    options = {"arch": getattr(ti, args.arch), "default_fp": ti.f32, "offline_cache": True, "log_level": ti.WARN}
    if args.threads > 0:
        options["cpu_max_num_threads"] = args.threads
    ti.init(**options)
    load_start = os.getloadavg()
    peer = load_taichi_mgpcg().MGPCG_Example(N=args.n)
    ours = {problem: build_ours(args.n, problem) for problem in ("dirichlet_box", "free_surface")}
    run_peer(peer, args.n, args.max_iterations)  # warm-up: compiles every kernel
    for solver, unknowns in ours.values():
        run_ours(solver, unknowns, args.max_iterations)

    records = {"peer_dirichlet_box": [], "ours_dirichlet_box": [], "ours_free_surface": []}
    for _ in range(max(1, args.rounds)):
        records["peer_dirichlet_box"].append(run_peer(peer, args.n, args.max_iterations))
        for problem, (solver, unknowns) in ours.items():
            records[f"ours_{problem}"].append(run_ours(solver, unknowns, args.max_iterations))
    medians = {name: median_record(rounds) for name, rounds in records.items()}
    peer_rate = medians["peer_dirichlet_box"]["residual_reduction_per_s"]
    result = {
        "benchmark": "pressure solve, residual reduction per second next to taichi examples/algorithm/mgpcg_advanced.py",
        "taichi": ".".join(map(str, ti.__version__)),
        "arch": args.arch,
        "threads": args.threads if args.threads > 0 else os.cpu_count(),
        "grid": [args.n] * 3,
        "rounds": len(records["peer_dirichlet_box"]),
        "load_average_1min_start_end": [load_start[0], os.getloadavg()[0]],
        "norm": "||b - A x||_2 / ||b||_2; the peer stops on its recursive residual, its true final one is also given",
        "medians": medians,
        "ratio_reduction_per_s_vs_peer": {
            name: medians[name]["residual_reduction_per_s"] / peer_rate for name in ("ours_dirichlet_box", "ours_free_surface")
        },
        "ratio_reduction_per_s_vs_peer_per_round": {
            name: [o["residual_reduction_per_s"] / q["residual_reduction_per_s"]
                   for o, q in zip(records[name], records["peer_dirichlet_box"])]
            for name in ("ours_dirichlet_box", "ours_free_surface")
        },
        "ratio_reduction_per_s_vs_peer_recursive_residual": {
            name: medians[name]["residual_reduction_per_s"] / medians["peer_dirichlet_box"]["residual_reduction_per_s_recursive"]
            for name in ("ours_dirichlet_box", "ours_free_surface")
        },
        "per_round": records,
    }
    print(markdown_table(result))
    if not args.no_write:
        from physgaia_env.atomic import write_atomic

        RESULTS.parent.mkdir(parents=True, exist_ok=True)
        write_atomic(RESULTS, (json.dumps(result, indent=2) + "\n").encode())
        print(f"wrote {RESULTS}")


def markdown_table(result: dict) -> str:
    rows = [
        ("Taichi mgpcg_advanced.py", "Dirichlet box (its own)", "peer_dirichlet_box"),
        ("physgaia_env PressureSolver", "Dirichlet box (the peer's)", "ours_dirichlet_box"),
        ("physgaia_env PressureSolver", "free-surface pool", "ours_free_surface"),
    ]
    n = result["grid"][0]
    lines = [
        f"{n}^3, {result['arch']}, {result['threads']} threads, medians of {result['rounds']} interleaved rounds, "
        f"1-min load {result['load_average_1min_start_end'][0]:.1f} -> {result['load_average_1min_start_end'][1]:.1f}",
        "",
        "| solver | problem | iterations to 1e-4 / 1e-6 | seconds to 1e-4 / 1e-6 | final true residual "
        "| log10 reduction / s | cell-iterations / s |",
        "|---|---|---|---|---|---|---|",
    ]

    def fmt(value, spec):
        return "-" if value is None else format(value, spec)

    for solver, problem, key in rows:
        m = result["medians"][key]
        lines.append(
            f"| {solver} | {problem} | {fmt(m['iterations_to_0.0001'], '.0f')} / {fmt(m['iterations_to_1e-06'], '.0f')} "
            f"| {fmt(m['seconds_to_0.0001'], '.2f')} / {fmt(m['seconds_to_1e-06'], '.2f')} "
            f"| {m['final_relative_residual_true']:.1e} | {m['residual_reduction_per_s']:.2f} "
            f"| {m['cell_iterations_per_s'] / 1e6:.1f} M |"
        )
    ratios, lenient = result["ratio_reduction_per_s_vs_peer"], result["ratio_reduction_per_s_vs_peer_recursive_residual"]
    peer = result["medians"]["peer_dirichlet_box"]

    def spread(name):
        values = result["ratio_reduction_per_s_vs_peer_per_round"][name]
        return f"{min(values):.2f}x - {max(values):.2f}x"

    lines.append("")
    lines.append(
        f"reduction per second vs the peer (true residuals): {ratios['ours_dirichlet_box']:.2f}x on its problem "
        f"({spread('ours_dirichlet_box')} per round), {ratios['ours_free_surface']:.2f}x on the free-surface pool "
        f"({spread('ours_free_surface')}); crediting the peer with its recursive residual "
        f"({peer['final_relative_residual_recursive']:.1e}): {lenient['ours_dirichlet_box']:.2f}x and "
        f"{lenient['ours_free_surface']:.2f}x"
    )
    return "\n".join(lines)


if __name__ == "__main__":
    main()
