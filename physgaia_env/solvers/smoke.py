"""Buoyant smoke on a MAC grid in Taichi (Fedkiw, Stam & Jensen 2001), with clamped MacCormack
advection, fractional solid faces, open far-field boundaries and tracer particles.

State and equations
-------------------
Face velocities u (MAC grid, cell (i, j, k) spans origin + (i, j, k) dx .. + dx), smoke
concentration d and temperature T at cell centres. With up = -g / |g| (`SmokeParams`):

    Du/Dt = -grad p / rho + (k_B (T - T_amb) - alpha d) up + eps dx (N x omega),   div u = 0,
    DT/Dt = -c (T - T_amb),   Dd/Dt = -sigma d,

omega = curl u and N = grad|omega| / |grad|omega|| (vorticity confinement). Only deviations from
the ambient state drive the flow (Boussinesq), so air at T_amb without smoke is at rest whatever g.

One substep of length dt, in this order
---------------------------------------
1. Tracers: rows whose birth time the solver's time t has reached are born at their source's pose
   at t; every born tracer moves by midpoint RK2 through u^n (the divergence-free field the substep
   starts from: the field that advects the smoke), x += dt u(x + dt/2 u(x)), and is pushed out of
   solids along the solid's normal.
2. Advection of u, d, T through u^n: MacCormack (Selle et al. 2008) with RK2 back-traces,
   phi^ = SL(phi, dt), phi = phi^ + (phi - SL(phi^, -dt)) / 2, clamped: where the result leaves the
   range of the 8 values the forward trace interpolated, the semi-Lagrangian phi^ is kept.
   `advection="semi_lagrangian"` keeps phi^ everywhere. Outside the grid an open side holds the far
   field (velocity = the wind, d = 0, T = T_amb); a wall side repeats its edge values.
3. Cooling and dissipation, exactly: T = T_amb + (T - T_amb) e^(-c dt), d = d e^(-sigma dt).
4. Sources (active when start <= t < stop), at the bodies' mid-substep pose: with the source's
   signed distance s, weight w = clamp(1/2 - s / dx, 0, 1); T = max(T, T + w (T_s - T)),
   d += w rate scale dt, and, for a source that blows (a velocity of its own, or a carrying body),
   the faces' velocity blends toward the source velocity plus the carrier's, u += w (u_s - u); a
   still, static source leaves the velocity to the buoyancy (else it would hold its air at rest).
5. Forces on the faces: buoyancy and smoke weight along up (T and d averaged onto the face), then
   vorticity confinement (cell-centred omega from central differences, the force averaged onto faces).
6. Solid faces (found first in the substep, so tracers and advection see them too): node signed distance = min(colliders, moving bodies at their mid-substep pose); a
   face is open by the fraction w_f of its area outside solids (from its 4 corners, Batty et al.
   2007; below `MIN_OPEN_FRACTION` it is closed) and a closed face carries its solid's velocity
   (v + Omega x r). Open domain faces where the wind blows in are set to the wind.
7. Projection: with P = dt p / (rho dx), sum_f w_f (P_c - P_nb) = -div u* over the cells, div u* =
   sum_f s_f (w_f u_f + (1 - w_f) u_solid), P = 0 beyond open domain faces (coef w_f > 0 there),
   coef 0 on walls; solved by the shared MGPCG (`solvers.pressure`) to `pressure_tolerance`
   (relative residual), warm-started from the last substep; u_f -= P_R - P_L on open faces.
   Telemetry `max_divergence_after_projection` is ||div u||_2 after / before the projection over
   the cells with an open face (the same norm as the solver's residual), the frame's worst substep.

Time-step rule (CFL)
--------------------
dt <= cfl dx / max(terms), terms (the largest names `limiting_term`): "motion" |u|max (+ the
caller's extra speed), "wind" |wind|, "rigid_motion" max |v| + |Omega| r_bound of the bodies,
"source" the sources' speed (with their carriers'), "buoyancy" sqrt(5 dx a_max), the speed gained
over one cell from rest under a_max = k_B max|T - T_amb| + alpha d_max + eps dx |omega|max (the
source temperatures included). Past `max_substeps_per_frame` a `SubstepLimitError` names the term.

Determinism
-----------
Every kernel is a gather (no float atomics); maxima use atomic max (exact in any order); sums are
taken per grid row along k in f64 and then over rows serially; the pressure solver sums the same
way. A run gives the same bits for any Taichi CPU thread count.

Limits (and what Houdini Pyro does that this does not)
------------------------------------------------------
- Uniform grid, fixed domain: Pyro resizes its sparse domain to follow the smoke; here smoke that
  leaves an open side is gone (the far field has none) and the domain must be sized for the plume.
- No combustion (fuel, flame, heat release, divergence from expansion), no viscosity, no
  turbulence / disturbance / shredding fields beyond vorticity confinement, no collision
  feedback on the bodies (the bodies move kinematically; the smoke does not push them).
- Boussinesq buoyancy: at 3000 K the density ratio is far from 1, so k_B is a fitted rise rate,
  not k_B = g / T_amb.
- Clamped MacCormack is second order in smooth regions but falls back to first-order
  semi-Lagrangian where it clamps (sharp fronts), so thin wisps still diffuse over ~1 cell/step.
- Thin walls leak below about 2 cells; tracers are pushed out of solids but may cross a wall
  thinner than their step.
- Wind outside is uniform per frame (gusts change it frame by frame, not within the domain).
"""

# No `from __future__ import annotations`: Taichi reads kernel annotations at runtime.
import math
from dataclasses import dataclass

import numpy as np
import taichi as ti

from .flip import FAR, MIN_OPEN_FRACTION, _square_fraction
from .common import DivergenceError, SubstepLimitError
from .pressure import PressureSolver

#: Ceiling on the pressure solver's iterations per substep.
MAX_PRESSURE_ITERATIONS = 1000
#: Tracers are kept at least this many cells outside solids.
SOLID_MARGIN_CELLS = 0.05
#: A tracer is born when the solver's time t is within this fraction of max(t, 1 s) of its birth
#: time: the birth times are float32 (rounded by up to 2^-24 of their value), the clock float64.
BIRTH_SLACK = 2.0**-22
ADVECTION_SCHEMES = ("maccormack", "semi_lagrangian")
#: Smoke concentration below this is set to 0 after advection (far below anything visible or scored).
SMOKE_FLOOR = 1e-30


@dataclass
class LocalSdf:
    """A shape's signed distance sampled on nodes in its own frame (negative inside)."""

    origin_m: np.ndarray  # (3,) position of node (0, 0, 0) in that frame
    dx_m: float
    values: np.ndarray  # (a, b, c) float32

    def bound_radius_m(self) -> float:
        """Largest distance of the sampled box's corners from the frame's origin."""
        lo = np.asarray(self.origin_m, np.float64)
        hi = lo + (np.asarray(self.values.shape) - 1) * self.dx_m
        corners = np.array([[(hi if c >> d & 1 else lo)[d] for d in range(3)] for c in range(8)])
        return float(np.linalg.norm(corners, axis=1).max())


def local_sdf(shape, dx_m: float, margin_m: float) -> LocalSdf:
    """Sample a geometry `Shape`'s signed distance on a node grid of spacing `dx_m` covering its
    bounds plus `margin_m` on every side (in the shape's own coordinates)."""
    from ..geometry.sampling import grid_sdf

    if not (math.isfinite(dx_m) and dx_m > 0 and math.isfinite(margin_m) and margin_m >= 0):
        raise ValueError(f"local_sdf: dx_m = {dx_m!r} must be > 0 and margin_m = {margin_m!r} >= 0")
    lo, hi = (np.asarray(b, np.float64) for b in shape.bounds())
    lo = lo - margin_m
    hi = hi + margin_m
    counts = np.maximum(np.ceil((hi - lo) / dx_m).astype(np.int64) + 1, 2)
    values, _ = grid_sdf(shape, lo, dx_m, counts)
    return LocalSdf(origin_m=lo, dx_m=float(dx_m), values=values.astype(np.float32))


@dataclass
class SmokeModel:
    """What a run never changes: the grid, its boundaries, the sources, the moving bodies' shapes and the tracer rows."""

    origin_m: np.ndarray
    dx_m: float
    shape: tuple  # cells (nx, ny, nz)
    static_sdf_nodes: np.ndarray  # (nx+1, ny+1, nz+1) float32 colliders' signed distance (FAR without colliders)
    open_faces: tuple  # 6 bools: x-lo, x-hi, y-lo, y-hi, z-lo, z-hi; True = far field, False = wall
    gravity_m_s2: np.ndarray
    source_sdf: list  # (S,) LocalSdf in each source's frame (world for static sources)
    source_body: np.ndarray  # (S,) int: carrying body, -1 = static
    source_temperature_k: np.ndarray  # (S,)
    source_density_rate_per_s: np.ndarray  # (S,)
    source_velocity_m_s: np.ndarray  # (S, 3)
    source_window_s: np.ndarray  # (S, 2)
    body_sdf: list  # (B,) LocalSdf in each body's frame (origin at its rest COM, world axes at rest)
    tracer_birth_local_m: np.ndarray  # (N, 3) float32, in the tracer's source's frame
    tracer_source: np.ndarray  # (N,) int32
    tracer_birth_time_s: np.ndarray  # (N,) float32, non-decreasing per source


@dataclass
class SmokeParams:
    """The material's constants (`materials.SmokeMaterial`): may change at reset without recompiling."""

    ambient_temperature_k: float = 293.15
    buoyancy_m_s2_k: float = 2e-3
    smoke_weight_m_s2: float = 0.5
    cooling_per_s: float = 1.0
    dissipation_per_s: float = 0.05
    vorticity_confinement: float = 2.0

    @classmethod
    def from_material(cls, material) -> "SmokeParams":
        return cls(**{name: float(getattr(material, name)) for name in cls.__dataclass_fields__})


@dataclass(frozen=True)
class SmokeFrameStats:
    substeps: int
    dt_s: float
    limiting_term: str
    max_cfl: float  # |u|max dt / dx at the end of the frame
    pressure_iterations: int  # the frame's largest
    pressure_residual: float  # the frame's largest relative residual reached
    pressure_pockets: int  # closed pockets pinned after a failed solve, summed over the frame's substeps
    max_divergence_after_projection: float  # ||div u||_2 after / before projection, the worst substep
    smoke_mass: float  # sum of d dx^3 (concentration x m^3)
    max_temperature_k: float
    max_speed_m_s: float
    tracers_alive: int


def _slerp(q0: np.ndarray, q1: np.ndarray, s: float) -> np.ndarray:
    """Row-wise spherical interpolation of unit quaternions (w x y z) by fraction s."""
    q0 = q0 / np.linalg.norm(q0, axis=1, keepdims=True)
    q1 = q1 / np.linalg.norm(q1, axis=1, keepdims=True)
    dot = np.sum(q0 * q1, axis=1, keepdims=True)
    q1 = np.where(dot < 0.0, -q1, q1)
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    sin = np.sin(theta)
    near = sin < 1e-6
    a = np.where(near, 1.0 - s, np.sin((1.0 - s) * theta) / np.where(near, 1.0, sin))
    b = np.where(near, s, np.sin(s * theta) / np.where(near, 1.0, sin))
    q = a * q0 + b * q1
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _interior(field) -> np.ndarray:
    """A padded field's values without its ghost layer."""
    return field.to_numpy()[1:-1, 1:-1, 1:-1]


def _set_interior(field, values, name: str) -> None:
    values = np.asarray(values, np.float32)
    expected = tuple(n - 2 for n in field.shape)
    if values.shape != expected:
        raise ValueError(f"set_state: {name!r} has shape {values.shape}, expected {expected}")
    field.from_numpy(np.pad(values, 1, mode="edge"))  # ghosts are refilled before they are read


@ti.data_oriented
class SmokeSolver:
    """A `SmokeModel`'s state and its stepping (module docstring); moving bodies' poses and
    velocities come from the caller each frame."""

    def __init__(self, model: SmokeModel, *, cfl: float, pressure_tolerance: float, max_substeps_per_frame: int,
                 advection: str = "maccormack"):
        if not (math.isfinite(cfl) and 0.0 < cfl <= 4.0):
            raise ValueError(f"cfl must be in (0, 4] (cells a flow crosses per substep), got {cfl!r}")
        if not (math.isfinite(pressure_tolerance) and 0.0 < pressure_tolerance < 1.0):
            raise ValueError(f"pressure_tolerance must be a relative residual in (0, 1), e.g. 1e-4, got {pressure_tolerance!r}")
        if int(max_substeps_per_frame) < 1:
            raise ValueError(f"max_substeps_per_frame must be at least 1, got {max_substeps_per_frame!r}")
        if advection not in ADVECTION_SCHEMES:
            raise ValueError(f"advection={advection!r}: choose one of {ADVECTION_SCHEMES}")
        self.model = model
        self.cfl = float(cfl)
        self.pressure_tolerance = float(pressure_tolerance)
        self.max_substeps_per_frame = int(max_substeps_per_frame)
        self.maccormack = advection == "maccormack"
        self.shape = tuple(int(n) for n in model.shape)
        self.dx = float(model.dx_m)
        self._check_model()
        self.open_sides = tuple(bool(f) for f in model.open_faces)
        g = np.asarray(model.gravity_m_s2, np.float64)
        self.up = -g / np.linalg.norm(g) if np.linalg.norm(g) > 0 else np.array([0.0, 1.0, 0.0])
        self.n_sources = len(model.source_sdf)
        self.n_bodies = len(model.body_sdf)
        self.n_tracers = len(model.tracer_source)
        self._build_fields()
        self._upload_static()
        self.limiting_term = "motion"
        self.wind = np.zeros(3)
        self.source_scale = 1.0
        self.reset(SmokeParams(), np.zeros((self.n_bodies, 7)) + np.array([0, 0, 0, 1.0, 0, 0, 0]))

    def _check_model(self) -> None:
        m = self.model
        nx, ny, nz = self.shape
        if len(self.shape) != 3 or min(self.shape) < 2:
            raise ValueError(f"SmokeModel.shape {m.shape!r} must be three cell counts >= 2")
        if not (math.isfinite(self.dx) and self.dx > 0):
            raise ValueError(f"SmokeModel.dx_m = {m.dx_m!r} must be a positive length in metres")
        if np.asarray(m.static_sdf_nodes).shape != (nx + 1, ny + 1, nz + 1):
            raise ValueError(f"SmokeModel.static_sdf_nodes has shape {np.asarray(m.static_sdf_nodes).shape}, "
                             f"expected the grid's nodes {(nx + 1, ny + 1, nz + 1)}")
        if len(m.open_faces) != 6:
            raise ValueError("SmokeModel.open_faces needs 6 flags (x-lo, x-hi, y-lo, y-hi, z-lo, z-hi)")
        s = len(m.source_sdf)
        for name in ("source_body", "source_temperature_k", "source_density_rate_per_s"):
            if np.asarray(getattr(m, name)).shape != (s,):
                raise ValueError(f"SmokeModel.{name} must have one entry per source ({s})")
        if np.asarray(m.source_velocity_m_s).reshape(-1, 3).shape[0] != s or np.asarray(m.source_window_s).reshape(-1, 2).shape[0] != s:
            raise ValueError(f"SmokeModel.source_velocity_m_s (S, 3) and source_window_s (S, 2) need S = {s} rows")
        if np.any(np.asarray(m.source_body) >= len(m.body_sdf)):
            raise ValueError(f"SmokeModel.source_body names a body index >= the {len(m.body_sdf)} bodies in body_sdf")
        n = len(m.tracer_source)
        if np.asarray(m.tracer_birth_local_m).reshape(-1, 3).shape[0] != n or len(m.tracer_birth_time_s) != n:
            raise ValueError("SmokeModel tracer_birth_local_m (N, 3), tracer_source (N,) and tracer_birth_time_s (N,) must agree")
        if n and (np.asarray(m.tracer_source).min() < 0 or np.asarray(m.tracer_source).max() >= s):
            raise ValueError(f"SmokeModel.tracer_source must index the {s} sources")
        for src in range(s):
            times = np.asarray(m.tracer_birth_time_s)[np.asarray(m.tracer_source) == src]
            if np.any(np.diff(times) < 0):
                raise ValueError(f"SmokeModel.tracer_birth_time_s of source {src} must be non-decreasing (rows born in order)")

    # ------------------------------------------------------------------ fields
    def _build_fields(self) -> None:
        nx, ny, nz = self.shape
        f32 = ti.f32
        faces = ((nx + 1, ny, nz), (nx, ny + 1, nz), (nx, ny, nz + 1))

        def padded(extent):  # one ghost layer on every side (`_fill_ghosts`)
            return ti.field(f32, shape=tuple(n + 2 for n in extent), offset=(-1, -1, -1))

        self.vel = [padded(s) for s in faces]
        self.vel_hat = [padded(s) for s in faces]
        self.vel_lo = [ti.field(f32, shape=s) for s in faces]  # clamp range, then the MacCormack result
        self.vel_hi = [ti.field(f32, shape=s) for s in faces]
        self.open = [ti.field(f32, shape=s) for s in faces]
        self.solid_vel = [ti.field(f32, shape=s) for s in faces]
        cells = self.shape
        self.d, self.T = padded(cells), padded(cells)
        self.d_hat, self.T_hat = padded(cells), padded(cells)
        self.d_lo, self.d_hi = ti.field(f32, shape=cells), ti.field(f32, shape=cells)
        self.T_lo, self.T_hi = ti.field(f32, shape=cells), ti.field(f32, shape=cells)
        self.omega = [ti.field(f32, shape=cells) for _ in range(3)]  # vorticity, then the confinement force
        self.omega_mag = ti.field(f32, shape=cells)
        self.static_sdf = ti.field(f32, shape=(nx + 1, ny + 1, nz + 1))
        self.node_sdf = ti.field(f32, shape=(nx + 1, ny + 1, nz + 1))
        self.node_owner = ti.field(ti.i8, shape=(nx + 1, ny + 1, nz + 1))
        self.wind_f = ti.Vector.field(3, f32, shape=())
        self.origin = ti.Vector.field(3, f32, shape=())
        self._t_amb = ti.field(f32, shape=())
        self.maxima = ti.field(f32, shape=(8,))  # |u|, |v|, |w| faces, |T - Tamb|, d, |omega|, |div|
        self.bad = ti.field(ti.i32, shape=(4,))
        self._rows = ti.Vector.field(2, ti.f64, shape=(nx, ny))
        self._slabs = ti.Vector.field(2, ti.f64, shape=(nx,))
        self._total = ti.Vector.field(2, ti.f64, shape=())
        # sources and bodies share one flat sdf store: entries 0..B-1 bodies, B..B+S-1 sources
        grids = list(self.model.body_sdf) + list(self.model.source_sdf)
        k = max(len(grids), 1)
        sizes = [int(np.prod(g.values.shape)) for g in grids]
        self._sdf_offset = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int32) if grids else np.zeros(1, np.int32)
        self.sdf_store = ti.field(f32, shape=max(int(sum(sizes)), 1))
        self.sdf_meta = ti.Vector.field(4, f32, shape=k)  # origin xyz, dx
        self.sdf_dims = ti.Vector.field(4, ti.i32, shape=k)  # a b c, offset
        b = max(self.n_bodies, 1)
        self.body_pos = ti.Vector.field(3, f32, shape=b)  # mid-substep pose
        self.body_rot = ti.Matrix.field(3, 3, f32, shape=b)
        self.body_pos0 = ti.Vector.field(3, f32, shape=b)  # substep-start pose (tracer births)
        self.body_rot0 = ti.Matrix.field(3, 3, f32, shape=b)
        self.body_lin = ti.Vector.field(3, f32, shape=b)
        self.body_ang = ti.Vector.field(3, f32, shape=b)
        self.body_radius = ti.field(f32, shape=b)
        s = max(self.n_sources, 1)
        self.src_body = ti.field(ti.i32, shape=s)
        self.src_vel = ti.Vector.field(3, f32, shape=s)
        n = max(self.n_tracers, 1)
        self.tx = ti.Vector.field(3, f32, shape=n)
        self.tv = ti.Vector.field(3, f32, shape=n)
        self.t_alive = ti.field(ti.i32, shape=n)
        self.t_local = ti.Vector.field(3, f32, shape=n)
        self.t_source = ti.field(ti.i32, shape=n)
        self.t_birth = ti.field(ti.f64, shape=n)
        self.pressure = PressureSolver(self.shape)
        self._ghost_fields = (self.vel + [self.d, self.T], self.vel_hat + [self.d_hat, self.T_hat])
        self._ghost_extents = faces + (cells, cells)

    def _upload_static(self) -> None:
        """The model's static arrays, in one kernel launch: a `from_numpy` per field is a kernel
        instance per field, each turned into IR and loaded from the cache again in every process."""
        m = self.model
        self.origin[None] = ti.Vector(np.asarray(m.origin_m, np.float32).tolist())
        grids = list(m.body_sdf) + list(m.source_sdf)
        k, b, s, n = self.sdf_meta.shape[0], self.body_radius.shape[0], self.src_body.shape[0], self.t_birth.shape[0]
        store = np.zeros(self.sdf_store.shape[0], np.float32)
        meta = np.zeros((k, 4), np.float32)
        dims = np.zeros((k, 4), np.int32)
        if grids:
            store[:] = np.concatenate([np.asarray(g.values, np.float32).ravel() for g in grids])
            for i, g in enumerate(grids):
                meta[i, :3] = g.origin_m
                meta[i, 3] = g.dx_m
                dims[i, :3] = g.values.shape
                dims[i, 3] = self._sdf_offset[i]
        self._body_radius = np.array([g.bound_radius_m() for g in m.body_sdf])
        radius = np.zeros(b, np.float32)
        radius[: self.n_bodies] = self._body_radius
        src_body = np.zeros(s, np.int32)
        src_body[: self.n_sources] = np.asarray(m.source_body, np.int32)
        local, source, birth = np.zeros((n, 3), np.float32), np.zeros(n, np.int32), np.zeros(n, np.float64)
        if self.n_tracers:
            local[:] = np.asarray(m.tracer_birth_local_m, np.float32).reshape(-1, 3)
            source[:] = np.asarray(m.tracer_source, np.int32)
            birth[:] = np.asarray(m.tracer_birth_time_s, np.float64)
        self._upload_static_arrays(np.asarray(m.static_sdf_nodes, np.float32), store, meta, dims, radius, src_body,
                                   local, source, birth)

    @ti.kernel
    def _upload_static_arrays(self, static_sdf: ti.types.ndarray(dtype=ti.f32, ndim=3),
                              store: ti.types.ndarray(dtype=ti.f32, ndim=1), meta: ti.types.ndarray(dtype=ti.f32, ndim=2),
                              dims: ti.types.ndarray(dtype=ti.i32, ndim=2), radius: ti.types.ndarray(dtype=ti.f32, ndim=1),
                              src_body: ti.types.ndarray(dtype=ti.i32, ndim=1), local: ti.types.ndarray(dtype=ti.f32, ndim=2),
                              source: ti.types.ndarray(dtype=ti.i32, ndim=1), birth: ti.types.ndarray(dtype=ti.f64, ndim=1)):
        for I in ti.grouped(self.static_sdf):
            self.static_sdf[I] = static_sdf[I]
        for i in self.sdf_store:
            self.sdf_store[i] = store[i]
        for e in self.sdf_meta:
            for c in ti.static(range(4)):
                self.sdf_meta[e][c] = meta[e, c]
                self.sdf_dims[e][c] = dims[e, c]
        for b in self.body_radius:
            self.body_radius[b] = radius[b]
        for e in self.src_body:
            self.src_body[e] = src_body[e]
        for t in self.t_local:
            for c in ti.static(range(3)):
                self.t_local[t][c] = local[t, c]
            self.t_source[t] = source[t]
            self.t_birth[t] = birth[t]
        for I in ti.grouped(self.pressure.mask):
            self.pressure.mask[I] = ti.cast(1, ti.i8)  # every cell may hold air; a cell with all faces closed has an empty row

    @ti.kernel
    def _clear_state(self, ambient_k: ti.f32):
        """Air at rest at `ambient_k`, no smoke, no tracer alive, pressure 0 (one launch; see `_upload_static`)."""
        for f in ti.static(self.vel):
            for I in ti.grouped(f):
                f[I] = 0.0
        for I in ti.grouped(self.d):
            self.d[I] = 0.0
            self.T[I] = ambient_k
        for t in self.tx:
            self.tx[t] = ti.Vector([0.0, 0.0, 0.0])
            self.tv[t] = ti.Vector([0.0, 0.0, 0.0])
            self.t_alive[t] = 0
        for I in ti.grouped(self.pressure.p):
            self.pressure.p[I] = 0.0

    @ti.kernel
    def _read_tracers(self, x: ti.types.ndarray(dtype=ti.f32, ndim=2), v: ti.types.ndarray(dtype=ti.f32, ndim=2),
                      alive: ti.types.ndarray(dtype=ti.i32, ndim=1)):
        for t in range(self.n_tracers):
            for c in ti.static(range(3)):
                x[t, c] = self.tx[t][c]
                v[t, c] = self.tv[t][c]
            alive[t] = self.t_alive[t]

    # ------------------------------------------------------------------ host API
    def reset(self, params: SmokeParams, body_poses: np.ndarray) -> None:
        """t = 0: air at rest at the ambient temperature, no smoke; bodies at `body_poses` (B, 7). The
        tracers due at t = 0 are born (so the first frame has points to track); every other row holds
        its birth point at its source's pose now until it is born."""
        self._set_params(params)
        self._poses = self._check_poses(body_poses, "body_poses")
        self._velocities = np.zeros((self.n_bodies, 6))
        self._clear_state(self.params.ambient_temperature_k)
        self.time_s = 0.0
        self.omega_max = 0.0
        self._upload_bodies(self._poses, self._poses, self._velocities)
        self._solids(self.n_bodies)
        if self.n_tracers:
            self._place_tracers(BIRTH_SLACK)

    def set_tracer_births(self, local_m: np.ndarray) -> None:
        """Replace the tracers' birth points (N, 3) in their sources' frames (another episode's
        sampling: same rows, sources and birth times); takes effect at the next `reset`."""
        local_m = np.asarray(local_m, np.float32)
        if local_m.shape != (self.n_tracers, 3) or not np.isfinite(local_m).all():
            raise ValueError(f"tracer birth points must be finite with shape ({self.n_tracers}, 3), got {local_m.shape}")
        self.model.tracer_birth_local_m = local_m
        if self.n_tracers:
            self.t_local.from_numpy(local_m)

    def _set_params(self, params: SmokeParams) -> None:
        values = {name: float(getattr(params, name)) for name in SmokeParams.__dataclass_fields__}
        for name, value in values.items():
            if not math.isfinite(value) or value < 0 or (name == "ambient_temperature_k" and value <= 0):
                raise ValueError(f"SmokeParams.{name} = {value!r} must be finite and >= 0 (ambient temperature > 0)")
        self.params = SmokeParams(**values)
        self._t_amb[None] = self.params.ambient_temperature_k

    def set_forcing(self, wind_m_s, source_scale: float) -> None:
        """This frame's far-field wind (3,) m/s and the factor on every source's density rate."""
        wind = np.asarray(wind_m_s, np.float64).reshape(3)
        if not np.all(np.isfinite(wind)) or not math.isfinite(source_scale) or source_scale < 0:
            raise ValueError(f"set_forcing: wind {wind} must be finite and source_scale {source_scale!r} finite and >= 0")
        self.wind = wind
        self.source_scale = float(source_scale)
        self.wind_f[None] = ti.Vector(wind.astype(np.float32).tolist())

    @property
    def body_poses(self) -> np.ndarray:
        """(B, 7) the bodies' poses at the end of the last frame (or at reset)."""
        return self._poses.copy()

    @property
    def n_cells(self) -> int:
        return int(np.prod(self.shape))

    def density(self) -> np.ndarray:
        """(nx, ny, nz) smoke concentration."""
        return _interior(self.d)

    def temperature(self) -> np.ndarray:
        """(nx, ny, nz) temperature, K."""
        return _interior(self.T)

    def tracers(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(T, 3) positions, (T, 3) velocities and (T,) alive flags of the tracers, in one launch."""
        x = np.empty((self.n_tracers, 3), np.float32)
        v = np.empty((self.n_tracers, 3), np.float32)
        alive = np.empty(self.n_tracers, np.int32)
        if self.n_tracers:
            self._read_tracers(x, v, alive)
        return x, v, alive.astype(bool)

    def tracer_positions(self) -> np.ndarray:
        return self.tracers()[0]

    def tracer_velocities(self) -> np.ndarray:
        return self.tracers()[1]

    def tracer_alive(self) -> np.ndarray:
        return self.tracers()[2]

    def velocity_at(self, points) -> np.ndarray:
        """(M, 3) velocity interpolated from the faces at world points (M, 3) (the wind outside open sides)."""
        pts = np.ascontiguousarray(np.asarray(points, np.float32).reshape(-1, 3))
        out = np.zeros_like(pts)
        if len(pts):
            self._fill_ghosts(0)
            self._velocity_at_kernel(pts, out)
        return out

    def get_state(self) -> dict:
        return {
            "u": _interior(self.vel[0]), "v": _interior(self.vel[1]), "w": _interior(self.vel[2]),
            "density": _interior(self.d), "temperature": _interior(self.T),
            "tracer_x": self.tx.to_numpy(), "tracer_v": self.tv.to_numpy(), "tracer_alive": self.t_alive.to_numpy(),
            "pressure": self.pressure.p.to_numpy(),  # the next solve's warm start
            "clock": np.array([self.time_s, self.omega_max]),
            "bodies": np.concatenate([self._poses.ravel(), self._velocities.ravel()]),
        }

    def set_state(self, state: dict) -> None:
        for f, key in zip(self.vel + [self.d, self.T], ("u", "v", "w", "density", "temperature")):
            _set_interior(f, state[key], key)
        self.tx.from_numpy(np.asarray(state["tracer_x"], np.float32))
        self.tv.from_numpy(np.asarray(state["tracer_v"], np.float32))
        self.t_alive.from_numpy(np.asarray(state["tracer_alive"], np.int32))
        self.pressure.p.from_numpy(np.asarray(state["pressure"], np.float32))
        self.time_s, self.omega_max = (float(c) for c in state["clock"])
        bodies = np.asarray(state["bodies"], np.float64)
        self._poses = bodies[: 7 * self.n_bodies].reshape(self.n_bodies, 7)
        self._velocities = bodies[7 * self.n_bodies:].reshape(self.n_bodies, 6)
        self._upload_bodies(self._poses, self._poses, self._velocities)
        self._solids(self.n_bodies)

    # ------------------------------------------------------------------ time step
    def _check_poses(self, poses, name) -> np.ndarray:
        poses = np.asarray(poses, np.float64).reshape(-1, 7) if poses is not None else self._poses
        if poses.shape != (self.n_bodies, 7) or not np.all(np.isfinite(poses)):
            raise ValueError(f"{name} must be ({self.n_bodies}, 7) finite rows (COM xyz, quaternion wxyz), got {poses.shape}")
        return poses

    def _check_velocities(self, velocities) -> np.ndarray:
        if velocities is None:
            return np.zeros((self.n_bodies, 6))
        velocities = np.asarray(velocities, np.float64).reshape(-1, 6)
        if velocities.shape != (self.n_bodies, 6) or not np.all(np.isfinite(velocities)):
            raise ValueError(f"body_velocities must be ({self.n_bodies}, 6) finite rows (v, omega world), got {velocities.shape}")
        return velocities

    def _speed_terms(self, extra_speed: float, body_velocities) -> dict:
        self._check_finite("at the start of a frame")
        self._reduce_maxima()
        mx = self.maxima.to_numpy().astype(np.float64)
        if not np.all(np.isfinite(mx)):
            self._raise_nonfinite("at the start of a frame")
        p = self.params
        terms = {"motion": float(np.linalg.norm(mx[:3])) + float(extra_speed), "wind": float(np.linalg.norm(self.wind))}
        if self.n_bodies:
            v = self._check_velocities(body_velocities)
            terms["rigid_motion"] = float((np.linalg.norm(v[:, :3], axis=1) + np.linalg.norm(v[:, 3:], axis=1) * self._body_radius).max())
        if self.n_sources:
            speed = np.linalg.norm(np.asarray(self.model.source_velocity_m_s, np.float64).reshape(-1, 3), axis=1)
            terms["source"] = float(speed.max()) + terms.get("rigid_motion", 0.0)
        hottest = max(mx[3], float(np.abs(np.asarray(self.model.source_temperature_k) - p.ambient_temperature_k).max(initial=0.0)))
        accel = p.buoyancy_m_s2_k * hottest + p.smoke_weight_m_s2 * mx[4] + p.vorticity_confinement * self.dx * self.omega_max
        terms["buoyancy"] = math.sqrt(5.0 * self.dx * accel)
        return terms

    def substeps_for_frame(self, frame_dt: float, extra_speed: float = 0.0, body_velocities=None) -> int:
        """Substeps of this frame by the CFL rule (module docstring); SubstepLimitError past the cap,
        DivergenceError if the state is not finite."""
        terms = self._speed_terms(extra_speed, body_velocities)
        term = max(terms, key=terms.get)
        speed = terms[term]
        dt_max = self.cfl * self.dx / max(speed, 1e-9)
        substeps = max(1, math.ceil(frame_dt / dt_max - 1e-9))
        self.limiting_term = term if speed > 1e-9 else "motion"
        if substeps > self.max_substeps_per_frame:
            raise SubstepLimitError(
                f"the smoke needs {substeps} substeps this frame ({term} speed {speed:.3g} m/s at dx {self.dx:.3g} m, "
                f"cfl {self.cfl:g}), more than max_substeps_per_frame={self.max_substeps_per_frame}: raise the cap or "
                f"the cfl, or lower the {term} (e.g. the wind, the source temperature or the buoyancy)", term)
        return substeps

    def advance(self, frame_dt: float, substeps: int, body_poses_start=None, body_poses_end=None,
                body_velocities=None) -> SmokeFrameStats:
        """One frame of `substeps` equal substeps; bodies move linearly (slerp for rotation) from
        `body_poses_start` to `body_poses_end` (B, 7) with `body_velocities` (B, 6: v, omega world)."""
        if not (math.isfinite(frame_dt) and frame_dt > 0) or int(substeps) < 1:
            raise ValueError(f"advance: frame_dt {frame_dt!r} must be > 0 and substeps {substeps!r} >= 1")
        substeps = int(substeps)
        start = self._check_poses(body_poses_start, "body_poses_start")
        end = self._check_poses(body_poses_end if body_poses_end is not None else start, "body_poses_end")
        velocities = self._check_velocities(body_velocities)
        self._check_finite("at the start of a frame")
        dt = frame_dt / substeps
        p = self.params
        m = self.model
        worst_iter, worst_res, worst_div, worst_cfl = 0, 0.0, 0.0, 0.0
        pockets = 0
        decay_T = math.exp(-p.cooling_per_s * dt)
        decay_d = math.exp(-p.dissipation_per_s * dt)
        for n in range(substeps):
            t = self.time_s
            if self.n_bodies:
                self._upload_bodies(self._pose_at(start, end, (n + 0.5) / substeps), self._pose_at(start, end, n / substeps),
                                    velocities)
                self._solids(self.n_bodies)
            self._fill_ghosts(0)
            if self.n_tracers:
                self._tracers(dt, t + BIRTH_SLACK * max(t, 1.0))
            self._advect(dt, decay_d, decay_T)
            for s in range(self.n_sources):
                t0, t1 = m.source_window_s[s]
                if t0 <= t < t1:
                    self._apply_source(s, dt)
            if p.vorticity_confinement > 0:
                self._vorticity()
                self._confinement(p.vorticity_confinement * self.dx)
                self.omega_max = float(self.maxima[5])
            else:
                self.omega_max = 0.0
            self._forces(dt, p.buoyancy_m_s2_k, p.smoke_weight_m_s2, p.ambient_temperature_k,
                         1 if p.vorticity_confinement > 0 else 0)
            self._boundary_faces()
            before = self._pressure_system()
            stats = self.pressure.solve(tolerance=self.pressure_tolerance, max_iterations=MAX_PRESSURE_ITERATIONS)
            if not stats.converged:
                raise DivergenceError(
                    f"the smoke's pressure solve did not reach relative residual {self.pressure_tolerance:g} in "
                    f"{MAX_PRESSURE_ITERATIONS} iterations (reached {stats.relative_residual:.3g}{', ' + stats.breakdown if stats.breakdown else ''}) "
                    f"at t = {t:.4g} s: lower the cfl or the forcing (source temperature, wind), or loosen pressure_tolerance")
            self._project()
            after = self._divergence_norm()
            worst_iter = max(worst_iter, stats.iterations)
            worst_res = max(worst_res, stats.relative_residual)
            pockets += stats.pockets
            worst_div = max(worst_div, math.sqrt(after / before) if before > 0 else 0.0)
            self.time_s = t + dt
        self._poses, self._velocities = end, velocities
        self._check_finite(f"after the frame ending at t = {self.time_s:.4g} s")
        self._reduce_maxima()
        mx = self.maxima.to_numpy().astype(np.float64)
        speed = float(np.linalg.norm(mx[:3]))
        worst_cfl = speed * dt / self.dx
        d = self.density().astype(np.float64)
        return SmokeFrameStats(
            substeps=substeps, dt_s=dt, limiting_term=self.limiting_term, max_cfl=worst_cfl,
            pressure_iterations=worst_iter, pressure_residual=worst_res, pressure_pockets=pockets,
            max_divergence_after_projection=worst_div,
            smoke_mass=float(d.sum() * self.dx**3), max_temperature_k=float(self.temperature().max()),
            max_speed_m_s=speed, tracers_alive=int(self.tracer_alive().sum()),
        )

    def _advect(self, dt: float, decay_d: float, decay_T: float) -> None:
        """Steps 2-3 of the module docstring: u, d, T through u^n (ghosts filled), then cooling and dissipation."""
        for a in range(3):
            self._advect_faces_forward(a, dt)
        self._advect_cells_forward(dt)
        if self.maccormack:
            self._fill_ghosts(1)
        self._advect_cells_finish(dt, decay_d, decay_T, self.params.ambient_temperature_k)
        for a in range(3):
            self._advect_faces_finish(a, dt)
        self._store_faces()

    @staticmethod
    def _pose_at(start: np.ndarray, end: np.ndarray, s: float) -> np.ndarray:
        if not len(start):
            return start
        out = np.empty_like(start)
        out[:, :3] = (1.0 - s) * start[:, :3] + s * end[:, :3]
        out[:, 3:] = _slerp(start[:, 3:], end[:, 3:], s)
        return out

    def _upload_bodies(self, mid: np.ndarray, begin: np.ndarray, velocities: np.ndarray) -> None:
        if not self.n_bodies:
            return
        from ..geometry.rotation import quaternion_matrices

        self._mid_pos = mid[:, :3].astype(np.float32).astype(np.float64)
        self._mid_rot = quaternion_matrices(mid[:, 3:]).astype(np.float32).astype(np.float64)
        rows = np.concatenate([self._mid_pos, self._mid_rot.reshape(-1, 9), begin[:, :3],
                               quaternion_matrices(begin[:, 3:]).reshape(-1, 9), velocities[:, :6]], axis=1)
        self._upload_body_rows(rows.astype(np.float32))

    @ti.kernel
    def _upload_body_rows(self, rows: ti.types.ndarray(dtype=ti.f32, ndim=2)):
        """Each body's row: mid-substep position (3) and rotation (9, row-major), substep-start
        position and rotation, linear and angular velocity (3 + 3); one launch for all six fields."""
        for b in range(rows.shape[0]):
            for i in ti.static(range(3)):
                self.body_pos[b][i] = rows[b, i]
                self.body_pos0[b][i] = rows[b, 12 + i]
                self.body_lin[b][i] = rows[b, 24 + i]
                self.body_ang[b][i] = rows[b, 27 + i]
                for j in ti.static(range(3)):
                    self.body_rot[b][i, j] = rows[b, 3 + 3 * i + j]
                    self.body_rot0[b][i, j] = rows[b, 15 + 3 * i + j]

    def _apply_source(self, s: int, dt: float) -> None:
        """Stamp source s over the cells its posed sdf box covers."""
        m = self.model
        grid = m.source_sdf[s]
        lo = np.asarray(grid.origin_m, np.float64)
        hi = lo + (np.asarray(grid.values.shape) - 1) * grid.dx_m
        corners = np.array([[(hi if c >> d & 1 else lo)[d] for d in range(3)] for c in range(8)])
        b = int(m.source_body[s])
        if b >= 0:
            corners = corners @ self._mid_rot[b].T + self._mid_pos[b]
        org = np.asarray(m.origin_m, np.float64)
        cell_lo = np.maximum(np.floor((corners.min(axis=0) - org) / self.dx).astype(int) - 1, 0)
        cell_hi = np.minimum(np.ceil((corners.max(axis=0) - org) / self.dx).astype(int) + 1, np.array(self.shape))
        if np.any(cell_hi <= cell_lo):
            return
        target = np.asarray(m.source_velocity_m_s, np.float64).reshape(-1, 3)[s]
        rate = float(m.source_density_rate_per_s[s]) * self.source_scale
        blow = int(b >= 0 or bool(np.any(target != 0.0)))  # a still, static source leaves the air's velocity alone
        self._source_kernel(s, b, ti.Vector(cell_lo.tolist()), ti.Vector(cell_hi.tolist()), dt, rate,
                            float(m.source_temperature_k[s]), ti.Vector(target.astype(np.float32).tolist()), blow)

    def _pressure_system(self) -> float:
        self._pressure_kernel()
        return self._finish_rows()[0]

    def _divergence_norm(self) -> float:
        self._divergence_kernel()
        return self._finish_rows()[0]

    def _finish_rows(self) -> np.ndarray:
        self._sum_rows()
        return self._total[None].to_numpy().astype(np.float64)

    def _check_finite(self, when: str) -> None:
        self._count_nonfinite()
        if self.bad.to_numpy().any():
            self._raise_nonfinite(when)

    def _raise_nonfinite(self, when: str) -> None:
        self._count_nonfinite()
        bad = self.bad.to_numpy()
        raise DivergenceError(
            f"the smoke state became non-finite {when}: {bad[0]} velocity faces, {bad[1]} density and {bad[2]} "
            f"temperature cells, {bad[3]} tracers are NaN or infinite. Cause: a step too long for the flow or an "
            "extreme input (source temperature, buoyancy, wind, confinement); fix: lower the cfl (more substeps) "
            "or the forcing, and check the inputs are finite")

    # ------------------------------------------------------------------ interpolation
    @ti.func
    def _interp(self, f: ti.template(), stag: ti.template(), g):
        """(value, min, max) of padded field f trilinearly at grid position g (cells from the origin);
        stag = the axis of a face field, -1 for cell centres. Positions beyond the ghost layer read
        the ghost layer (`_fill_ghosts`: the far field beyond open sides, the edge beyond walls)."""
        s = g - 0.5
        if ti.static(stag >= 0):
            s[stag] += 0.5
        base = ti.Vector([0, 0, 0])
        fr = ti.Vector([0.0, 0.0, 0.0])
        for a in ti.static(range(3)):
            top = ti.static(self.shape[a] - (0 if a == stag else 1))
            x = ti.min(ti.max(s[a], -1.0), top + 1.0)
            b = ti.min(ti.cast(ti.floor(x), ti.i32), top)
            base[a] = b
            fr[a] = x - ti.cast(b, ti.f32)
        v000, v100 = f[base], f[base + ti.Vector([1, 0, 0])]
        v010, v110 = f[base + ti.Vector([0, 1, 0])], f[base + ti.Vector([1, 1, 0])]
        v001, v101 = f[base + ti.Vector([0, 0, 1])], f[base + ti.Vector([1, 0, 1])]
        v011, v111 = f[base + ti.Vector([0, 1, 1])], f[base + ti.Vector([1, 1, 1])]
        x00 = v000 + fr[0] * (v100 - v000)
        x10 = v010 + fr[0] * (v110 - v010)
        x01 = v001 + fr[0] * (v101 - v001)
        x11 = v011 + fr[0] * (v111 - v011)
        y0 = x00 + fr[1] * (x10 - x00)
        y1 = x01 + fr[1] * (x11 - x01)
        lo = ti.min(ti.min(ti.min(v000, v100), ti.min(v010, v110)), ti.min(ti.min(v001, v101), ti.min(v011, v111)))
        hi = ti.max(ti.max(ti.max(v000, v100), ti.max(v010, v110)), ti.max(ti.max(v001, v101), ti.max(v011, v111)))
        return y0 + fr[2] * (y1 - y0), lo, hi

    @ti.kernel
    def _fill_ghosts(self, hat: ti.template()):
        """Ghost layers of the fields the next interpolation reads, u, d, T (hat = 0) or their
        forward-advected values (hat = 1): the far field (wind, no smoke, T_amb) beyond open sides,
        the edge value beyond walls."""
        for c in ti.static(range(5)):
            f = ti.static(self._ghost_fields[hat][c])
            interior = ti.static(self._ghost_extents[c])
            for I in ti.grouped(f):
                ghost = False
                outside_open = False
                J = I
                for a in ti.static(range(3)):
                    if I[a] < 0:
                        ghost = True
                        J[a] = 0
                        if ti.static(self.open_sides[2 * a]):
                            outside_open = True
                    elif I[a] >= interior[a]:
                        ghost = True
                        J[a] = interior[a] - 1
                        if ti.static(self.open_sides[2 * a + 1]):
                            outside_open = True
                if ghost:
                    far = 0.0
                    if ti.static(c < 3):
                        far = self.wind_f[None][c]
                    elif ti.static(c == 4):
                        far = self._t_amb[None]
                    f[I] = far if outside_open else f[J]

    @ti.func
    def _velocity(self, g):
        """Velocity (m/s) at grid position g from the faces (the wind beyond open sides)."""
        u, _, _ = self._interp(self.vel[0], 0, g)
        v, _, _ = self._interp(self.vel[1], 1, g)
        w, _, _ = self._interp(self.vel[2], 2, g)
        return ti.Vector([u, v, w])

    @ti.func
    def _trace(self, g, h):
        """Midpoint RK2 through the current faces: the grid position reached from g after h seconds (h < 0: back)."""
        c = h / self.dx
        u1 = self._velocity(g)
        return g + c * self._velocity(g + 0.5 * c * u1)

    @ti.func
    def _face_g(self, a: ti.template(), i, j, k):
        g = ti.Vector([i + 0.5, j + 0.5, k + 0.5])
        g[a] -= 0.5
        return g

    @ti.kernel
    def _velocity_at_kernel(self, pts: ti.types.ndarray(), out: ti.types.ndarray()):
        for p in range(pts.shape[0]):
            g = (ti.Vector([pts[p, 0], pts[p, 1], pts[p, 2]]) - self.origin[None]) / self.dx
            v = self._velocity(g)
            for a in ti.static(range(3)):
                out[p, a] = v[a]

    # ------------------------------------------------------------------ advection
    @ti.kernel
    def _advect_faces_forward(self, a: ti.template(), dt: ti.f32):
        """Semi-Lagrangian u^ of face component a and the range of the values it interpolated."""
        n0, n1, n2 = ti.static(self.open[a].shape)
        for i, j in ti.ndrange(n0, n1):
            for k in range(n2):
                g = self._trace(self._face_g(a, i, j, k), -dt)
                val, lo, hi = self._interp(self.vel[a], a, g)
                self.vel_hat[a][i, j, k] = val
                self.vel_lo[a][i, j, k] = lo
                self.vel_hi[a][i, j, k] = hi

    @ti.kernel
    def _advect_faces_finish(self, a: ti.template(), dt: ti.f32):
        """MacCormack correction of component a, clamped to the forward trace's range (else the
        semi-Lagrangian value), into vel_lo (u^n is still needed by the other components' traces)."""
        n0, n1, n2 = ti.static(self.open[a].shape)
        for i, j in ti.ndrange(n0, n1):
            for k in range(n2):
                out = self.vel_hat[a][i, j, k]
                if ti.static(self.maccormack):
                    g = self._trace(self._face_g(a, i, j, k), dt)
                    back, _, _ = self._interp(self.vel_hat[a], a, g)
                    corrected = out + 0.5 * (self.vel[a][i, j, k] - back)
                    if self.vel_lo[a][i, j, k] <= corrected and corrected <= self.vel_hi[a][i, j, k]:
                        out = corrected
                self.vel_lo[a][i, j, k] = out

    @ti.kernel
    def _store_faces(self):
        for a in ti.static(range(3)):
            for I in ti.grouped(self.open[a]):
                self.vel[a][I] = self.vel_lo[a][I]

    @ti.kernel
    def _advect_cells_forward(self, dt: ti.f32):
        nx, ny, nz = ti.static(self.shape)
        for i, j in ti.ndrange(nx, ny):
            for k in range(nz):
                g = self._trace(ti.Vector([i + 0.5, j + 0.5, k + 0.5]), -dt)
                dv, dl, dh = self._interp(self.d, -1, g)
                tv, tl, th = self._interp(self.T, -1, g)
                self.d_hat[i, j, k], self.d_lo[i, j, k], self.d_hi[i, j, k] = dv, dl, dh
                self.T_hat[i, j, k], self.T_lo[i, j, k], self.T_hi[i, j, k] = tv, tl, th

    @ti.kernel
    def _advect_cells_finish(self, dt: ti.f32, decay_d: ti.f32, decay_T: ti.f32, t_amb: ti.f32):
        """MacCormack correction (clamped), then exact cooling and dissipation; no smoke inside solids."""
        nx, ny, nz = ti.static(self.shape)
        for i, j in ti.ndrange(nx, ny):
            for k in range(nz):
                dv = self.d_hat[i, j, k]
                tv = self.T_hat[i, j, k]
                if ti.static(self.maccormack):
                    g = self._trace(ti.Vector([i + 0.5, j + 0.5, k + 0.5]), dt)
                    db, _, _ = self._interp(self.d_hat, -1, g)
                    tb, _, _ = self._interp(self.T_hat, -1, g)
                    dc = dv + 0.5 * (self.d[i, j, k] - db)
                    tc = tv + 0.5 * (self.T[i, j, k] - tb)
                    if self.d_lo[i, j, k] <= dc and dc <= self.d_hi[i, j, k]:
                        dv = dc
                    if self.T_lo[i, j, k] <= tc and tc <= self.T_hi[i, j, k]:
                        tv = tc
                closed = (self.open[0][i, j, k] + self.open[0][i + 1, j, k] + self.open[1][i, j, k]
                          + self.open[1][i, j + 1, k] + self.open[2][i, j, k] + self.open[2][i, j, k + 1]) <= 0.0
                if closed:
                    dv, tv = 0.0, t_amb
                # Below SMOKE_FLOOR the smoke is none: this also drops denormal negatives that the clamp's
                # comparisons let through when the CPU treats denormals as zero (a density must stay >= 0).
                self.d[i, j, k] = dv * decay_d if dv > SMOKE_FLOOR else 0.0
                self.T[i, j, k] = t_amb + (tv - t_amb) * decay_T

    # ------------------------------------------------------------------ solids, sources, forces
    @ti.func
    def _grid_sdf(self, e, p):
        """Entry e of the sdf store (body e, or source e - B) at point p of its own frame (FAR outside its box)."""
        meta = self.sdf_meta[e]
        dims = self.sdf_dims[e]
        g = (p - ti.Vector([meta[0], meta[1], meta[2]])) / meta[3]
        out = FAR
        if g[0] >= 0 and g[1] >= 0 and g[2] >= 0 and g[0] < dims[0] - 1 and g[1] < dims[1] - 1 and g[2] < dims[2] - 1:
            base = ti.cast(ti.floor(g), ti.i32)
            f = g - ti.cast(base, ti.f32)
            out = 0.0
            for o in ti.static(ti.grouped(ti.ndrange(2, 2, 2))):
                n = base + o
                w = (f[0] if o[0] else 1.0 - f[0]) * (f[1] if o[1] else 1.0 - f[1]) * (f[2] if o[2] else 1.0 - f[2])
                out += w * self.sdf_store[dims[3] + (n[0] * dims[1] + n[1]) * dims[2] + n[2]]
        return out

    @ti.func
    def _body_sdf(self, b, xw):
        return self._grid_sdf(b, self.body_rot[b].transpose() @ (xw - self.body_pos[b]))

    @ti.func
    def _world(self, g):
        return self.origin[None] + g * self.dx

    @ti.kernel
    def _solids(self, n_bodies: ti.i32):
        """Node signed distance (colliders and bodies), face open fractions, solid face velocities."""
        for I in ti.grouped(self.node_sdf):
            phi = self.static_sdf[I]
            owner = -1
            if ti.static(self.n_bodies > 0):
                xw = self._world(ti.cast(I, ti.f32))
                for b in range(n_bodies):
                    if (xw - self.body_pos[b]).norm() < self.body_radius[b] + 2.0 * self.dx:
                        pb = self._body_sdf(b, xw)
                        if pb < phi:
                            phi, owner = pb, b
            self.node_sdf[I] = phi
            self.node_owner[I] = ti.cast(owner, ti.i8)
        for a in ti.static(range(3)):
            b1, b2 = ti.static((a + 1) % 3, (a + 2) % 3)
            e1, e2 = ti.Vector.unit(3, b1, ti.i32), ti.Vector.unit(3, b2, ti.i32)
            top = ti.static(self.shape[a])
            lo_open, hi_open = ti.static(self.open_sides[2 * a], self.open_sides[2 * a + 1])
            for I in ti.grouped(self.open[a]):
                corners = ti.Vector([self.node_sdf[I], self.node_sdf[I + e1], self.node_sdf[I + e1 + e2], self.node_sdf[I + e2]])
                w = 1.0 - _square_fraction(corners[0], corners[1], corners[2], corners[3])
                if (I[a] == 0 and not lo_open) or (I[a] == top and not hi_open) or w < MIN_OPEN_FRACTION:
                    w = 0.0
                self.open[a][I] = w
                owner = ti.cast(self.node_owner[I], ti.i32)
                deepest = corners[0]
                for c in ti.static(range(1, 4)):
                    n = I + (e1 if c == 1 else (e1 + e2 if c == 2 else e2))
                    if corners[c] < deepest:
                        deepest = corners[c]
                        owner = ti.cast(self.node_owner[n], ti.i32)
                us = 0.0
                if ti.static(self.n_bodies > 0):
                    if owner >= 0:
                        xf = self._world(self._face_g(a, I[0], I[1], I[2]))
                        us = (self.body_lin[owner] + self.body_ang[owner].cross(xf - self.body_pos[owner]))[a]
                self.solid_vel[a][I] = us

    @ti.func
    def _source_frame(self, b, xw):
        """World point xw in the frame of a source carried by body b (-1: static, the world frame)."""
        out = xw
        if ti.static(self.n_bodies > 0):
            if b >= 0:
                out = self.body_rot[b].transpose() @ (xw - self.body_pos[b])
        return out

    @ti.func
    def _carrier_velocity(self, b, xw):
        out = ti.Vector.zero(ti.f32, 3)
        if ti.static(self.n_bodies > 0):
            if b >= 0:
                out = self.body_lin[b] + self.body_ang[b].cross(xw - self.body_pos[b])
        return out

    @ti.kernel
    def _source_kernel(self, s: ti.i32, b: ti.i32, lo: ti.types.vector(3, ti.i32), hi: ti.types.vector(3, ti.i32),
                       dt: ti.f32, rate: ti.f32, temperature: ti.f32, target: ti.types.vector(3, ti.f32),
                       blow: ti.i32):
        e = self.n_bodies + s
        inv_dx = 1.0 / self.dx
        for i, j in ti.ndrange((lo[0], hi[0]), (lo[1], hi[1])):
            for k in range(lo[2], hi[2]):
                xw = self._world(ti.Vector([i + 0.5, j + 0.5, k + 0.5]))
                w = ti.min(ti.max(0.5 - self._grid_sdf(e, self._source_frame(b, xw)) * inv_dx, 0.0), 1.0)
                if w > 0.0:
                    t = self.T[i, j, k]
                    self.T[i, j, k] = ti.max(t, t + w * (temperature - t))
                    self.d[i, j, k] += w * rate * dt
        for a in ti.static(range(3)):
            for i, j in ti.ndrange((lo[0], hi[0] + 1), (lo[1], hi[1] + 1)):
                for k in range(lo[2], hi[2] + 1):
                    I = ti.Vector([i, j, k])
                    inside = blow != 0
                    for c in ti.static(range(3)):
                        if ti.static(c != a):
                            inside = inside and I[c] < ti.static(self.shape[c])
                    if inside:
                        xw = self._world(self._face_g(a, i, j, k))
                        w = ti.min(ti.max(0.5 - self._grid_sdf(e, self._source_frame(b, xw)) * inv_dx, 0.0), 1.0)
                        if w > 0.0:
                            goal = target[a] + self._carrier_velocity(b, xw)[a]
                            self.vel[a][I] += w * (goal - self.vel[a][I])

    @ti.func
    def _cell_velocity(self, i, j, k):
        nx, ny, nz = ti.static(self.shape)
        i = ti.min(ti.max(i, 0), nx - 1)
        j = ti.min(ti.max(j, 0), ny - 1)
        k = ti.min(ti.max(k, 0), nz - 1)
        return 0.5 * ti.Vector([self.vel[0][i, j, k] + self.vel[0][i + 1, j, k], self.vel[1][i, j, k] + self.vel[1][i, j + 1, k],
                                self.vel[2][i, j, k] + self.vel[2][i, j, k + 1]])

    @ti.kernel
    def _vorticity(self):
        nx, ny, nz = ti.static(self.shape)
        h = 0.5 / self.dx
        self.maxima[5] = 0.0
        for i, j in ti.ndrange(nx, ny):
            for k in range(nz):
                xp, xm = self._cell_velocity(i + 1, j, k), self._cell_velocity(i - 1, j, k)
                yp, ym = self._cell_velocity(i, j + 1, k), self._cell_velocity(i, j - 1, k)
                zp, zm = self._cell_velocity(i, j, k + 1), self._cell_velocity(i, j, k - 1)
                om = h * ti.Vector([(yp[2] - ym[2]) - (zp[1] - zm[1]), (zp[0] - zm[0]) - (xp[2] - xm[2]),
                                    (xp[1] - xm[1]) - (yp[0] - ym[0])])
                for a in ti.static(range(3)):
                    self.omega[a][i, j, k] = om[a]
                mag = om.norm()
                self.omega_mag[i, j, k] = mag
                ti.atomic_max(self.maxima[5], mag)  # max: exact in any order

    @ti.kernel
    def _confinement(self, eps_dx: ti.f32):
        """omega -> eps dx (N x omega) in place (each cell reads its own omega and its neighbours' |omega|)."""
        nx, ny, nz = ti.static(self.shape)
        for i, j in ti.ndrange(nx, ny):
            for k in range(nz):
                grad = ti.Vector([
                    self.omega_mag[ti.min(i + 1, nx - 1), j, k] - self.omega_mag[ti.max(i - 1, 0), j, k],
                    self.omega_mag[i, ti.min(j + 1, ny - 1), k] - self.omega_mag[i, ti.max(j - 1, 0), k],
                    self.omega_mag[i, j, ti.min(k + 1, nz - 1)] - self.omega_mag[i, j, ti.max(k - 1, 0)],
                ])
                n = grad / (grad.norm() + 1e-20)
                om = ti.Vector([self.omega[0][i, j, k], self.omega[1][i, j, k], self.omega[2][i, j, k]])
                f = eps_dx * n.cross(om)
                for a in ti.static(range(3)):
                    self.omega[a][i, j, k] = f[a]

    @ti.kernel
    def _forces(self, dt: ti.f32, k_b: ti.f32, alpha: ti.f32, t_amb: ti.f32, confine: ti.i32):
        """Buoyancy and smoke weight along up, plus the confinement force, averaged onto the faces."""
        for a in ti.static(range(3)):
            up = ti.static(float(self.up[a]))
            top = ti.static(self.shape[a])
            e = ti.Vector.unit(3, a, ti.i32)
            n0, n1, n2 = ti.static(self.open[a].shape)
            for i, j in ti.ndrange(n0, n1):
                for k in range(n2):
                    I = ti.Vector([i, j, k])
                    lo = I - e
                    hi = I
                    acc = 0.0
                    if ti.static(up != 0.0):
                        t_lo, d_lo, t_hi, d_hi = t_amb, 0.0, t_amb, 0.0
                        if I[a] > 0:
                            t_lo, d_lo = self.T[lo], self.d[lo]
                        elif ti.static(not self.open_sides[2 * a]):
                            t_lo, d_lo = self.T[hi], self.d[hi]
                        if I[a] < top:
                            t_hi, d_hi = self.T[hi], self.d[hi]
                        elif ti.static(not self.open_sides[2 * a + 1]):
                            t_hi, d_hi = self.T[lo], self.d[lo]
                        acc += up * (k_b * (0.5 * (t_lo + t_hi) - t_amb) - alpha * 0.5 * (d_lo + d_hi))
                    if confine:
                        lo_c = I - e
                        lo_c[a] = ti.max(lo_c[a], 0)
                        hi_c = I
                        hi_c[a] = ti.min(hi_c[a], top - 1)
                        f_lo = self.omega[a][lo_c]
                        acc += 0.5 * (f_lo + self.omega[a][hi_c])
                    self.vel[a][I] += dt * acc

    @ti.kernel
    def _boundary_faces(self):
        """Closed faces take their solid's velocity; open domain faces where the wind blows in take the wind."""
        wind = self.wind_f[None]
        for a in ti.static(range(3)):
            top = ti.static(self.shape[a])
            for I in ti.grouped(self.open[a]):
                if self.open[a][I] <= 0.0:
                    self.vel[a][I] = self.solid_vel[a][I]
                elif I[a] == 0 and wind[a] > 0.0:
                    self.vel[a][I] = wind[a]
                elif I[a] == top and wind[a] < 0.0:
                    self.vel[a][I] = wind[a]

    @ti.func
    def _cell_divergence(self, i, j, k):
        """sum over the faces of s_f (w_f u_f + (1 - w_f) u_solid) (dx times div u); and whether any face is open."""
        div = 0.0
        total_open = 0.0
        for a in ti.static(range(3)):
            I = ti.Vector([i, j, k])
            J = I + ti.Vector.unit(3, a, ti.i32)
            wl, wh = self.open[a][I], self.open[a][J]
            div += wh * self.vel[a][J] + (1.0 - wh) * self.solid_vel[a][J]
            div -= wl * self.vel[a][I] + (1.0 - wl) * self.solid_vel[a][I]
            total_open += wl + wh
        return div, total_open > 0.0

    @ti.kernel
    def _pressure_kernel(self):
        """Face coefficients w_f (open domain faces: Dirichlet P = 0 beyond; walls 0) and rhs = -div; row sums of div^2."""
        for a in ti.static(range(3)):
            coef = ti.static((self.pressure.coef_x, self.pressure.coef_y, self.pressure.coef_z)[a])
            for I in ti.grouped(self.open[a]):
                coef[I] = self.open[a][I]
        nx, ny, nz = ti.static(self.shape)
        for i, j in ti.ndrange(nx, ny):
            s = ti.f64(0.0)
            for k in range(nz):
                div, fluid = self._cell_divergence(i, j, k)
                self.pressure.rhs[i, j, k] = -div if fluid else 0.0
                if fluid:
                    s += ti.cast(div, ti.f64) ** 2
            self._rows[i, j] = ti.Vector([s, 0.0])

    @ti.kernel
    def _project(self):
        """u -= P_R - P_L on open faces (P = 0 beyond the domain)."""
        for a in ti.static(range(3)):
            top = ti.static(self.shape[a])
            e = ti.Vector.unit(3, a, ti.i32)
            for I in ti.grouped(self.open[a]):
                if self.open[a][I] > 0.0:
                    pl, pr = 0.0, 0.0
                    if I[a] > 0:
                        pl = self.pressure.p[I - e]
                    if I[a] < top:
                        pr = self.pressure.p[I]
                    self.vel[a][I] -= pr - pl

    @ti.kernel
    def _divergence_kernel(self):
        nx, ny, nz = ti.static(self.shape)
        for i, j in ti.ndrange(nx, ny):
            s = ti.f64(0.0)
            for k in range(nz):
                div, fluid = self._cell_divergence(i, j, k)
                if fluid:
                    s += ti.cast(div, ti.f64) ** 2
            self._rows[i, j] = ti.Vector([s, 0.0])

    @ti.kernel
    def _sum_rows(self):
        nx, ny = ti.static(self.shape[0], self.shape[1])
        for i in range(nx):
            s = ti.Vector.zero(ti.f64, 2)
            for j in range(ny):
                s += self._rows[i, j]
            self._slabs[i] = s
        ti.loop_config(serialize=True)
        for _ in range(1):
            s = ti.Vector.zero(ti.f64, 2)
            for i in range(nx):
                s += self._slabs[i]
            self._total[None] = s

    # ------------------------------------------------------------------ tracers
    @ti.func
    def _solid_distance(self, xw):
        """(distance, outward gradient) of the nearest solid at world point xw (FAR outside the grid
        and the bodies' boxes): trilinear values and their exact gradient, one read of 8 nodes per solid."""
        g = (xw - self.origin[None]) / self.dx
        phi = FAR
        grad = ti.Vector([0.0, 1.0, 0.0])
        inside = True
        for a in ti.static(range(3)):
            inside = inside and 0.0 <= g[a] <= ti.static(float(self.shape[a]))
        if inside:
            base = ti.Vector([0, 0, 0])
            for a in ti.static(range(3)):
                base[a] = ti.min(ti.cast(ti.floor(g[a]), ti.i32), ti.static(self.shape[a] - 1))
            f = g - ti.cast(base, ti.f32)
            phi, grad = 0.0, ti.Vector.zero(ti.f32, 3)
            for o in ti.static(ti.grouped(ti.ndrange(2, 2, 2))):
                v = self.static_sdf[base + o]
                w = ti.Vector([f[0] if o[0] else 1.0 - f[0], f[1] if o[1] else 1.0 - f[1], f[2] if o[2] else 1.0 - f[2]])
                s = ti.Vector([1.0 if o[0] else -1.0, 1.0 if o[1] else -1.0, 1.0 if o[2] else -1.0])
                phi += w[0] * w[1] * w[2] * v
                grad += v * ti.Vector([s[0] * w[1] * w[2], w[0] * s[1] * w[2], w[0] * w[1] * s[2]])
        if ti.static(self.n_bodies > 0):
            for b in range(self.n_bodies):
                if (xw - self.body_pos[b]).norm() < self.body_radius[b] + self.dx:
                    local = self.body_rot[b].transpose() @ (xw - self.body_pos[b])
                    meta = self.sdf_meta[b]
                    dims = self.sdf_dims[b]
                    q = (local - ti.Vector([meta[0], meta[1], meta[2]])) / meta[3]
                    if q[0] >= 0 and q[1] >= 0 and q[2] >= 0 and q[0] < dims[0] - 1 and q[1] < dims[1] - 1 and q[2] < dims[2] - 1:
                        base = ti.cast(ti.floor(q), ti.i32)
                        f = q - ti.cast(base, ti.f32)
                        pb, gb = 0.0, ti.Vector.zero(ti.f32, 3)
                        for o in ti.static(ti.grouped(ti.ndrange(2, 2, 2))):
                            n = base + o
                            v = self.sdf_store[dims[3] + (n[0] * dims[1] + n[1]) * dims[2] + n[2]]
                            w = ti.Vector([f[0] if o[0] else 1.0 - f[0], f[1] if o[1] else 1.0 - f[1], f[2] if o[2] else 1.0 - f[2]])
                            s = ti.Vector([1.0 if o[0] else -1.0, 1.0 if o[1] else -1.0, 1.0 if o[2] else -1.0])
                            pb += w[0] * w[1] * w[2] * v
                            gb += v * ti.Vector([s[0] * w[1] * w[2], w[0] * s[1] * w[2], w[0] * w[1] * s[2]])
                        if pb < phi:
                            phi, grad = pb, self.body_rot[b] @ gb
        return phi, grad

    @ti.kernel
    def _place_tracers(self, now: ti.f64):
        """Every row at its birth point at its source's current pose; rows due by `now` are born."""
        for p in range(self.n_tracers):
            x = self.t_local[p]
            if ti.static(self.n_bodies > 0):
                b = self.src_body[self.t_source[p]]
                if b >= 0:
                    x = self.body_pos0[b] + self.body_rot0[b] @ x
            self.tx[p] = x
            self.tv[p] = ti.Vector.zero(ti.f32, 3)
            self.t_alive[p] = 1 if self.t_birth[p] <= now else 0

    @ti.kernel
    def _tracers(self, dt: ti.f32, now: ti.f64):
        """Births at the source's substep-start pose, then midpoint RK2 through u^n, out of solids."""
        margin = SOLID_MARGIN_CELLS * self.dx
        for p in range(self.n_tracers):
            if self.t_alive[p] == 0 and self.t_birth[p] <= now:
                s = self.t_source[p]
                x = self.t_local[p]
                if ti.static(self.n_bodies > 0):
                    b = self.src_body[s]
                    if b >= 0:
                        x = self.body_pos0[b] + self.body_rot0[b] @ x
                self.tx[p] = x
                self.tv[p] = ti.Vector.zero(ti.f32, 3)
                self.t_alive[p] = 1
            if self.t_alive[p] == 1:
                x = self.tx[p]
                g = (x - self.origin[None]) / self.dx
                u1 = self._velocity(g)
                u2 = self._velocity(g + (0.5 * dt / self.dx) * u1)
                x += dt * u2
                phi, grad = self._solid_distance(x)
                if phi < margin:
                    x += (margin - phi) * grad / ti.max(grad.norm(), 1e-12)
                self.tx[p] = x
                self.tv[p] = u2

    # ------------------------------------------------------------------ checks and maxima
    @ti.kernel
    def _reduce_maxima(self):
        for c in range(8):
            self.maxima[c] = 0.0
        t_amb = self._t_amb[None]
        for a in ti.static(range(3)):
            for I in ti.grouped(self.open[a]):
                ti.atomic_max(self.maxima[a], ti.abs(self.vel[a][I]))
        for I in ti.grouped(self.d_lo):
            ti.atomic_max(self.maxima[3], ti.abs(self.T[I] - t_amb))
            ti.atomic_max(self.maxima[4], self.d[I])

    @ti.kernel
    def _count_nonfinite(self):
        for c in range(4):
            self.bad[c] = 0
        for a in ti.static(range(3)):
            for I in ti.grouped(self.open[a]):
                if not ti.abs(self.vel[a][I]) < 3.0e38:
                    ti.atomic_add(self.bad[0], 1)
        for I in ti.grouped(self.d_lo):
            if not ti.abs(self.d[I]) < 3.0e38:
                ti.atomic_add(self.bad[1], 1)
            if not ti.abs(self.T[I]) < 3.0e38:
                ti.atomic_add(self.bad[2], 1)
        for p in range(self.n_tracers):
            if self.t_alive[p]:
                x = self.tx[p]
                if not (ti.abs(x[0]) < 3.0e38 and ti.abs(x[1]) < 3.0e38 and ti.abs(x[2]) < 3.0e38):
                    ti.atomic_add(self.bad[3], 1)
