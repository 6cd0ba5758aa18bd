"""What a scene allocates at a quality preset: solver families, grids, points and memory.

"Model only what a scene requires": a scene must not pay for a solver or a grid region it does
not use. `allocation(scene, quality)` builds the scene's `World` at the preset exactly as an
env's first ``reset()`` does (the renderer is not built, no frame is stepped) and reports, per
solver family:

- its grids: shape, spacing, the box they cover and the box they serve (the MPM grid, the FLIP
  and smoke grids: the scene's domain; the cloth's collider grid: its bounded colliders; a
  rigid body's signed-distance grid: its rest mesh, in its body frame), with the padding between
  the two in cells;
- the box its own bodies occupy at t = 0 (MPM bodies, the liquid, the smoke sources, the
  cloths), for how much of a domain grid they fill;
- its points (MPM particles, FLIP particle rows, cloth vertices, smoke tracer rows) and grid cells;
- the bytes of its Taichi fields, counted from every field's shape and dtype (a walk over the
  family's solver objects), split into fields with one row per point, fields over the grid and
  the rest; and, for the bodies stepped by MuJoCo, the model's and data's buffer sizes;
- its static colliders' signed-distance fields and the share of their nodes near a collider
  (`NEAR_SURFACE_CELLS`): a grid whose nodes are mostly far from every collider pays for a
  region no contact reads.

`taichi_tree_bytes` is Taichi's own size of the field trees (SNode trees) holding those fields:
an independent check of the count (the two agree to alignment padding when every field of those
trees was found). `peak_rss_mb` is this process's resident-set high-water mark: it is the
scene's only in a fresh process (``physgaia allocation``, ``benchmarks/bench_allocation.py``);
Taichi never frees a field, so a process that built other worlds reports their memory too.
"""

from __future__ import annotations

import resource
import sys
from dataclasses import asdict, dataclass

import numpy as np

from .geometry import HalfSpace
from .quality import PRESETS, QualityPreset, get_preset
from .scene import Body, Cloth, Liquid, Scene, Smoke
from .scenes import load_scene

#: Solver objects are walked this many attribute levels below a family (solver -> sub-solver -> list).
WALK_DEPTH = 4
#: The solvers' attributes holding their static colliders' signed distance (and normal, friction) on grid nodes,
#: and the cloth's index of its stored blocks.
COLLIDER_FIELDS = ("col_sdf", "col_n", "col_mu", "static_sdf", "col_block")
#: A collider-grid node is "near" a collider when inside one or within this many cells of its surface:
#: the nodes a contact can read. The others only say "far", as a point outside the grid does.
NEAR_SURFACE_CELLS = 4


@dataclass(frozen=True)
class Grid:
    """One grid a family allocates: `shape` nodes or cells of `dx_m` covering `covers_lo/hi_m`,
    built for the region `serves` (`serves_lo/hi_m`); `padding_cells` is the most the covered box
    extends past the served one on any side, in cells."""

    name: str
    shape: tuple[int, int, int]
    dx_m: float
    covers_lo_m: tuple[float, float, float]
    covers_hi_m: tuple[float, float, float]
    serves: str
    serves_lo_m: tuple[float, float, float]
    serves_hi_m: tuple[float, float, float]
    stored_nodes: int | None = None  # nodes held in memory where the grid is block-sparse (the cloth's collider grid)

    @property
    def padding_cells(self) -> float:
        lo = np.subtract(self.serves_lo_m, self.covers_lo_m)
        hi = np.subtract(self.covers_hi_m, self.serves_hi_m)
        return float(np.max(np.concatenate([lo, hi])) / self.dx_m)


@dataclass(frozen=True)
class FamilyAllocation:
    """What one solver family allocated (see the module docstring)."""

    name: str
    points: int
    points_name: str
    grid_cells: int  # nodes or cells of the family's main grid (0 without one)
    grids: tuple[Grid, ...]
    bodies_lo_m: tuple[float, float, float]
    bodies_hi_m: tuple[float, float, float]
    n_fields: int
    field_bytes: int
    point_field_bytes: int  # fields with one row per point
    grid_field_bytes: int  # fields of at least `grid_cells` elements (grid values, per-cell lists, scatter copies)
    largest_fields: tuple[tuple[str, tuple[int, ...], int], ...]  # (attribute, shape, bytes), the three largest
    collider_grid: dict | None  # {"nodes", "bytes", "near_surface_fraction"} of the static-collider sdf fields
    mujoco: dict | None  # {"bodies", "geoms", "model_bytes", "data_bytes"} with rigid bodies, else None


@dataclass(frozen=True)
class Allocation:
    """A scene's allocation at one preset; `as_dict()` for JSON."""

    scene: str
    quality: str
    solvers: tuple[str, ...]  # built: the families' names, and "rigid" where MuJoCo steps rigid bodies
    domain_lo_m: tuple[float, float, float]
    domain_hi_m: tuple[float, float, float]
    families: tuple[FamilyAllocation, ...]
    field_bytes: int
    taichi_tree_bytes: int
    peak_rss_mb: float

    def family(self, name: str) -> FamilyAllocation:
        for family in self.families:
            if family.name == name:
                return family
        raise KeyError(f"scene {self.scene!r} allocates no {name!r} family; it has {[f.name for f in self.families]}")

    def as_dict(self) -> dict:
        out = asdict(self)
        for family, entry in zip(self.families, out["families"]):
            for grid, row in zip(family.grids, entry["grids"]):
                row["padding_cells"] = grid.padding_cells
        return out


def allocation(scene: str | Scene, quality: str | QualityPreset = "default") -> Allocation:
    """Build `scene`'s World at `quality` (a preset name or `QualityPreset`) and report what it allocated."""
    from .runtime import ensure_taichi

    scene = load_scene(scene) if isinstance(scene, str) else scene
    preset = get_preset(quality)
    ensure_taichi()
    from .world import World

    return world_allocation(World(scene, preset))


def world_allocation(world) -> Allocation:
    """What an existing `World` allocated (e.g. ``env.unwrapped.world`` after ``reset()``)."""
    from taichi.lang import impl

    scene = world.scene
    families, trees = [], set()
    for family in world.families:
        fields = _fields(family)
        trees |= {field.snode._snode_tree_id for _, field in fields}
        families.append(_family(scene, family, fields))
    program = impl.get_runtime().prog
    tree_bytes = sum(int(program.get_snode_root(tree).cell_size_bytes) for tree in trees)
    solvers = sorted({f.name for f in world.families} | {"rigid" for f in families if f.mujoco is not None})
    return Allocation(scene.name, world.preset.name, tuple(solvers), _tuple(scene.domain_lo_m), _tuple(scene.domain_hi_m),
                      tuple(families), sum(f.field_bytes for f in families), tree_bytes, peak_rss_mb())


def peak_rss_mb() -> float:
    """This process's peak resident set size (MB)."""
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / (1024.0 * 1024.0 if sys.platform == "darwin" else 1024.0)  # bytes on macOS, kilobytes on Linux


# ---------------------------------------------------------------------------- Taichi fields
def _fields(root) -> list[tuple[str, object]]:
    """Every Taichi field reachable from `root` through attributes of PhysGaia objects, lists,
    tuples and dicts (each field once), with its attribute path."""
    from taichi.lang.field import Field

    found: dict[int, tuple[str, object]] = {}
    visited: set[int] = set()

    def walk(obj, path: str, depth: int) -> None:
        if isinstance(obj, Field):
            found.setdefault(id(obj), (path, obj))
            return
        if depth > WALK_DEPTH or id(obj) in visited:
            return
        visited.add(id(obj))
        if isinstance(obj, (list, tuple)):
            for i, item in enumerate(obj):
                walk(item, f"{path}[{i}]", depth + 1)
        elif isinstance(obj, dict):
            for key, item in obj.items():
                walk(item, f"{path}[{key!r}]", depth + 1)
        elif type(obj).__module__.startswith("physgaia_env.") and hasattr(obj, "__dict__"):
            for key, item in vars(obj).items():
                walk(item, f"{path}.{key}", depth + 1)

    walk(root, root.name, 0)
    return list(found.values())


def field_bytes(field) -> int:
    """Bytes of a Taichi field: elements (its shape) x components (a vector or matrix field's n x m) x dtype size."""
    from taichi.lang.matrix import MatrixField
    from taichi.lang.util import to_numpy_type

    components = field.n * field.m if isinstance(field, MatrixField) else 1
    return int(np.prod(field.shape, dtype=np.int64)) * components * np.dtype(to_numpy_type(field.dtype)).itemsize


# ---------------------------------------------------------------------------- per family
def _family(scene: Scene, family, fields) -> FamilyAllocation:
    solver = family.solver
    rigid = _rigid_solver(family)
    points, grids, kind = _points_and_grids(scene, family)
    if rigid is not None:
        grids += _rigid_grids(rigid.model)
    main = grids[0] if grids and grids[0].serves != "rigid body" else None
    cells = 0 if main is None else main.stored_nodes or int(np.prod(main.shape))
    sizes = [(path, tuple(int(n) for n in f.shape), field_bytes(f)) for path, f in fields]
    per_point = sum(b for _, shape, b in sizes if shape[:1] == (points,))
    per_grid = sum(b for _, shape, b in sizes if shape[:1] != (points,) and cells and np.prod(shape) >= cells)
    lo, hi = _bodies_box(scene, family.name)
    mujoco = None
    if rigid is not None:
        model, data = rigid._mj, rigid._data  # the solver's own MuJoCo model and data (no public accessor)
        mujoco = {"bodies": len(rigid.model.names), "geoms": int(model.ngeom), "model_bytes": int(model.nbuffer),
                  "data_bytes": int(data.nbuffer + data.narena)}
    return FamilyAllocation(
        name=family.name, points=points, points_name=kind, grid_cells=cells, grids=tuple(grids),
        bodies_lo_m=lo, bodies_hi_m=hi, n_fields=len(fields), field_bytes=sum(b for *_, b in sizes),
        point_field_bytes=per_point, grid_field_bytes=per_grid,
        largest_fields=tuple(sorted(sizes, key=lambda s: -s[2])[:3]), collider_grid=_collider_grid(solver, sizes),
        mujoco=mujoco,
    )


def _collider_grid(solver, sizes) -> dict | None:
    """The static colliders' sdf fields: nodes, bytes and the fraction of nodes near a collider
    (0 where the scene has no bounded collider and the fields hold only "far")."""
    fields = [(shape, size) for path, shape, size in sizes if path.rsplit(".", 1)[-1] in COLLIDER_FIELDS]
    if not fields:
        return None
    model = solver.model
    if hasattr(model, "static_sdf_nodes"):  # FLIP, smoke: the grid's nodes
        sdf, dx = model.static_sdf_nodes, model.dx_m
    else:  # MPM: the grid's nodes; cloth: its own collider grid (None without a bounded collider)
        sdf, dx = model.collider_sdf_m, getattr(model, "collider_dx_m", getattr(model, "dx_m", 0.0))
    nodes = int(np.prod(next(shape for path, shape, _ in sizes if path.endswith(("col_sdf", "static_sdf")))))
    near = 0.0 if sdf is None else float(np.count_nonzero(np.asarray(sdf) <= NEAR_SURFACE_CELLS * float(dx))) / nodes
    return {"nodes": nodes, "bytes": sum(size for _, size in fields), "near_surface_fraction": near}


def _points_and_grids(scene: Scene, family) -> tuple[int, list[Grid], str]:
    """The family's point count, its grids and what its points are."""
    solver = family.solver
    lo, hi = np.asarray(scene.domain_lo_m), np.asarray(scene.domain_hi_m)
    if family.name == "mpm":
        from .solvers.mpm_scene import grid_geometry

        origin, dx, shape = grid_geometry(scene, family.preset)
        top = origin + (np.asarray(shape) - 1) * dx  # nodes
        return solver.n, [Grid("mpm nodes", shape, dx, _tuple(origin), _tuple(top), "domain", _tuple(lo), _tuple(hi))], "particles"
    if family.name in ("flip", "smoke"):
        model = solver.model
        top = np.asarray(model.origin_m) + np.asarray(model.shape) * model.dx_m  # cells
        points = solver.n if family.name == "flip" else solver.n_tracers
        grid = Grid(f"{family.name} cells", tuple(int(n) for n in model.shape), float(model.dx_m), _tuple(model.origin_m),
                    _tuple(top), "domain", _tuple(lo), _tuple(hi))
        return points, [grid], "particle rows" if family.name == "flip" else "tracer rows"
    # cloth: no simulation grid, only its bounded colliders' signed distance (if any)
    model, grids = solver.model, []
    if model.collider_sdf_m is not None:
        bounded = [c.shape.bounds() for c in scene.colliders if not isinstance(c.shape, HalfSpace)]
        shape = tuple(int(n) for n in model.collider_grid_shape)
        origin = np.asarray(model.collider_origin_m, np.float64)
        top = origin + (np.asarray(shape) - 1) * model.collider_dx_m
        grids.append(Grid("cloth collider sdf", shape, float(model.collider_dx_m), _tuple(origin), _tuple(top),
                          "bounded colliders", _tuple(np.min([b[0] for b in bounded], axis=0)),
                          _tuple(np.max([b[1] for b in bounded], axis=0)), stored_nodes=int(model.collider_sdf_m.size)))
    return family.n_vertices, grids, "vertices"


def _rigid_grids(model) -> list[Grid]:
    """Each rigid body's signed-distance grid (body frame) against its rest mesh's box."""
    grids = []
    for name, origin, dx, sdf, vertices in zip(model.names, model.sdf_origin_m, model.sdf_dx_m, model.sdf_m,
                                               model.mesh_vertices_body_m):
        top = np.asarray(origin, np.float64) + (np.asarray(sdf.shape) - 1) * float(dx)
        grids.append(Grid(f"rigid sdf {name}", tuple(int(n) for n in sdf.shape), float(dx), _tuple(origin), _tuple(top),
                          "rigid body", _tuple(vertices.min(axis=0)), _tuple(vertices.max(axis=0))))
    return grids


def _rigid_solver(family):
    """The family's MuJoCo `RigidSolver` (None without rigid bodies; MuJoCo is then not imported)."""
    return getattr(family, "rigid", None) or getattr(getattr(family, "coupling", None), "rigid", None)


def _bodies_box(scene: Scene, family: str) -> tuple[tuple, tuple]:
    """The box the family's own bodies occupy at t = 0 (smoke: its sources where they start)."""
    kind = {"mpm": Body, "xpbd": Cloth, "flip": Liquid, "smoke": Smoke}[family]
    boxes = []
    for body in scene.bodies:
        if isinstance(body, Smoke) and kind is Smoke:
            boxes += [source.shape.bounds() for source in body.sources]
        elif isinstance(body, Body) and kind is Body:
            boxes.append(body.shape.bounds())
        elif isinstance(body, kind):
            boxes.append(body.bounds())
    return _tuple(np.min([b[0] for b in boxes], axis=0)), _tuple(np.max([b[1] for b in boxes], axis=0))


def _tuple(values) -> tuple[float, ...]:
    return tuple(float(v) for v in values)


# ---------------------------------------------------------------------------- report
def format_report(report: Allocation) -> str:
    """The allocation as the lines ``physgaia allocation`` prints."""
    mb = 1e-6
    lines = [f"{report.scene} at {report.quality}: solvers {', '.join(report.solvers)}; domain "
             f"{_box(report.domain_lo_m, report.domain_hi_m)}"]
    for f in report.families:
        per_point = f.point_field_bytes / f.points if f.points else 0.0
        lines.append(f"  {f.name}: {f.points} {f.points_name}; {f.field_bytes * mb:.2f} MB in {f.n_fields} Taichi fields "
                     f"({f.point_field_bytes * mb:.2f} MB per-point, {per_point:.0f} B each; "
                     f"{f.grid_field_bytes * mb:.2f} MB grid-sized)")
        for g in f.grids:
            lines.append(f"    grid {g.name}: {'x'.join(map(str, g.shape))}, dx {g.dx_m:.4g} m, covers "
                         f"{_box(g.covers_lo_m, g.covers_hi_m)} = its {g.serves} + {g.padding_cells:.1f} cells"
                         + (f"; block-sparse, {g.stored_nodes} nodes stored" if g.stored_nodes else ""))
        volume = np.prod(np.subtract(f.bodies_hi_m, f.bodies_lo_m))
        if f.grids and f.grids[0].serves == "domain":
            grid = f.grids[0]
            share = volume / np.prod(np.subtract(grid.covers_hi_m, grid.covers_lo_m))
            lines.append(f"    its bodies at t = 0: {_box(f.bodies_lo_m, f.bodies_hi_m)}, {100 * share:.0f} % of the grid's box")
        if f.collider_grid is not None:
            c = f.collider_grid
            lines.append(f"    static colliders' sdf: {c['nodes']} nodes, {c['bytes'] * mb:.2f} MB, "
                         f"{100 * c['near_surface_fraction']:.0f} % of them within {NEAR_SURFACE_CELLS} cells of a collider")
        lines.append("    largest fields: " + ", ".join(f"{path.split('.', 1)[-1]} {shape} {size * mb:.2f} MB"
                                                     for path, shape, size in f.largest_fields))
        if f.mujoco is not None:
            m = f.mujoco
            lines.append(f"    MuJoCo: {m['bodies']} bodies, {m['geoms']} geoms, model {m['model_bytes'] * mb:.2f} MB, "
                         f"data {m['data_bytes'] * mb:.2f} MB")
    lines.append(f"  total: {report.field_bytes * mb:.2f} MB of Taichi fields (Taichi's field trees: "
                 f"{report.taichi_tree_bytes * mb:.2f} MB); peak RSS {report.peak_rss_mb:.0f} MB")
    return "\n".join(lines)


def _box(lo, hi) -> str:
    return f"[{', '.join(f'{v:.3g}' for v in lo)}] .. [{', '.join(f'{v:.3g}' for v in hi)}] m"


def add_subcommands(subparsers) -> None:
    """``physgaia allocation SCENE [--quality Q] [--json]`` (registered in `physgaia_env.cli.SUBCOMMAND_MODULES`)."""
    parser = subparsers.add_parser(
        "allocation",
        help="what a scene allocates at a preset: solvers, grids, points, memory",
        description="Build SCENE's simulation at a quality preset (no rendering, no step) and print its solver "
        "families, each grid's shape and the box it covers, the particle / vertex / cell counts, the bytes of "
        "its Taichi fields, the MuJoCo model's size and this process's peak resident memory.",
    )
    parser.add_argument("scene", help="scene name (Cow) or env id (PhysGaia/Cow-v0); see `physgaia list`")
    parser.add_argument("--quality", choices=list(PRESETS), default="default", help="preset (default: %(default)s)")
    parser.add_argument("--json", action="store_true", help="print the report as one line of JSON instead")
    parser.set_defaults(func=allocation_command)


def allocation_command(args) -> int:
    """``physgaia allocation``: build, report, exit 0."""
    import json

    from .cli import resolve_scene

    report = allocation(resolve_scene(args.scene), args.quality)
    print(json.dumps(report.as_dict()) if args.json else format_report(report))
    return 0
