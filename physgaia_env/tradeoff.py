"""The speed-accuracy trade of the quality presets, measured per scene: run the study, summarise it.

`study(scene, presets, ...)` simulates a scene from reset at each preset and at the finest
resolution (``reference``, or `finer_preset`'s ``study``: reference with 1.5x its grid cells and
cloth edges), each with every seed, and reports per preset (`Study.rows`):

- cost: ``sim_s_per_frame`` (the world's advance, all substeps) and ``render_s_per_frame`` (the
  multi-view rendering), measured apart with the first frame of the first seed left out (it
  compiles the kernels); ``substeps_per_frame`` (the largest family's, from its frame
  statistics); ``points`` (rows of the ground truth, and those alive at the end), ``grids``
  (each family's grid: MPM nodes, FLIP / smoke cells, the cloth's collider signed-distance grid),
  ``cloth_vertices``; ``peak_rss_mb``: the resident-set high-water
  mark of the subprocess that ran the preset (``isolate=True``, one process per preset; None when
  run in this process, where the mark would include every earlier run);
- error against the finest run (seed 0 of each), split into what a preset changes and what it
  does not: ``body_com_error_m`` (the distance between each body's centre of mass, the mean of
  that body's alive points, per frame: mean and max over frames and bodies; independent of the
  particle sampling), ``orientation_error_deg`` (each rigid body's rotation from its
  ``rigid_poses`` quaternion), ``td_m`` and ``auop_mean`` of the points with the forecast oracle's
  matching (`tasks.metrics.oracle_score`: nearest at the first recorded frame, on growing sets only
  points alive there), also per point kind in ``td_by_kind_m``; and ``floor``: the same errors of
  the same preset run with the second seed (another particle sampling) against its first, the
  sampling noise a discretisation error cannot be told from;
- ``solver``: measures from each family's telemetry (keys below), and ``convergence_order``
  between successive presets: log(e_coarse / e_fine) / log(h_coarse / h_fine) with e the error
  against the finest and h the cell (MPM, FLIP, smoke: ``grid_cells``) or cloth edge
  (``cloth_edges``) size; an order against the finest itself is not defined (its error is 0 by
  construction) and is not reported.

Errors are also given as fractions of the scene's extent (``*_fraction``): the bounding-box
diagonal of the finest run's alive points at the first recorded frame, the extent the oracle
scores against. The solver measures (from ``telemetry`` keys):

- ``mpm``: ``volume_change_max`` = max over frames of max(1 - min_jacobian, max_jacobian - 1);
- ``xpbd``: ``mean_strain_mean`` (mean over frames of the mean edge strain), ``max_strain_max``;
- ``flip``: ``volume_error_max_abs`` = max |V(t) / (V(1) N(t) / N(1)) - 1| over the recorded
  frames, V the measured ``liquid_volume_m3``, N the ``particles`` alive, 1 the first frame;
- ``smoke``: the max |value| of every telemetry key naming ``divergence``; and in ``error``,
  ``density_l1_relative``: per frame sum |rho - rho_finest| / sum rho_finest over a common grid
  (each run's density averaged over blocks of its cells into cells of the study's coarsest
  preset, `pooled_density`), mean and max over the frames where the finest run holds smoke;
- every family: ``kinetic_energy_relative_error``: mean |KE - KE_finest| / max |KE_finest|.

A study is versioned with the solver sources it depends on: ``solver_source_sha256`` hashes the
files of the scene's solver families (`solver_source_files`), so a stored study can tell when
the solvers changed since it was measured (`physgaia_env.quality` refuses a stale study).
"""

from __future__ import annotations

import ast
import dataclasses
import functools
import hashlib
import math
import multiprocessing
import os
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any, Sequence

import numpy as np

from .quality import PRESETS, QualityPreset, get_preset
from .snapshot import POINT_KIND_NAMES

if TYPE_CHECKING:
    from .scene import Scene

STUDY_VERSION = 1
SOLVERS_DIR = Path(__file__).parent / "solvers"
#: The module of each solver family (`World._build_families`), the root of its source closure.
FAMILY_MODULES = {"mpm": "mpm_family", "xpbd": "cloth_family", "flip": "liquid_family", "smoke": "smoke_family",
                  "rigid": "rigid"}
#: Image size the rendering is timed at unless told otherwise (small: the study is about the solvers).
STUDY_WIDTH, STUDY_HEIGHT = 160, 180
FINER_FACTOR = 1.5


# ---------------------------------------------------------------------------- versioning
def solver_source_files(solvers: Sequence[str]) -> list[Path]:
    """The source files of the families `solvers` name: each family module and every module of
    ``physgaia_env.solvers`` it imports, transitively (relative imports inside the package)."""
    unknown = sorted(set(solvers) - set(FAMILY_MODULES))
    if unknown:
        raise ValueError(f"unknown solver(s) {unknown}; known: {sorted(FAMILY_MODULES)}")
    todo, seen = [FAMILY_MODULES[s] for s in solvers], set()
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        path = SOLVERS_DIR / f"{name}.py"
        if not path.is_file():
            raise FileNotFoundError(f"solver module {path.name} (needed by {sorted(solvers)}) is missing from {SOLVERS_DIR}")
        seen.add(name)
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.level == 1:  # from .x import ... / from . import x
                todo.extend([node.module] if node.module else [alias.name for alias in node.names])
    return sorted(SOLVERS_DIR / f"{name}.py" for name in seen if (SOLVERS_DIR / f"{name}.py").is_file())


def solver_source_hash(solvers: Sequence[str]) -> str:
    """SHA-256 over the names and bytes of `solver_source_files(solvers)` (computed once per process)."""
    return _source_hash(tuple(sorted(solvers)))


@functools.lru_cache(maxsize=None)
def _source_hash(solvers: tuple[str, ...]) -> str:
    digest = hashlib.sha256()
    for path in solver_source_files(solvers):
        digest.update(path.name.encode() + b"\0" + path.read_bytes() + b"\0")
    return digest.hexdigest()


def finer_preset(base: str | QualityPreset = "reference", factor: float = FINER_FACTOR, name: str = "study") -> QualityPreset:
    """`base` with `factor` times its grid cells and cloth edges (same CFL numbers): a resolution
    above reference for the study's finest run."""
    base = get_preset(base)
    return dataclasses.replace(base, name=name, grid_cells=int(round(base.grid_cells * factor)),
                               cloth_edges=int(round(base.cloth_edges * factor)))


def resolve_finest(name: str) -> QualityPreset:
    """A preset name, or ``study`` (`finer_preset` of reference)."""
    return finer_preset() if name == "study" else get_preset(name)


# ---------------------------------------------------------------------------- one run
@dataclasses.dataclass
class Run:
    """What one seed of one preset recorded: frame 0 is the state after reset (and `start` frames)."""

    preset: str
    seed: int
    positions: np.ndarray  # (T, N, 3) float32
    alive: np.ndarray  # (T, N) bool
    body_id: np.ndarray  # (N,)
    kinds: np.ndarray  # (N,)
    rigid_body_ids: np.ndarray  # (R,)
    rigid_poses: np.ndarray  # (T, R, 7)
    telemetry: list[dict]  # per timed frame: {family: {key: value}}
    sim_s: list[float]
    render_s: list[float]
    substeps: list[int]
    grids: dict[str, list[int]]
    peak_rss_mb: float | None = None
    density: np.ndarray | None = None  # (T, nx, ny, nz) float32: smoke density pooled to the study's coarsest cells


def pooled_density(volumes, grid_cells: int, target_cells: int) -> np.ndarray | None:
    """The snapshot's smoke density (summed over its volumes, which share one grid of
    `grid_cells` along the domain's longest side), averaged over blocks of
    ``grid_cells / target_cells`` cells a side: a block is one cell of the coarser grid, so two
    presets over the same domain compare cell for cell (cells past the grid's end count as 0,
    the still air outside the domain). None without volumes."""
    if not volumes:
        return None
    factor = grid_cells / target_cells
    if factor < 1 or factor != int(factor):
        raise ValueError(f"a smoke grid of {grid_cells} cells cannot be pooled onto {target_cells}: the study compares "
                         "densities on its coarsest preset's grid; use presets whose grid_cells are multiples of it")
    f = int(factor)
    density = np.sum([np.asarray(v.density, np.float64) for v in volumes], axis=0)
    blocks = [-(-n // f) for n in density.shape]
    padded = np.zeros([b * f for b in blocks])
    padded[: density.shape[0], : density.shape[1], : density.shape[2]] = density
    return padded.reshape(blocks[0], f, blocks[1], f, blocks[2], f).mean(axis=(1, 3, 5)).astype(np.float32)


def density_l1(run: "Run", truth: "Run") -> dict | None:
    """`run`'s relative L1 density error against `truth` per frame (module docstring): mean and
    max over the frames where `truth` holds smoke; None where either run has no smoke volume."""
    if run.density is None or truth.density is None:
        return None
    shape = np.minimum(run.density.shape[1:], truth.density.shape[1:])  # a grid rounded up by a cell has air there
    a = run.density[:, : shape[0], : shape[1], : shape[2]].astype(np.float64)
    b = truth.density[:, : shape[0], : shape[1], : shape[2]].astype(np.float64)
    total = b.sum(axis=(1, 2, 3))
    held = total > 0
    if not held.any():
        return None
    errors = np.abs(a - b).sum(axis=(1, 2, 3))[held] / total[held]
    return {"mean": float(errors.mean()), "max": float(errors.max())}


def _grid_shapes(world) -> dict[str, list[int]]:
    """Each family's grid shape: MPM nodes, FLIP / smoke cells, and for cloth its static colliders'
    signed-distance grid ((1, 1, 1) without one): cloth simulates on no grid."""
    shapes = {}
    for family in world.families:
        solver = getattr(family, "solver", None)
        for attribute in ("grid_shape", "shape"):
            shape = getattr(solver, attribute, None)
            if isinstance(shape, tuple) and len(shape) == 3:
                shapes[family.name] = [int(n) for n in shape]
                break
    return shapes


def simulate(scene: str | Scene, preset: QualityPreset, *, frames: int, start: int = 0, seeds: Sequence[int] = (0,),
             width: int = STUDY_WIDTH, height: int = STUDY_HEIGHT, cameras: Sequence[str] | None = None,
             density_cells: int | None = None) -> list[Run]:
    """Run `scene` at `preset` once per seed (one world: the kernels compile once) with the zero
    action: `start` untimed frames, then `frames` timed ones (simulation and rendering apart).
    Smoke density is kept pooled to `density_cells` (default: the preset's own grid)."""
    density_cells = density_cells or preset.grid_cells
    from .env import PhysGaiaEnv

    env = PhysGaiaEnv(scene, quality=preset, width=width, height=height, cameras=cameras)
    runs = []
    try:
        for seed in seeds:
            env.reset(seed=int(seed))
            world = env.world
            zero = np.zeros(env.action_space.shape)
            for _ in range(start):
                world.advance(zero)
            snaps, telemetry, sim_s, render_s, substeps = [world.snapshot()], [], [], [], []
            densities = [pooled_density(snaps[0].volumes, preset.grid_cells, density_cells)]
            for _ in range(frames):
                t0 = time.perf_counter()
                stats = world.advance(zero)
                t1 = time.perf_counter()
                snap = world.snapshot()
                env._observe(snap)  # the env's own multi-view rendering of this frame
                t2 = time.perf_counter()
                sim_s.append(t1 - t0)
                render_s.append(t2 - t1)
                substeps.append(max(s.substeps for s in stats.values()))
                telemetry.append({f.name: f.telemetry(stats.get(f.name)) for f in world.families})
                snaps.append(snap)
                densities.append(pooled_density(snap.volumes, preset.grid_cells, density_cells))
            first = snaps[0]
            runs.append(Run(
                preset=preset.name, seed=int(seed),
                positions=np.stack([s.positions_m for s in snaps]).astype(np.float32),
                alive=np.stack([s.alive_rows for s in snaps]),
                body_id=first.body_id.copy(), kinds=first.kinds.copy(), rigid_body_ids=first.rigid_body_ids.copy(),
                rigid_poses=np.stack([s.rigid_poses for s in snaps]).astype(np.float64),
                telemetry=telemetry, sim_s=sim_s, render_s=render_s, substeps=substeps, grids=_grid_shapes(world),
                density=None if densities[0] is None else np.stack(densities),
            ))
    finally:
        env.close()
    return runs


def _isolated_child(connection, scene, preset, kwargs) -> None:
    """Subprocess body: run `simulate` and send back the runs with this process's peak RSS."""
    from .allocation import peak_rss_mb

    try:
        runs = simulate(scene, preset, **kwargs)  # the env starts Taichi (default backend) at its first reset
        peak = peak_rss_mb()
        for run in runs:
            run.peak_rss_mb = peak
        connection.send(("ok", runs))
    except BaseException as error:  # reported by the parent with the preset's name
        connection.send(("error", f"{type(error).__name__}: {error}"))
    finally:
        connection.close()


def simulate_isolated(scene: str | Scene, preset: QualityPreset, **kwargs) -> list[Run]:
    """`simulate` in a fresh (spawned) process, so its resident-set high-water mark is this
    preset's alone (Taichi keeps every field for the life of its runtime)."""
    context = multiprocessing.get_context("spawn")
    receive, send = context.Pipe(duplex=False)
    process = context.Process(target=_isolated_child, args=(send, scene, preset, kwargs), daemon=True)
    process.start()
    send.close()
    try:
        status, payload = receive.recv()
    except EOFError:
        process.join()
        raise RuntimeError(f"the study's subprocess for preset {preset.name!r} died (exit code {process.exitcode}), "
                           "likely out of memory; run fewer frames or a coarser --finest") from None
    process.join()
    if status != "ok":
        raise RuntimeError(f"preset {preset.name!r}: {payload}")
    return payload


# ---------------------------------------------------------------------------- errors
def _body_centres(run: Run) -> tuple[np.ndarray, np.ndarray]:
    """Body ids and their centres of mass per frame (T, B, 3): the mean of the body's alive points, NaN where none."""
    bodies = np.unique(run.body_id)
    centres = np.full((len(run.positions), len(bodies), 3), np.nan)
    for j, body in enumerate(bodies):
        rows = run.body_id == body
        for t in range(len(run.positions)):
            alive = run.alive[t, rows]
            if alive.any():
                centres[t, j] = run.positions[t, rows][alive].astype(np.float64).mean(axis=0)
    return bodies, centres


def _quaternion_angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    dot = np.abs(np.sum(a / np.linalg.norm(a, axis=-1, keepdims=True) * b / np.linalg.norm(b, axis=-1, keepdims=True), axis=-1))
    return np.degrees(2.0 * np.arccos(np.clip(dot, 0.0, 1.0)))


def extent_m(run: Run) -> float:
    """Bounding-box diagonal of `run`'s alive points at its first recorded frame."""
    points = run.positions[0][run.alive[0]].astype(np.float64)
    return float(np.linalg.norm(points.max(axis=0) - points.min(axis=0)))


def compare(run: Run, truth: Run, extent: float) -> dict:
    """Errors of `run` against `truth` (see the module docstring); fractions of `extent`."""
    from .tasks.metrics import oracle_score

    if len(run.positions) != len(truth.positions):
        raise ValueError(f"runs of different lengths: {len(run.positions)} and {len(truth.positions)} frames")
    bodies_a, centres_a = _body_centres(run)
    bodies_b, centres_b = _body_centres(truth)
    common = np.intersect1d(bodies_a, bodies_b)
    distance = np.linalg.norm(centres_a[:, np.searchsorted(bodies_a, common)] - centres_b[:, np.searchsorted(bodies_b, common)], axis=-1)
    com_mean, com_max = float(np.nanmean(distance)), float(np.nanmax(distance))
    angles = []
    for body in np.intersect1d(run.rigid_body_ids, truth.rigid_body_ids):
        i = int(np.flatnonzero(run.rigid_body_ids == body)[0])
        j = int(np.flatnonzero(truth.rigid_body_ids == body)[0])
        angles.append(_quaternion_angle_deg(run.rigid_poses[:, i, 3:], truth.rigid_poses[:, j, 3:]))

    def trajectories(a: Run, b: Run, rows_a, rows_b) -> tuple[float, float]:
        grows = not (a.alive[:, rows_a].all() and b.alive[:, rows_b].all())
        score = oracle_score(a.positions[:, rows_a], b.positions[:, rows_b], extent_m=extent,
                             alive_a=a.alive[:, rows_a] if grows else None, alive_b=b.alive[:, rows_b] if grows else None)
        return score.td_m, score.auop_mean

    everything = np.ones(len(run.kinds), bool), np.ones(len(truth.kinds), bool)
    td, auop = trajectories(run, truth, *everything)
    by_kind = {}
    for kind in np.intersect1d(np.unique(run.kinds), np.unique(truth.kinds)):
        rows_a, rows_b = run.kinds == kind, truth.kinds == kind
        if run.alive[0, rows_a].any() and truth.alive[0, rows_b].any():
            by_kind[POINT_KIND_NAMES[int(kind)]] = trajectories(run, truth, rows_a, rows_b)[0]
    return {
        "body_com_error_m": {"mean": com_mean, "max": com_max},
        "body_com_error_fraction": {"mean": com_mean / extent, "max": com_max / extent},
        "orientation_error_deg": None if not angles else {"mean": float(np.mean(angles)), "max": float(np.max(angles))},
        "td_m": td,
        "td_fraction": td / extent,
        "auop_mean": auop,
        "td_by_kind_m": by_kind,
        "density_l1_relative": density_l1(run, truth),
    }


def solver_measures(run: Run, truth: Run | None) -> dict:
    """Per family, the measures of the module docstring from `run`'s telemetry."""
    out: dict[str, dict] = {}
    for name in run.telemetry[0] if run.telemetry else ():
        series = [frame[name] for frame in run.telemetry]
        measures: dict[str, float] = {}
        if name == "mpm":
            measures["volume_change_max"] = float(max(max(1.0 - s["min_jacobian"], s["max_jacobian"] - 1.0) for s in series))
        elif name == "xpbd":
            measures["mean_strain_mean"] = float(np.mean([s["mean_strain"] for s in series]))
            measures["max_strain_max"] = float(max(s["max_strain"] for s in series))
        elif name == "flip":
            volume = np.array([s["liquid_volume_m3"] for s in series])
            count = np.array([s["particles"] for s in series], dtype=np.float64)
            measures["volume_error_max_abs"] = float(np.abs(volume / (volume[0] * count / count[0]) - 1.0).max())
        for key in series[0]:
            if "divergence" in key and isinstance(series[0][key], (int, float)):
                measures[f"{key}_max_abs"] = float(max(abs(s[key]) for s in series))
        if truth is not None and "kinetic_energy_j" in series[0] and name in truth.telemetry[0]:
            energy = np.array([s["kinetic_energy_j"] for s in series])
            reference = np.array([frame[name]["kinetic_energy_j"] for frame in truth.telemetry])
            scale = float(np.abs(reference).max())
            measures["kinetic_energy_relative_error"] = float(np.abs(energy - reference).mean() / scale) if scale > 0 else 0.0
        out[name] = measures
    return out


# ---------------------------------------------------------------------------- the study
def _timed(runs: list[Run], key: str) -> float:
    """Mean seconds per frame over every seed's frames, the first seed's first frame (kernel
    compilation) left out unless it is the only one."""
    values = [v for i, run in enumerate(runs) for j, v in enumerate(getattr(run, key)) if (i, j) != (0, 0)]
    return float(np.mean(values if values else getattr(runs[0], key)))


def resolution(preset: QualityPreset, solvers: Sequence[str]) -> int:
    """The resolution a preset sets for these solvers: grid cells, or cloth edges for cloth alone."""
    return preset.cloth_edges if set(solvers) <= {"xpbd", "rigid"} else preset.grid_cells


def _cost(runs: list[Run]) -> dict:
    run = runs[0]
    return {
        "sim_s_per_frame": _timed(runs, "sim_s"),
        "render_s_per_frame": _timed(runs, "render_s"),
        "substeps_per_frame": float(np.mean([s for r in runs for s in r.substeps])),
        "points": int(run.positions.shape[1]),
        "points_alive_end": int(run.alive[-1].sum()),
        "grids": run.grids,
        "grid_cells_total": int(sum(math.prod(shape) for shape in run.grids.values())),
        "cloth_vertices": int((run.kinds == POINT_KIND_NAMES.index("cloth_vertex")).sum()),
        "peak_rss_mb": run.peak_rss_mb,
    }


def study(scene: str | Scene, presets: Sequence[str | QualityPreset] = ("draft", "default"), *,
          finest: str | QualityPreset = "reference", frames: int = 6, start: int = 0, seeds: Sequence[int] = (0, 1),
          width: int = STUDY_WIDTH, height: int = STUDY_HEIGHT, cameras: Sequence[str] | None = None,
          isolate: bool = False, finest_seeds: Sequence[int] | None = None, progress=None) -> dict:
    """Run the study of `scene` (module docstring) and return it as a JSON-ready dict.

    `finest_seeds` (default: `seeds`) are the finest run's own seeds: ``(0,)`` affords a costly
    finest run once, without its own sampling floor (its row's ``floor`` is then None); the
    first must be the first of `seeds`, the run every preset is scored against.

    `isolate` runs each preset in its own subprocess (peak memory measured; a registered scene
    name or a picklable Scene); otherwise all run in this process (peak memory None).
    `progress(str)` is called after each preset."""
    from .scenes import load_scene

    if isinstance(frames, bool) or not isinstance(frames, int) or frames < 1:
        raise ValueError(f"frames must be a positive integer, got {frames!r}")
    if isinstance(start, bool) or not isinstance(start, int) or start < 0:
        raise ValueError(f"start must be a non-negative integer, got {start!r}")
    seeds = [int(s) for s in seeds]
    if not seeds or len(set(seeds)) != len(seeds):
        raise ValueError(f"seeds must be distinct and at least one (two give the sampling floor), got {seeds}")
    finest_seeds = seeds if finest_seeds is None else [int(s) for s in finest_seeds]
    if not finest_seeds or finest_seeds[0] != seeds[0] or len(set(finest_seeds)) != len(finest_seeds):
        raise ValueError(f"finest_seeds must be distinct and begin with the first seed {seeds[0]}, got {finest_seeds}")
    base = load_scene(scene) if isinstance(scene, str) else scene
    finest_preset = resolve_finest(finest) if isinstance(finest, str) else finest
    ladder = [get_preset(p) for p in presets if (p if isinstance(p, str) else p.name) != finest_preset.name]
    ladder = sorted(ladder, key=lambda p: resolution(p, base.solvers)) + [finest_preset]
    if len({p.name for p in ladder}) != len(ladder):
        raise ValueError(f"presets must have distinct names, got {[p.name for p in ladder]}")
    if resolution(ladder[-1], base.solvers) < max(resolution(p, base.solvers) for p in ladder):
        raise ValueError(f"finest preset {finest_preset.name!r} is coarser than another preset of the study; "
                         "choose --finest reference or study")
    run_one = simulate_isolated if isolate else simulate
    kwargs = dict(frames=frames, start=start, seeds=seeds, width=width, height=height, cameras=cameras,
                  density_cells=min(p.grid_cells for p in ladder))
    runs = {}
    for preset in reversed(ladder):  # the finest first: a study that cannot afford it stops early
        own = {**kwargs, "seeds": finest_seeds} if preset is finest_preset else kwargs
        runs[preset.name] = run_one(scene if isolate else base, preset, **own)  # a subprocess loads a name itself
        if not runs[preset.name][0].alive[0].any():  # checked on the finest, before the other presets run
            raise ValueError(f"scene {base.name!r} has no points alive at the first recorded frame (frame {start}: its "
                             "point set is born later); start later (--start), where its points exist")
        if progress:
            progress(f"{base.name} {preset.name}: {_timed(runs[preset.name], 'sim_s'):.3f} s/frame simulated")
    truth = runs[finest_preset.name][0]
    extent = extent_m(truth)
    if not extent > 0:
        raise ValueError(f"scene {base.name!r}: its points occupy a single point at the first frame; no extent to scale errors by")
    rows = {}
    for preset in ladder:
        preset_runs = runs[preset.name]
        rows[preset.name] = {
            "preset": dataclasses.asdict(preset),
            "resolution": resolution(preset, base.solvers),
            **_cost(preset_runs),
            "error": compare(preset_runs[0], truth, extent),
            "floor": compare(preset_runs[1], preset_runs[0], extent) if len(preset_runs) > 1 else None,
            "solver": solver_measures(preset_runs[0], truth),
        }
    orders = {}
    for coarse, fine in zip(ladder[:-2], ladder[1:-1]):
        orders[f"{coarse.name}->{fine.name}"] = _orders(rows[coarse.name], rows[fine.name])
    return {
        "study_version": STUDY_VERSION,
        "scene": base.name,
        "solvers": sorted(base.solvers),
        "solver_source_sha256": solver_source_hash(sorted(base.solvers)),
        "finest": finest_preset.name,
        "frames": frames,
        "start": start,
        "seeds": seeds,
        "finest_seeds": finest_seeds,
        "fps": base.fps,
        "image": {"width": width, "height": height, "cameras": None if cameras is None else list(cameras)},
        "extent_m": extent,
        "extent_method": "bounding-box diagonal of the finest run's alive points at the first recorded frame",
        "memory_method": "peak RSS of the preset's own subprocess" if isolate else "not measured (runs in one process)",
        "load_average": list(os.getloadavg()),
        "measured_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "rows": rows,
        "convergence_order": orders,
    }


def _orders(coarse: dict, fine: dict) -> dict:
    """Observed orders of the body COM error (mean) and TD between two presets (None where undefined)."""
    ratio = coarse["resolution"] / fine["resolution"]
    out = {}
    for name, get in (("body_com", lambda r: r["error"]["body_com_error_m"]["mean"]), ("td", lambda r: r["error"]["td_m"])):
        a, b = get(coarse), get(fine)
        out[name] = math.log(a / b) / math.log(1.0 / ratio) if a > 0 and b > 0 and ratio != 1 else None
    return out


# ---------------------------------------------------------------------------- reporting
def grid_label(row: dict) -> str:
    """``mpm 36x39x36``; the cloth's grid is its colliders' SDF (``xpbd sdf 20x217x19``)."""
    return " ".join(f"{family}{' sdf' if family == 'xpbd' else ''} {'x'.join(map(str, shape))}"
                    for family, shape in row["grids"].items()) or "-"


def ordered_rows(study_: dict) -> list[tuple[str, dict]]:
    """A study's (preset, row) pairs, coarsest first (JSON files keep them sorted by name)."""
    return sorted(study_["rows"].items(), key=lambda item: item[1]["resolution"])


def table(studies: dict[str, dict]) -> str:
    """Plain-text table of merged studies ({scene: study})."""
    header = (f"{'scene':<13} {'preset':<9} {'res':>4} {'grids':<18} {'sim s/fr':>9} {'rend s/fr':>9} {'substeps':>8} {'points':>8} "
              f"{'RSS MB':>7} {'COM err %':>9} {'floor %':>8} {'TD %':>7} {'TD floor %':>10} {'rot deg':>8}")
    lines = [header]
    for scene, s in studies.items():
        for name, row in ordered_rows(s):
            error, floor = row["error"], row["floor"]
            rss = "-" if row["peak_rss_mb"] is None else f"{row['peak_rss_mb']:.0f}"
            grids = grid_label(row)
            rot = "-" if error["orientation_error_deg"] is None else f"{error['orientation_error_deg']['mean']:.2f}"
            lines.append(
                f"{scene:<13} {name:<9} {row['resolution']:>4} {grids:<18} {row['sim_s_per_frame']:>9.3f} {row['render_s_per_frame']:>9.3f} "
                f"{row['substeps_per_frame']:>8.0f} {row['points']:>8} {rss:>7} "
                f"{100 * error['body_com_error_fraction']['mean']:>9.3f} "
                f"{'-' if floor is None else format(100 * floor['body_com_error_fraction']['mean'], '.3f'):>8} "
                f"{100 * error['td_fraction']:>7.3f} {'-' if floor is None else format(100 * floor['td_fraction'], '.3f'):>10} {rot:>8}"
            )
    return "\n".join(lines)


def plot(studies: dict[str, dict], path: Path) -> None:
    """Pareto plot (log-log): body COM error (% of extent) and TD against simulated s/frame, one
    curve per scene, each preset's sampling floor as an x (where it is not 0); the finest row
    (error 0 by construction) is left out. Written atomically."""
    import io

    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    from .atomic import write_atomic

    figure = Figure(figsize=(10, 4.2))
    axes = figure.subplots(1, 2)
    colors = matplotlib.colormaps["tab20"].colors  # 13+ scenes: the default 10-colour cycle repeats
    for index, (scene, s) in enumerate(studies.items()):
        rows = [r for name, r in ordered_rows(s) if name != s["finest"]]
        if not rows:
            continue
        cost = [r["sim_s_per_frame"] for r in rows]
        for ax, key in zip(axes, ("com", "td")):
            error = [100 * (r["error"]["body_com_error_fraction"]["mean"] if key == "com" else r["error"]["td_fraction"]) for r in rows]
            line, = ax.plot(cost, np.maximum(error, 1e-6), "o-", label=scene, color=colors[(2 * index) % 20 + (index // 10) % 2])
            floors = [(x, 100 * (r["floor"]["body_com_error_fraction"]["mean"] if key == "com" else r["floor"]["td_fraction"]))
                      for x, r in zip(cost, rows) if r["floor"] is not None]
            floors = [(x, y) for x, y in floors if y > 0]  # a deterministic scene's floor is 0: off a log axis
            if floors:  # the sampling floor: the same preset with another seed
                ax.plot(*zip(*floors), "x", color=line.get_color())
            for x, y, r in zip(cost, error, rows):
                ax.annotate(r["preset"]["name"], (x, max(y, 1e-6)), fontsize=7, textcoords="offset points", xytext=(3, 3))
    for ax, title in zip(axes, ("body centre-of-mass error (x: sampling floor)", "particle TD, oracle matching (x: floor)")):
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("simulation s / frame (measured under load)")
        ax.set_ylabel("% of the scene's extent, against the finest run")
        ax.set_title(title)
        ax.grid(True, which="both", alpha=0.3)
    if axes[1].get_lines():
        axes[1].legend(fontsize=7, loc="best")
    figure.tight_layout()
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=110)
    write_atomic(Path(path), buffer.getvalue())


def write_json(data: Any, path: Path) -> None:
    """`data` as indented JSON, written atomically."""
    import json

    from .atomic import write_atomic

    write_atomic(Path(path), (json.dumps(data, indent=1, sort_keys=True) + "\n").encode())


# ---------------------------------------------------------------------------- command line
def add_subcommands(subparsers) -> None:
    """``physgaia tradeoff SCENE ...`` (registered in `physgaia_env.cli.SUBCOMMAND_MODULES`)."""
    parser = subparsers.add_parser(
        "tradeoff",
        help="measure each quality preset's cost and error against a finer run of a scene",
        description="Simulate SCENE at each preset and at the finest one, and write DIR/<scene>_tradeoff.json, "
        "DIR/<scene>_tradeoff.png (error against s/frame, log-log) and print a table. Rendering is timed at "
        f"{STUDY_WIDTH}x{STUDY_HEIGHT} unless --width/--height say otherwise.",
    )
    parser.add_argument("scene", help="scene name (Cow) or env id (PhysGaia/Cow-v0); see `physgaia list`")
    parser.add_argument("--presets", nargs="+", default=["draft", "default"], choices=list(PRESETS),
                        help="presets to study (default: %(default)s)")
    parser.add_argument("--finest", default="reference", choices=[*PRESETS, "study"],
                        help="the run every preset is scored against; 'study' is reference with "
                        f"{FINER_FACTOR:g}x its grid cells and cloth edges (default: %(default)s)")
    parser.add_argument("--frames", type=int, default=6, metavar="N", help="frames recorded and timed (default: %(default)s)")
    parser.add_argument("--start", type=int, default=0, metavar="S", help="frames simulated before them, untimed (default: %(default)s)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1], metavar="SEED",
                        help="seeds; the second gives the sampling floor (default: %(default)s)")
    parser.add_argument("--width", type=int, default=STUDY_WIDTH, help="image width the rendering is timed at (default: %(default)s)")
    parser.add_argument("--height", type=int, default=STUDY_HEIGHT, help="image height (default: %(default)s)")
    parser.add_argument("--cameras", nargs="+", metavar="CAMERA", help="cameras rendered (default: the whole rig)")
    parser.add_argument("--out", type=Path, default=Path("tradeoff"), metavar="DIR", help="output folder (default: %(default)s)")
    parser.add_argument("--in-process", action="store_true",
                        help="run every preset in this process (faster to start; peak memory is then not measured)")
    parser.set_defaults(func=tradeoff_command)


def tradeoff_command(args) -> int:
    """``physgaia tradeoff``: run the study, write its JSON and plot, print its table."""
    import sys

    from .cli import UsageError, resolve_scene
    from .world import SimulationError

    name = resolve_scene(args.scene)
    if args.out.exists() and not args.out.is_dir():
        raise UsageError(f"--out {str(args.out)!r} exists and is not a folder")
    for flag, value, low in (("--frames", args.frames, 1), ("--start", args.start, 0)):
        if value < low:
            raise UsageError(f"{flag} must be >= {low}, got {value}")
    try:
        result = study(name, args.presets, finest=args.finest, frames=args.frames, start=args.start, seeds=args.seeds,
                       width=args.width, height=args.height, cameras=args.cameras, isolate=not args.in_process,
                       progress=lambda line: print(line, file=sys.stderr, flush=True))
    except (SimulationError, RuntimeError) as error:
        print(f"physgaia tradeoff: the study of {name} failed: {error}", file=sys.stderr)
        return 1
    except ValueError as error:
        raise UsageError(str(error)) from None
    args.out.mkdir(parents=True, exist_ok=True)
    write_json(result, args.out / f"{name}_tradeoff.json")
    plot({name: result}, args.out / f"{name}_tradeoff.png")
    print(table({name: result}))
    print(f"wrote {args.out / f'{name}_tradeoff.json'} and {name}_tradeoff.png (errors against {result['finest']!r}, "
          f"extent {result['extent_m']:.3f} m; memory: {result['memory_method']})", file=sys.stderr)
    return 0
