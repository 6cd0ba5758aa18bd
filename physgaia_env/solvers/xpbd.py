"""XPBD triangle-mesh cloth in Taichi (Vellum-like): stretch, bending, pins, colliders, self-contact, wind.

Equations
---------
Vertices i carry position x_i, velocity v_i and lumped mass m_i (a third of each adjacent
triangle's area times the areal density; w_i = 1 / m_i, 0 for pinned vertices). One substep of
length dt (small steps, Macklin et al. 2019: many substeps, `iterations` (default 1) each):

1. Predict: v_i += dt (g + f_i / m_i), x*_i = x_i, x_i += dt v_i; f_i the wind force (below);
   pinned vertices move to their targets, interpolated linearly across the frame.
2. Constraints, XPBD (Macklin et al. 2016), colour by colour (Gauss-Seidel):
   dlambda = (-C - alpha~ lambda - gamma grad C . (x - x*)) / ((1 + gamma) sum_j w_j |grad_j C|^2 + alpha~),
   x_j += w_j dlambda grad_j C, with alpha~ = alpha / dt^2 and alpha = 1 / stiffness.
   - stretch, one per mesh edge of rest length L: C = |x_i - x_j| - L. Stretch stiffness k_s is
     in newtons: each edge is a bar of axial stiffness k_s (tension T = k_s strain, like E A), i.e.
     a spring of constant k_s / L, so its compliance is alpha_s = L / k_s [m/N] (1 / stiffness of
     the edge's spring). A chain of edges under a load F stretches by F / k_s per unit length,
     whatever the resolution.
   - bending, one per interior edge, energy k_b C^2 / 2 with bend stiffness k_b in N m / rad^2,
     alpha_b = 1 / k_b. Edges bent at rest (the tube): C = theta - theta_0, theta the signed
     dihedral angle of the two triangles (gradients of Bridson et al. 2003). Edges flat at rest
     (|theta_0| < FLAT_REST_RAD): isometric bending (Bergou et al. 2006), the vector constraint
     C = sum_i K_i x_i with constant weights K (`cloth_mesh.isometric_bending_coefficients`),
     |C| = |theta| to first order, a quarter of the dihedral's cost.
   - Several cloths in one model (`vertex_group`: disjoint meshes, e.g. the small and the big
     flag) each have their own k_s and k_b: a constraint takes its vertices' group's compliance
     from a per-group table set every frame (no recompilation when it changes).
   - The paper's Vellum values (stretch 1e10-1e13, bend 1e-4) are read in these units. At k_s >=
     1e10 alpha~ is negligible next to sum w |grad C|^2 = w_i + w_j at any substep here:
     stretch is then a hard constraint (inextensible up to the solver's convergence).
   - damping ratio zeta (Vellum's "damping ratio"): beta = 2 zeta sqrt(k m_eff),
     m_eff = 1 / sum w |grad C|^2, enters as gamma = alpha beta / dt = 2 zeta / (omega dt),
     omega = sqrt(k / m_eff); zeta = 1 damps one constraint critically, and a hard constraint
     (omega dt >> 1) is undamped: it does not oscillate.
   - long-range attachments (Kim et al. 2012), optional (`attachments`): each free vertex stays
     within (1 + `attachment_slack`) times its rest geodesic distance of its nearest pin,
     C = |x_i - p| - d_i <= 0. They cap the slow stretch of large pinned cloth that few
     iterations leave, but where they act the vertex swings like a pendulum from its pin: a taut
     hanging strip's period came out 11 % long with them at 40 substeps (1 % slack), exact
     without. Off by default; worth it where stretch matters more than swing (Basin).
3. Self-contact: vertex p against each non-adjacent triangle (a, b, c) near it: with q the
   projection of x_p on the triangle's plane and n the triangle normal, C = n . (x_p - q) - h >= 0,
   grad_p = n, grad_a = -u n ... (u, v, w the barycentrics of q), applied while q is inside the
   triangle (or less than EDGE_TOLERANCE past an edge, in barycentrics) and |n . (x_p - q)| < h;
   n faces the side p was on at the substep's start (the motion rule keeps a vertex from moving
   more than h / 2 a substep, so a crossing is always seen).
   The push moves x but enters the velocity only as far as it stops the vertex's approach to
   the triangle (no bounce: pushing a deep contact out in one substep would otherwise become a
   large velocity; a 5k-vertex flag in 8 m/s wind whipped at 43 m/s that way, 8 m/s without).
   Pairs are found on the host by a k-d tree (scipy cKDTree) within the triangle's size + h + a
   margin of half the mean edge, and searched again every few substeps, before any vertex can
   have moved half the margin (bound: max speed + g frame_dt + peak wind). They are projected
   Jacobi-style: per-pair corrections are summed per vertex in a fixed order and averaged by
   the vertex's contact count.
4. Colliders: a vertex deeper than h = `thickness_m` in a static collider (trilinear signed
   distance sampled on a grid by `geometry.grid_sdf`, or an exact ground plane) is pushed out
   along the normal; friction (Macklin et al. 2014): its tangential motion over the substep is
   removed if shorter than mu times the push (static), else shortened by mu times the push.
   Moving rigid bodies (`rigid_colliders`, poses (p, R) and velocities (v, w) from
   `set_rigid_state` before the substep): the same, with the body-frame grid sampled at
   R^T (x - p), the normal R n, and friction on the motion relative to the body's surface,
   (x - x*) - (v + w x (x - p)) dt. The contact's displacement dx_i of vertex i is momentum
   m_i dx_i / dt given to the cloth, so the body receives F = -sum_i m_i dx_i / dt^2 and the
   torque sum_i (x_i - p) x F_i about its COM (`rigid_contact_wrench`), summed in vertex order.
5. v_i += (x_i - x~_i) / dt, x~_i = x*_i + dt v_i the predicted position: equal to (x_i - x*_i) / dt
   in exact arithmetic, but it keeps float32 rounding of positions out of the velocity (with
   (x - x*) / dt, free fall 3 m from the origin drifted 0.2 % from g t in 0.5 s). Pinned
   vertices: v = (x - x*) / dt.

Wind: w(x, t) = U + |U| g sum_k a_k (c_k e_U + s_k e_perp) sin(2 pi f_k t - kappa_k . x + phi_k),
horizontal (parallel to the ground y = 0), modes drawn from `WindField.seed`. Each triangle with
area A, unit normal n and relative velocity r = v_mean - w(centroid, t), r_n = r . n, r_t = r - r_n n:
  normal pressure drag F_d = -1/2 rho C_d A |r_n| r_n n,
  skin drag F_t = -1/2 rho C_t A |r_t| r_t,
  lift F_l = 1/2 rho C_l A |r|^2 sin(2 alpha) l, alpha the angle of attack (sin alpha = |r . n| / |r|),
  l the unit vector perpendicular to r that points from the windward face away from the flow;
a third of each goes to each vertex. Lift makes a flag flutter (a plate's lift grows with its angle
of attack), drag alone only blows it out.

Time-step rule
--------------
substeps = max(`min_substeps`, ceil(frame_dt / dt_max)), with
dt_max = min(cfl h / (|v|_max + |g| frame_dt + |U|_peak)  ("motion": a vertex moves less than cfl
thickness per substep, so it cannot tunnel through a collider or a cloth layer),
cfl m_min / (1/2 rho C A_max (|v|_max + |U|_peak))  ("wind": explicit aerodynamic drag stays
stable)); the motion term only where there is contact (colliders, rigid bodies or self-contact),
and with rigid bodies |v|_max includes their fastest surface point |v_b| + |w_b| r_b. `min_substeps`
defaults to twice the mesh diameter D in edges (from the pins, or across) divided by `iterations`:
Gauss-Seidel's residual strain shrinks about as (D / substeps)^2: a 10 x 10 flag (D = 8) hanging
from its pole at 1e10 N kept a mean strain of 2.1 % at 8 substeps per frame, 0.09 % at 40 and
0.011 % at 100. More than
`max_substeps_per_frame` raises `SubstepLimitError` naming the term.

Limits
------
- Stretch and bending are projected at float32: strain below about 1e-6 is not resolved, and
  stiffness above ~1e10 N is indistinguishable from hard (tested up to 1e13 with no NaN).
- Convergence is Gauss-Seidel's: stiff cloth stretches by its residual (time-step rule), not by
  its stiffness, unless substeps x iterations per frame are several times its diameter in edges.
  At rest under a load, one iteration leaves each edge the compliance L / k_s + (w_i + w_j) dt^2:
  beyond k_s ~ L / ((w_i + w_j) dt^2) the cloth is as stiff as its substep makes it, not
  stiffer (a 16 x 16, 0.8 m cloth of 0.1 kg/m^2 at 60 substeps per 1/24 s frame carries a
  heavy box like a ~15 N membrane at any k_s above that), and its stiffness then grows as
  1 / dt^2 with the substep count (see `cloth_rigid` for what that means for resting bodies).
- Bending stiffer than about 1 / (sum w |grad C|^2 dt^2) is hard, like stretch: a clamped
  13 x 3 strip (0.1 kg/m^2, 2.5 cm edges, 30 substeps per frame) sagged alike at 0.5 and 50 N m,
  by an amount set by the substeps. The paper's 1e-4 N m is well inside the compliant range.
- Static colliders are sampled on a grid (resolution `collider_dx_m`), rigid bodies on their
  body-frame grids (`rigid.make_rigid_model`): features thinner than two cells or than a
  vertex's motion per substep are not resolved. The static grid is stored in blocks of
  `COLLIDER_BLOCK`^3 nodes, only the blocks holding a corner of a cell within 4 cells + thickness
  of a collider or inside one (`_collider_blocks`): Basin's box and frame keep about 15 % of the
  dense grid's nodes, and contact reads the same values as from the dense grid. Ground planes are
  exact. A vertex touching two rigid bodies at once is pushed by each in turn (the last one wins
  where they disagree).
- Self-contact is vertex-triangle only (no edge-edge) and frictionless. Its host-side pair search
  costs ~0.1 s per search on a 128 x 128 cloth (one core, loaded), and fast cloth needs a
  search every few substeps: seconds per frame there. It suits cloth of a few thousand vertices;
  bigger cloth needs a device-side spatial hash (not written).
- Determinism: no float atomics. Colours are disjoint vertex sets; wind and contact forces are
  gathered per vertex in a fixed order; so a run is bit-for-bit reproducible with any thread
  count on one machine (compiled code, hence last bits, may differ between CPU models).
- A non-finite state, or a vertex faster than `max_speed_m_s`, raises `DivergenceError`.

Performance
-----------
Constraints are stored sorted by colour (greedy colouring: a colour's constraints share no
vertex; ~8 colours of edges and ~6 of flat bending stencils on a triangle grid). Serial mode (the
default) runs a whole substep in one kernel launch on one thread: predict, the colour-sorted
lists, contact and the velocity update (and, with rigid bodies, the contact wrench, always one
thread: a fixed summation order; in parallel mode the collider / velocity loop then runs on one
thread too, because a parallel loop compiled the rigid contact's arithmetic differently, last
bits apart from serial mode). `begin_frame` / `substep` / `end_frame` expose the substeps
to a coupled solver (`cloth_rigid`); `advance` is built on them. `parallel=True` launches one parallel loop per colour
instead, for many cores or a GPU; it gives the same bits, but on a loaded 2-core CPU its ~20
launches and thread-pool wake-ups per substep made it 2.5x slower than serial. Flat-rest
bending is isometric (a quarter of the dihedral's cost, the difference between 1x and 3x the
peer below); terms a model does not have (air, colliders, self-contact, damping, extra
iterations, attachments) are compiled out. ``benchmarks/bench_xpbd_throughput.py`` measures
stretch projections per second next to
NVIDIA Newton's XPBD cloth on the same CPU.
"""

# No `from __future__ import annotations`: Taichi reads kernel annotations at runtime.
import dataclasses
import math
from dataclasses import dataclass

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
import taichi as ti
from scipy.spatial import cKDTree

from ..geometry import HalfSpace, Shape
from ..geometry.rotation import quaternion_matrices
from . import cloth_mesh, layout_cache
from .common import DivergenceError, SubstepLimitError

__all__ = [
    "ClothFrameStats",
    "ClothModel",
    "DivergenceError",
    "StaticCollider",
    "SubstepLimitError",
    "WindField",
    "XPBDClothSolver",
    "make_cloth_model",
]

#: Wind modes (gust / turbulence components) per `WindField`.
WIND_MODES = 4
#: `ClothModel` fields `XPBDClothSolver.set_physics` may change between frames (no recompilation).
RUNTIME_PARAMETERS = ("stretch_stiffness_n", "bend_stiffness_nm", "stretch_damping_ratio", "bend_damping_ratio",
                      "wind", "air_density_kg_m3", "drag_normal", "drag_tangent", "lift", "gravity_m_s2")
#: Edge (nodes) of the blocks the static-collider grid is stored in; only blocks near a collider are kept.
COLLIDER_BLOCK = 4
#: Signed distance (m) of a point outside the collider and rigid-body grids (and of the shared far block's nodes).
FAR_SDF_M = 1e6
#: Interior edges with |rest dihedral| below this (rad) use isometric bending, the others dihedral.
FLAT_REST_RAD = 1e-4
#: Self-contact: barycentric slack past a triangle's edges within which a vertex still collides.
EDGE_TOLERANCE = 0.1
#: Self-contact pairs kept per vertex at most (capacity of the pair buffers).
MAX_CONTACTS_PER_VERTEX = 16


def _positive(owner: str, name: str, value, allow_zero: bool = False) -> float:
    value = float(value)
    if not math.isfinite(value) or value < 0.0 or (value == 0.0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"{owner}.{name} must be a finite number {bound}, got {value!r}")
    return value


@dataclass(frozen=True)
class StaticCollider:
    """A static obstacle for the cloth: vertices stay `thickness_m` outside `shape`; Coulomb `friction`."""

    shape: Shape
    friction: float = 0.5

    def __post_init__(self):
        if not isinstance(self.shape, Shape):
            raise ValueError(f"StaticCollider.shape must be a geometry Shape, got {type(self.shape).__name__}")
        _positive("StaticCollider", "friction", self.friction, allow_zero=True)


@dataclass(frozen=True)
class WindField:
    """Horizontal wind U (m/s, y component 0: parallel to the ground) with seeded gusts.

    `gust_fraction` g scales the fluctuation relative to |U|; modes have periods around
    `gust_period_s` and wavelengths around `turbulence_length_m`; `seed` draws them.
    """

    velocity_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_fraction: float = 0.3
    gust_period_s: float = 1.0
    turbulence_length_m: float = 1.0
    seed: int = 0

    def __post_init__(self):
        u = np.asarray(self.velocity_m_s, float)
        if u.shape != (3,) or not np.isfinite(u).all():
            raise ValueError(f"WindField.velocity_m_s must be 3 finite numbers (m/s), got {self.velocity_m_s!r}")
        if abs(u[1]) > 1e-9:
            raise ValueError(f"WindField.velocity_m_s must be parallel to the ground (y = 0), got y = {u[1]}: "
                             "set the vertical component to 0")
        object.__setattr__(self, "velocity_m_s", tuple(float(c) for c in u))
        _positive("WindField", "gust_fraction", self.gust_fraction, allow_zero=True)
        _positive("WindField", "gust_period_s", self.gust_period_s)
        _positive("WindField", "turbulence_length_m", self.turbulence_length_m)

    @property
    def speed_m_s(self) -> float:
        return float(np.linalg.norm(self.velocity_m_s))

    @property
    def peak_speed_m_s(self) -> float:
        """An upper bound of |w(x, t)| (the modes' amplitudes sum to 1)."""
        return self.speed_m_s * (1.0 + self.gust_fraction)

    def modes(self) -> np.ndarray:
        """(WIND_MODES, 8) float32 rows (amplitude along U, across U, frequency Hz, kappa_x, kappa_z, phase, 0, 0)."""
        rng = np.random.default_rng(self.seed)
        amp = rng.uniform(0.5, 1.0, WIND_MODES)
        amp /= amp.sum()
        angle = rng.uniform(0.0, 2.0 * np.pi, WIND_MODES)
        freq = rng.uniform(0.5, 2.0, WIND_MODES) / self.gust_period_s
        direction = rng.uniform(0.0, 2.0 * np.pi, WIND_MODES)
        wavenumber = 2.0 * np.pi / self.turbulence_length_m * rng.uniform(0.5, 2.0, WIND_MODES)
        phase = rng.uniform(0.0, 2.0 * np.pi, WIND_MODES)
        rows = np.zeros((WIND_MODES, 8))
        rows[:, 0] = amp * np.cos(angle)
        rows[:, 1] = amp * np.sin(angle)
        rows[:, 2] = freq
        rows[:, 3] = wavenumber * np.cos(direction)
        rows[:, 4] = wavenumber * np.sin(direction)
        rows[:, 5] = phase
        return rows.astype(np.float32)

    def velocity_at(self, points, t: float) -> np.ndarray:
        """w at (N, 3) points and time t (host-side twin of the solver's kernel, for tests and plots)."""
        p = np.asarray(points, float).reshape(-1, 3)
        u = np.asarray(self.velocity_m_s)
        speed = np.linalg.norm(u)
        if speed == 0.0:
            return np.zeros_like(p)
        e_u = u / speed
        e_perp = np.array([-e_u[2], 0.0, e_u[0]])
        m = self.modes().astype(float)
        arg = 2 * np.pi * m[:, 2] * t - (p[:, [0]] * m[:, 3] + p[:, [2]] * m[:, 4]) + m[:, 5]
        s = np.sin(arg)
        along, across = (s * m[:, 0]).sum(1)[:, None], (s * m[:, 1]).sum(1)[:, None]
        return u + speed * self.gust_fraction * (along * e_u + across * e_perp)


@dataclass(frozen=True)
class ClothModel:
    """Everything a cloth run never changes; numpy arrays in persistent vertex order.

    Built by `make_cloth_model` (which derives edges, bending stencils, masses, colours and
    collider grids from a mesh); fields are documented there.
    """

    rest_positions_m: np.ndarray  # (V, 3) float32
    triangles: np.ndarray  # (T, 3) int32, consistently wound
    vertex_mass_kg: np.ndarray  # (V,) float32, lumped from areal_density_kg_m2
    areal_density_kg_m2: float
    edges: np.ndarray  # (E, 2) int32
    edge_rest_m: np.ndarray  # (E,) float32
    bend_stencils: np.ndarray  # (B, 4) int32 (o1, o2, e0, e1): interior edges bent at rest (dihedral)
    bend_rest_rad: np.ndarray  # (B,) float32
    flat_stencils: np.ndarray  # (F, 4) int32: interior edges flat at rest (isometric bending)
    flat_coeff: np.ndarray  # (F, 4) float32 isometric weights K (cloth_mesh.isometric_bending_coefficients)
    pin_ids: np.ndarray  # (P,) int32
    pin_targets_m: np.ndarray  # (P, 3) float32, initial targets (move them with set_pin_targets)
    stretch_stiffness_n: float | tuple  # axial stiffness of each edge [N] (tension per unit strain); compliance L / k
    # [m/N]; a float, or a tuple with one value per vertex group
    bend_stiffness_nm: float | tuple  # [N m / rad^2]; compliance 1 / k; a float or one per vertex group
    stretch_damping_ratio: float
    bend_damping_ratio: float
    thickness_m: float
    friction: float  # cloth-cloth (self-contact) Coulomb coefficient
    gravity_m_s2: np.ndarray
    wind: WindField
    air_density_kg_m3: float
    drag_normal: float
    drag_tangent: float
    lift: float
    self_collision: bool
    attachments: bool  # long-range attachments to the pins (d_i includes the slack)
    lra_anchor: np.ndarray  # (V,) int32 nearest pin vertex (-1: none / pinned)
    lra_distance_m: np.ndarray  # (V,) float32 rest geodesic distance to it
    ground_planes: tuple  # ((normal xyz), offset m, friction)
    collider_origin_m: np.ndarray | None  # (3,) node (0, 0, 0) of the collider grid
    collider_dx_m: float
    collider_grid_shape: tuple | None  # (nx, ny, nz) nodes of the collider grid
    collider_block_index: np.ndarray | None  # (ceil(nx / B), ...) int32: each block's row in the pool (0: far)
    collider_sdf_m: np.ndarray | None  # (blocks, B, B, B) float32, B = COLLIDER_BLOCK; block 0 is far
    collider_normal: np.ndarray | None  # (blocks, B, B, B, 3) float32
    collider_friction: np.ndarray | None  # (blocks, B, B, B) float32
    edge_color_offsets: tuple  # (n_colors + 1,) start of each colour in `edges` (sorted by colour)
    bend_color_offsets: tuple
    flat_color_offsets: tuple
    diameter_edges: int  # longest shortest path in edges (hops) from the pins, or across the mesh
    vertex_group: np.ndarray  # (V,) int32 group of each vertex (disjoint meshes, e.g. two flags), 0..n_groups-1
    n_groups: int
    edge_group: np.ndarray  # (E,) int32, in `edges` order
    bend_group: np.ndarray  # (B,) int32, in `bend_stencils` order
    flat_group: np.ndarray  # (F,) int32, in `flat_stencils` order
    # moving rigid bodies (a `rigid.RigidModel`'s body-frame sdf grids, packed; R = 0 without)
    rigid_names: tuple  # (R,) body names
    rigid_friction: np.ndarray  # (R,) float32 Coulomb coefficient cloth-body
    rigid_sdf_m: np.ndarray  # (N,) float32 all bodies' grids, flattened C-order, body after body
    rigid_normal: np.ndarray  # (N, 3) float32 body-frame outward normals
    rigid_sdf_offset: np.ndarray  # (R,) int32 start of each body's grid in rigid_sdf_m
    rigid_sdf_shape: np.ndarray  # (R, 3) int32 node counts
    rigid_sdf_origin_m: np.ndarray  # (R, 3) float32 body-frame node (0, 0, 0)
    rigid_sdf_dx_m: np.ndarray  # (R,) float32
    rigid_bound_radius_m: np.ndarray  # (R,) float32 largest |x_b| of each body (surface speed bound)

    @property
    def n_vertices(self) -> int:
        return int(self.rest_positions_m.shape[0])

    @property
    def mass_kg(self) -> float:
        return float(self.vertex_mass_kg.astype(np.float64).sum())

    @property
    def n_rigid(self) -> int:
        return len(self.rigid_names)

    def group_stiffness(self) -> tuple[np.ndarray, np.ndarray]:
        """(stretch [N], bend [N m]) per vertex group, float64 (n_groups,)."""
        return (np.broadcast_to(np.asarray(self.stretch_stiffness_n, np.float64), (self.n_groups,)),
                np.broadcast_to(np.asarray(self.bend_stiffness_nm, np.float64), (self.n_groups,)))


def _per_group(owner: str, name: str, value, n_groups: int):
    """A validated stiffness: a float (every group), or a tuple of one value per vertex group."""
    array = np.asarray(value, np.float64)
    if array.ndim > 1 or (array.ndim == 1 and len(array) != n_groups):
        raise ValueError(f"{owner}.{name} must be one number or one per vertex group ({n_groups}), got {value!r}")
    for v in np.atleast_1d(array):
        _positive(owner, name, v)
        if v > 1e30:
            raise ValueError(f"{owner}: {name} above 1e30 overflows float32 compliance; use 1e13 for a hard constraint")
    return float(array) if array.ndim == 0 else tuple(float(v) for v in array)


def _pack_rigid(rigid, thickness_m: float) -> dict:
    """The ClothModel fields of a `rigid.RigidModel`'s body-frame sdf grids (all empty for None)."""
    if rigid is None:
        return dict(rigid_names=(), rigid_friction=np.zeros(0, np.float32), rigid_sdf_m=np.zeros(1, np.float32),
                    rigid_normal=np.zeros((1, 3), np.float32), rigid_sdf_offset=np.zeros(0, np.int32),
                    rigid_sdf_shape=np.zeros((0, 3), np.int32), rigid_sdf_origin_m=np.zeros((0, 3), np.float32),
                    rigid_sdf_dx_m=np.zeros(0, np.float32), rigid_bound_radius_m=np.zeros(0, np.float32))
    for name, sdf, dx in zip(rigid.names, rigid.sdf_m, rigid.sdf_dx_m):
        faces = (sdf[0], sdf[-1], sdf[:, 0], sdf[:, -1], sdf[:, :, 0], sdf[:, :, -1])
        reach = float(min(f.min() for f in faces))  # the body's distance to the grid's boundary
        if reach < thickness_m + float(dx):
            raise ValueError(f"rigid body {name!r}: its sdf grid reaches only {reach:.4g} m beyond the body, less "
                             f"than the cloth's thickness {thickness_m:g} m + one cell: raise sdf_margin_m in "
                             "make_rigid_model")
    shapes = np.array([s.shape for s in rigid.sdf_m], np.int32)
    offsets = np.concatenate([[0], np.cumsum(np.prod(shapes, axis=1))[:-1]]).astype(np.int32)
    return dict(
        rigid_names=tuple(rigid.names), rigid_friction=np.asarray(rigid.friction, np.float32),
        rigid_sdf_m=np.concatenate([s.ravel() for s in rigid.sdf_m]).astype(np.float32),
        rigid_normal=np.concatenate([n.reshape(-1, 3) for n in rigid.sdf_normal]).astype(np.float32),
        rigid_sdf_offset=offsets, rigid_sdf_shape=shapes,
        rigid_sdf_origin_m=np.asarray(rigid.sdf_origin_m, np.float32),
        rigid_sdf_dx_m=np.asarray(rigid.sdf_dx_m, np.float32),
        rigid_bound_radius_m=np.asarray(rigid.bound_radius_m, np.float32))


def _sorted_by_color(items: np.ndarray, n_vertices: int, *extra: np.ndarray):
    colors = cloth_mesh.greedy_colors(items, n_vertices)
    order = np.argsort(colors, kind="stable")
    offsets = tuple(int(o) for o in np.searchsorted(colors[order], np.arange(colors.max(initial=-1) + 2)))
    return (items[order], offsets) + tuple(e[order] for e in extra)


def _collider_grid(colliders, dx: float, margin: float):
    """Nearest-collider sdf / normal / friction on a grid covering the bounded colliders, block-sparse
    (`_collider_blocks`): (origin, node shape, block index, sdf, normal, friction), or Nones if none is bounded."""
    bounded = [c for c in colliders if not isinstance(c.shape, HalfSpace)]
    if not bounded:
        return None, None, None, None, None, None
    lo = np.min([c.shape.bounds()[0] for c in bounded], axis=0) - margin
    hi = np.max([c.shape.bounds()[1] for c in bounded], axis=0) + margin
    if not (np.isfinite(lo).all() and np.isfinite(hi).all()):
        raise ValueError("a cloth collider other than a HalfSpace is unbounded: bound it or use a HalfSpace")
    shape = tuple(int(n) for n in np.ceil((hi - lo) / dx).astype(int) + 1)
    if int(np.prod(shape)) > 64_000_000:
        raise ValueError(f"collider grid {shape} at collider_dx_m={dx} is too large: raise collider_dx_m")

    # sampling a statue or a frame of bars costs seconds: cached on disk like MPM's collider grids
    best, normal, friction = layout_cache.collider_fields(bounded, lo, float(dx), shape)
    return (lo.astype(np.float32), shape) + _collider_blocks(best, normal, friction, margin)


def _collider_blocks(sdf: np.ndarray, normal: np.ndarray, friction: np.ndarray, margin: float):
    """Keep only the COLLIDER_BLOCK^3-node blocks that hold a corner of a cell some corner of which is
    within `margin` of a collider (sdf < margin); the others read the shared far block 0 (sdf FAR_SDF_M).

    Why the results do not change: a cell with a corner nearer than `margin` has all 8 corners stored,
    so it interpolates the same values in the same order as the dense grid. A cell whose corners all
    lie at `margin` or more interpolates at least `margin` (> 1.01 x thickness) from stored or far
    corners alike, and nothing reads a sample that far: contact needs sdf < thickness and the contact
    count sdf < 1.01 x thickness. Returns (block index, sdf, normal, friction) of the pool."""
    b = COLLIDER_BLOCK
    corners = (2, 2, 2)
    cells = sliding_window_view(sdf < margin, corners).any(axis=(-3, -2, -1))  # cells with a near corner
    needed = sliding_window_view(np.pad(cells, 1), corners).any(axis=(-3, -2, -1))  # every corner of those cells
    blocks = tuple(-(-n // b) for n in sdf.shape)
    pad = [(0, nb * b - n) for nb, n in zip(blocks, sdf.shape)]

    def blocked(a, fill):  # (bx, by, bz, B, B, B, ...) view of `a` padded to whole blocks
        a = np.pad(a, pad + [(0, 0)] * (a.ndim - 3), constant_values=fill)
        a = a.reshape(blocks[0], b, blocks[1], b, blocks[2], b, *a.shape[3:])
        return a.transpose(0, 2, 4, 1, 3, 5, *range(6, a.ndim))

    kept = blocked(needed, False).reshape(*blocks, -1).any(axis=-1)
    index = np.zeros(blocks, np.int32)
    index[kept] = np.arange(1, int(kept.sum()) + 1)  # C order: a deterministic layout
    pools = []
    for a, far in ((sdf, FAR_SDF_M), (normal, 0.0), (friction, 0.0)):
        block_data = blocked(a, far)[kept]
        far_block = np.full((1,) + block_data.shape[1:], far, np.float32)
        pools.append(np.ascontiguousarray(np.concatenate([far_block, block_data]), np.float32))
    return (index, *pools)


def make_cloth_model(
    vertices,
    triangles,
    *,
    areal_density_kg_m2: float = 0.1,
    stretch_stiffness_n=1e10,
    bend_stiffness_nm=1e-4,
    stretch_damping_ratio: float = 1e-3,
    bend_damping_ratio: float = 1e-2,
    pin_ids=(),
    pin_targets_m=None,
    thickness_m: float = 0.005,
    friction: float = 0.3,
    gravity_m_s2=(0.0, -9.81, 0.0),
    colliders=(),
    collider_dx_m: float = 0.01,
    wind: WindField | None = None,
    air_density_kg_m3: float = 1.225,
    drag_normal: float = 1.0,
    drag_tangent: float = 0.02,
    lift: float = 0.5,
    self_collision: bool = False,
    attachments: bool = False,
    attachment_slack: float = 0.01,
    bending: str = "auto",
    vertex_group=None,
    rigid_colliders=None,
) -> ClothModel:
    """A validated `ClothModel` from a triangle mesh and physical parameters (SI units).

    `vertices` (V, 3) metres and `triangles` (T, 3), consistently wound (`cloth_mesh.grid_cloth`,
    `cloth_mesh.tube_cloth`). Stiffness units: see the module docstring (stretch [N], the edges'
    tension per unit strain; bend [N m / rad^2]); the paper's Vellum values map to them one to
    one. `pin_ids` are vertices held at `pin_targets_m` (default: their rest positions);
    `colliders` are `StaticCollider`s (or any objects with `shape` and `friction`, e.g.
    `scene.Collider`). `bending`: "auto" (isometric for edges flat at rest, dihedral for the
    others) or "dihedral" (every edge, about 4x the cost).

    Several cloths in one model: `vertex_group` (V,) labels each vertex with its cloth 0..G-1
    (disjoint meshes: an edge joining two groups is refused); `stretch_stiffness_n` and
    `bend_stiffness_nm` are then one number for all or a sequence of G, one per group (damping
    ratios stay shared). `rigid_colliders`: a `rigid.RigidModel` whose bodies the cloth collides
    with as moving boundaries (poses from `XPBDClothSolver.set_rigid_state`; friction the bodies'
    own); its sdf grids must reach at least thickness + one cell beyond each body.
    """
    x, tris = cloth_mesh.check_mesh(vertices, triangles)
    owner = "ClothModel"
    for name, value in (("areal_density_kg_m2", areal_density_kg_m2), ("thickness_m", thickness_m),
                        ("collider_dx_m", collider_dx_m)):
        _positive(owner, name, value)
    groups = np.zeros(len(x), np.int32) if vertex_group is None else np.asarray(vertex_group)
    if (groups.shape != (len(x),) or not np.issubdtype(groups.dtype, np.integer) or groups.min() < 0):
        raise ValueError(f"{owner}.vertex_group must be ({len(x)},) integers >= 0 (one group per vertex), "
                         f"got shape {groups.shape}")
    groups = groups.astype(np.int32)
    n_groups = int(groups.max()) + 1
    stretch_stiffness_n = _per_group(owner, "stretch_stiffness_n", stretch_stiffness_n, n_groups)
    bend_stiffness_nm = _per_group(owner, "bend_stiffness_nm", bend_stiffness_nm, n_groups)
    for name, value in (("stretch_damping_ratio", stretch_damping_ratio), ("bend_damping_ratio", bend_damping_ratio),
                        ("friction", friction), ("air_density_kg_m3", air_density_kg_m3),
                        ("drag_normal", drag_normal), ("drag_tangent", drag_tangent), ("lift", lift),
                        ("attachment_slack", attachment_slack)):
        _positive(owner, name, value, allow_zero=True)
    gravity = np.asarray(gravity_m_s2, np.float32)
    if gravity.shape != (3,) or not np.isfinite(gravity).all():
        raise ValueError(f"{owner}.gravity_m_s2 must be 3 finite numbers, got {gravity_m_s2!r}")
    pins = np.asarray(pin_ids, np.int64).reshape(-1)
    if len(pins) and (pins.min() < 0 or pins.max() >= len(x) or len(np.unique(pins)) != len(pins)):
        raise ValueError(f"{owner}.pin_ids must be distinct vertex indices in [0, {len(x) - 1}]")
    targets = x[pins] if pin_targets_m is None else np.asarray(pin_targets_m, np.float32)
    if targets.shape != (len(pins), 3) or not np.isfinite(targets).all():
        raise ValueError(f"{owner}.pin_targets_m must be finite with shape ({len(pins)}, 3), got {targets.shape}")
    edges = cloth_mesh.mesh_edges(tris)
    crossing = groups[edges[:, 0]] != groups[edges[:, 1]]
    if crossing.any():
        i, j = edges[np.argmax(crossing)]
        raise ValueError(f"{owner}.vertex_group: edge ({i}, {j}) joins groups {groups[i]} and {groups[j]}; groups must "
                         "be disjoint meshes (give every vertex of one connected cloth the same group)")
    rest = np.linalg.norm(x[edges[:, 0]].astype(np.float64) - x[edges[:, 1]], axis=1)
    min_edge = float(rest.min())
    if thickness_m >= 0.5 * min_edge and self_collision:
        raise ValueError(f"{owner}.thickness_m = {thickness_m} must be below half the shortest edge ({min_edge:.4g} m) "
                         "with self_collision: neighbouring vertices would start in contact")
    stencils, bend_rest = cloth_mesh.bending_stencils(x, tris)
    if bending not in ("auto", "dihedral"):
        raise ValueError(f"{owner}: bending must be 'auto' or 'dihedral', got {bending!r}")
    flat = (np.abs(bend_rest) < FLAT_REST_RAD) & (bending == "auto")
    coeff = cloth_mesh.isometric_bending_coefficients(x, stencils[flat])
    edges, edge_offsets, rest, edge_group = _sorted_by_color(edges, len(x), rest.astype(np.float32),
                                                             groups[edges[:, 0]])
    flat_st, flat_offsets, coeff, flat_group = _sorted_by_color(stencils[flat], len(x), coeff,
                                                                groups[stencils[flat][:, 2]])
    stencils, bend_offsets, bend_rest, bend_group = _sorted_by_color(stencils[~flat], len(x), bend_rest[~flat],
                                                                     groups[stencils[~flat][:, 2]])
    mass = cloth_mesh.vertex_masses(x, tris, areal_density_kg_m2)

    anchor = np.full(len(x), -1, np.int32)
    distance = np.zeros(len(x), np.float32)
    if len(pins):
        dist, src = cloth_mesh.geodesic_distances(x.astype(np.float64), edges, pins)
        reach = np.isfinite(dist)
        if attachments:
            anchor = np.where(reach, src, -1).astype(np.int32)
            anchor[pins] = -1
            distance = np.where(reach, dist * (1.0 + attachment_slack), 0.0).astype(np.float32)
        diameter = int(np.ceil(np.max(dist[reach]) / np.mean(rest)))
    else:
        span = float(np.ptp(x, axis=0).max())
        diameter = int(np.ceil(span / float(np.mean(rest))))

    wind = wind or WindField()
    if wind.speed_m_s > 0 and not ((drag_normal > 0 or drag_tangent > 0 or lift > 0) and air_density_kg_m3 > 0):
        raise ValueError(f"{owner}: wind {wind.velocity_m_s} m/s has no effect with air_density_kg_m3, drag_normal, "
                         "drag_tangent and lift all 0: give the air a density and a drag or lift coefficient")
    colliders = tuple(colliders)
    for c in colliders:
        if not isinstance(getattr(c, "shape", None), Shape):
            raise ValueError(f"cloth colliders must have a geometry Shape `shape` (StaticCollider), got {c!r}")
    planes = tuple((tuple(float(v) for v in c.shape.normal), float(c.shape.offset), float(c.friction))
                   for c in colliders if isinstance(c.shape, HalfSpace))
    margin = 4 * float(collider_dx_m) + thickness_m
    origin, grid_shape, block_index, sdf, normal, col_mu = _collider_grid(colliders, float(collider_dx_m), margin)
    return ClothModel(
        rest_positions_m=x, triangles=tris, vertex_mass_kg=mass.astype(np.float32),
        areal_density_kg_m2=float(areal_density_kg_m2), edges=edges, edge_rest_m=rest,
        bend_stencils=stencils, bend_rest_rad=bend_rest, flat_stencils=flat_st, flat_coeff=coeff,
        pin_ids=pins.astype(np.int32),
        pin_targets_m=targets.astype(np.float32), stretch_stiffness_n=stretch_stiffness_n,
        bend_stiffness_nm=bend_stiffness_nm, stretch_damping_ratio=float(stretch_damping_ratio),
        bend_damping_ratio=float(bend_damping_ratio), thickness_m=float(thickness_m), friction=float(friction),
        gravity_m_s2=gravity, wind=wind, air_density_kg_m3=float(air_density_kg_m3),
        drag_normal=float(drag_normal), drag_tangent=float(drag_tangent), lift=float(lift),
        self_collision=bool(self_collision), attachments=bool(attachments and len(pins) > 0),
        lra_anchor=anchor, lra_distance_m=distance, ground_planes=planes, collider_origin_m=origin,
        collider_dx_m=float(collider_dx_m), collider_grid_shape=grid_shape, collider_block_index=block_index,
        collider_sdf_m=sdf, collider_normal=normal,
        collider_friction=col_mu, edge_color_offsets=edge_offsets, bend_color_offsets=bend_offsets,
        flat_color_offsets=flat_offsets,
        diameter_edges=max(diameter, 1), vertex_group=groups, n_groups=n_groups, edge_group=edge_group,
        bend_group=bend_group, flat_group=flat_group, **_pack_rigid(rigid_colliders, float(thickness_m)),
    )


@dataclass(frozen=True)
class ClothFrameStats:
    """Telemetry of one `XPBDClothSolver.advance` call (one frame)."""

    substeps: int
    dt_s: float
    limiting_term: str  # "min_substeps", "motion", "wind" (the rule's term) or "given" (advance(substeps=...))
    mean_strain: float  # mean |l - L| / L over edges at the frame's end
    max_strain: float
    max_speed_m_s: float
    kinetic_energy_j: float
    momentum_kg_m_s: tuple[float, float, float]
    mass_kg: float
    self_contact_pairs: int  # candidate vertex-triangle pairs of the last search
    collider_contacts: int  # vertices within thickness of a collider at the frame's end
    rigid_contacts: int = 0  # vertices a rigid body pushed in the frame's last substep


def _has_air(m: ClothModel) -> bool:
    return (m.drag_normal > 0 or m.drag_tangent > 0 or m.lift > 0) and m.air_density_kg_m3 > 0


def _has_damping(m: ClothModel) -> bool:
    return m.stretch_damping_ratio > 0 or m.bend_damping_ratio > 0


@ti.func
def _friction(x, xp, n, push, mu):
    """Position-based Coulomb friction: x after removing (static) or shortening (kinetic) its
    tangential motion x - xp by mu times the normal push."""
    dx = x - xp
    dt_ = dx - dx.dot(n) * n
    length = dt_.norm()
    limit = mu * push
    out = x - dt_
    if length > limit:
        out = x - dt_ * (limit / length)
    return out


@ti.data_oriented
class XPBDClothSolver:
    """XPBD cloth state on Taichi fields and the kernels that advance it (see module docstring).

    `advance(frame_dt)` runs one frame; `get_state` / `set_state` copy the dynamic state (a
    continued run is bitwise identical); positions and velocities are in the model's vertex order.
    """

    def __init__(self, model: ClothModel, *, iterations: int = 1, min_substeps: int | None = None,
                 cfl: float = 0.5, max_substeps_per_frame: int = 2000, max_speed_m_s: float = 500.0,
                 parallel: bool = False):
        if int(iterations) < 1 or int(iterations) > 16:
            raise ValueError(f"iterations must be in [1, 16], got {iterations}")
        if not 0.0 < cfl <= 1.0:
            raise ValueError(f"cfl must be in (0, 1], got {cfl}")
        self.model = model
        self.iterations = int(iterations)
        self.min_substeps = max(4, math.ceil(2 * model.diameter_edges / self.iterations)) if min_substeps is None \
            else int(min_substeps)
        if self.min_substeps < 1:
            raise ValueError(f"min_substeps must be >= 1, got {min_substeps}")
        self.cfl = float(cfl)
        self.max_substeps_per_frame = int(max_substeps_per_frame)
        self.max_speed_m_s = float(max_speed_m_s)
        m = model
        n, n_e, n_b, n_t = m.n_vertices, len(m.edges), len(m.bend_stencils), len(m.triangles)
        n_f = len(m.flat_stencils)
        self.n_flat = n_f
        self.n = n
        self.n_tri, self.n_edges, self.n_bend, self.n_pins = n_t, n_e, n_b, len(m.pin_ids)
        self.parallel = bool(parallel)
        eo, bo = m.edge_color_offsets, m.bend_color_offsets
        self._edge_ranges = [(eo[c], eo[c + 1]) for c in range(len(eo) - 1)]
        self._bend_ranges = [(bo[c], bo[c + 1]) for c in range(len(bo) - 1)]
        fo = m.flat_color_offsets
        self._flat_ranges = [(fo[c], fo[c + 1]) for c in range(len(fo) - 1)]
        self.has_air = _has_air(m)  # wind and air drag; wind velocity and coefficients stay runtime values
        self.has_grid = m.collider_sdf_m is not None
        self.has_damping = _has_damping(m)
        self.has_lra = m.attachments
        self.has_pins = len(m.pin_ids) > 0
        self.self_collision = m.self_collision
        self.n_rigid = m.n_rigid
        self.has_rigid = self.n_rigid > 0

        self.x = ti.Vector.field(3, ti.f32, n)
        self.v = ti.Vector.field(3, ti.f32, n)
        self.xp = ti.Vector.field(3, ti.f32, n)
        self.w = ti.field(ti.f32, n)
        self.e_ij = ti.Vector.field(2, ti.i32, max(n_e, 1))
        self.e_rest = ti.field(ti.f32, max(n_e, 1))
        self.b_ids = ti.Vector.field(4, ti.i32, max(n_b, 1))
        self.b_rest = ti.field(ti.f32, max(n_b, 1))
        self.f_ids = ti.Vector.field(4, ti.i32, max(n_f, 1))
        self.f_coeff = ti.Vector.field(4, ti.f32, max(n_f, 1))
        # per-group compliance: constraint k uses s_alpha[e_grp[k]] (set per frame, no recompilation)
        self.e_grp = ti.field(ti.i32, max(n_e, 1))
        self.b_grp = ti.field(ti.i32, max(n_b, 1))
        self.f_grp = ti.field(ti.i32, max(n_f, 1))
        self.s_alpha = ti.field(ti.f32, m.n_groups)  # 1 / (k_s dt^2) per group (times L per edge)
        self.b_alpha = ti.field(ti.f32, m.n_groups)  # 1 / (k_b dt^2) per group
        self._alpha_key = None
        if self.iterations > 1:
            self.e_lambda = ti.field(ti.f32, max(n_e, 1))
            self.b_lambda = ti.field(ti.f32, max(n_b, 1))
            self.f_lambda = ti.Vector.field(3, ti.f32, max(n_f, 1))
        n_p = max(len(m.pin_ids), 1)
        self.pin_id = ti.field(ti.i32, n_p)
        self.pin_from = ti.Vector.field(3, ti.f32, n_p)
        self.pin_to = ti.Vector.field(3, ti.f32, n_p)
        self.lra_anchor = ti.field(ti.i32, n)
        self.lra_dist = ti.field(ti.f32, n)
        self.tri = ti.Vector.field(3, ti.i32, n_t)
        self.tri_force = ti.Vector.field(3, ti.f32, n_t)
        # vertex -> incident triangles (CSR, fixed order) for the wind force gather
        vt_order = np.argsort(m.triangles.ravel(), kind="stable")
        self.vt_start = ti.field(ti.i32, n + 1)
        self.vt_list = ti.field(ti.i32, 3 * n_t)
        self._vt_start_np = np.searchsorted(m.triangles.ravel()[vt_order], np.arange(n + 1)).astype(np.int32)
        self._vt_list_np = (vt_order // 3).astype(np.int32)
        self.wind_u = ti.Vector.field(3, ti.f32, ())
        self.wind_modes = ti.Vector.field(8, ti.f32, WIND_MODES)
        self.grid_shape = tuple(int(s) for s in m.collider_grid_shape) if self.has_grid else (1, 1, 1)
        pool = m.collider_sdf_m.shape if self.has_grid else (1, 1, 1, 1)
        self.col_block_edge = int(pool[1])  # COLLIDER_BLOCK when the model was made
        self.col_block = ti.field(ti.i32, m.collider_block_index.shape if self.has_grid else (1, 1, 1))
        self.col_sdf = ti.field(ti.f32, pool)
        self.col_n = ti.Vector.field(3, ti.f32, pool)
        self.col_mu = ti.field(ti.f32, pool)
        self.col_origin = ti.Vector.field(3, ti.f32, ())
        self.gravity = ti.Vector.field(3, ti.f32, ())
        self.params = ti.Vector.field(8, ti.f32, ())  # runtime constants, see `_upload_physics`
        self.contact_count = ti.field(ti.i32, ())
        self.rigid_contact_count = ti.field(ti.i32, ())
        # self-contact pairs (vertex, triangle, side) and their per-vertex CSR, rebuilt every frame
        cap = MAX_CONTACTS_PER_VERTEX * n if self.self_collision else 1
        self.sc_capacity = cap
        self.sc_pair = ti.Vector.field(2, ti.i32, cap)  # (vertex, triangle)
        self.sc_corr = ti.Vector.field(3, ti.f32, (cap, 4))
        self.sc_dv = ti.Vector.field(3, ti.f32, (cap, 4))
        n_sc = n if self.self_collision else 1
        self.x_sc = ti.Vector.field(3, ti.f32, n_sc)  # this substep's contact push (kept out of v)
        self.v_sc = ti.Vector.field(3, ti.f32, n_sc)  # ... and the velocity change it is allowed
        self.sc_hit = ti.field(ti.i32, cap)
        self.sc_start = ti.field(ti.i32, n + 1)
        self.sc_list = ti.field(ti.i32, 4 * cap)
        self.n_pairs = ti.field(ti.i32, ())
        if self.self_collision:
            self._adjacency_keys = self._vertex_adjacency_keys()
        # moving rigid bodies: packed body-frame sdf grids, this substep's poses, the contact record
        n_r = max(self.n_rigid, 1)
        self.rigid_sdf = ti.field(ti.f32, len(m.rigid_sdf_m))
        self.rigid_nrm = ti.Vector.field(3, ti.f32, len(m.rigid_sdf_m))
        self.rigid_off = ti.field(ti.i32, n_r)
        self.rigid_shape = ti.Vector.field(3, ti.i32, n_r)
        self.rigid_origin = ti.Vector.field(3, ti.f32, n_r)
        self.rigid_dx = ti.field(ti.f32, n_r)
        self.rigid_mu = ti.field(ti.f32, n_r)
        self.rigid_p = ti.Vector.field(3, ti.f32, n_r)  # COM position
        self.rigid_rot = ti.Matrix.field(3, 3, ti.f32, n_r)  # body -> world
        self.rigid_v = ti.Vector.field(3, ti.f32, n_r)
        self.rigid_w = ti.Vector.field(3, ti.f32, n_r)
        n_rc = n if self.has_rigid else 1
        self.rc_dx = ti.Vector.field(3, ti.f32, (n_rc, n_r))  # displacement of vertex i by body b's contact
        self.rc_hit = ti.field(ti.i32, (n_rc, n_r))
        self.mass = ti.field(ti.f32, n)
        self.rigid_wrench = ti.Vector.field(6, ti.f64, n_r)  # force + torque on each body, last substep
        self._rigid_state = np.zeros((self.n_rigid, 13), np.float64)  # poses (7) + velocities (6)
        self._rigid_surface_speed = 0.0
        self._frame = None
        self._upload_static()
        self.time_s = 0.0
        self.n_pairs_host = 0
        self.reset()

    # ------------------------------------------------------------------ host-side API
    def _vertex_adjacency_keys(self) -> np.ndarray:
        """Sorted keys v * V + u of vertex pairs that are equal or share an edge (no self-contact)."""
        e = self.model.edges.astype(np.int64)
        ids = np.arange(self.n, dtype=np.int64)
        return np.unique(np.concatenate([e[:, 0] * self.n + e[:, 1], e[:, 1] * self.n + e[:, 0], ids * self.n + ids]))

    def _upload_static(self) -> None:
        m = self.model
        w = np.where(m.vertex_mass_kg > 0, 1.0 / np.maximum(m.vertex_mass_kg, 1e-30), 0.0).astype(np.float32)
        w[m.pin_ids] = 0.0
        self.w.from_numpy(w)
        self.mass.from_numpy(m.vertex_mass_kg)
        if len(m.edges):
            self.e_ij.from_numpy(m.edges)
            self.e_rest.from_numpy(m.edge_rest_m)
            self.e_grp.from_numpy(m.edge_group)
        if len(m.bend_stencils):
            self.b_ids.from_numpy(m.bend_stencils)
            self.b_rest.from_numpy(m.bend_rest_rad)
            self.b_grp.from_numpy(m.bend_group)
        if len(m.flat_stencils):
            self.f_ids.from_numpy(m.flat_stencils)
            self.f_coeff.from_numpy(m.flat_coeff)
            self.f_grp.from_numpy(m.flat_group)
        if self.has_rigid:
            self.rigid_sdf.from_numpy(m.rigid_sdf_m)
            self.rigid_nrm.from_numpy(m.rigid_normal)
            self.rigid_off.from_numpy(m.rigid_sdf_offset)
            self.rigid_shape.from_numpy(m.rigid_sdf_shape)
            self.rigid_origin.from_numpy(m.rigid_sdf_origin_m)
            self.rigid_dx.from_numpy(m.rigid_sdf_dx_m)
            self.rigid_mu.from_numpy(m.rigid_friction)
            rest = np.zeros((self.n_rigid, 13))
            rest[:, 3] = 1.0  # until set_rigid_state: every body at the origin (its grid frame), at rest
            self._upload_rigid(rest)
        if self.has_pins:
            self.pin_id.from_numpy(m.pin_ids)
        self.lra_anchor.from_numpy(m.lra_anchor)
        self.lra_dist.from_numpy(m.lra_distance_m)
        self.tri.from_numpy(m.triangles)
        self.vt_start.from_numpy(self._vt_start_np)
        self.vt_list.from_numpy(self._vt_list_np)
        self._upload_physics()
        if self.has_grid:
            self.col_block.from_numpy(m.collider_block_index)
            self.col_sdf.from_numpy(m.collider_sdf_m)
            self.col_n.from_numpy(m.collider_normal)
            self.col_mu.from_numpy(m.collider_friction)
            self.col_origin[None] = m.collider_origin_m.tolist()
        self._mass64 = m.vertex_mass_kg.astype(np.float64)
        self._tri_area_max = float(cloth_mesh.triangle_areas(m.rest_positions_m, m.triangles).max())

    def _upload_physics(self) -> None:
        m = self.model
        self.wind_u[None] = m.wind.velocity_m_s
        self.wind_modes.from_numpy(m.wind.modes())
        self.gravity[None] = m.gravity_m_s2.tolist()
        self.params[None] = [m.stretch_damping_ratio, m.bend_damping_ratio, m.air_density_kg_m3, m.drag_normal,
                             m.drag_tangent, m.lift, m.wind.gust_fraction, 0.0]

    def set_physics(self, **changes) -> None:
        """Change runtime constants without recompiling: any of `RUNTIME_PARAMETERS` (as in
        `make_cloth_model`; stiffness one number or one per vertex group). Turning damping or air
        forces on in a model built without them needs a new solver (they are compiled out); the
        error says so."""
        unknown = set(changes) - set(RUNTIME_PARAMETERS)
        if unknown:
            raise ValueError(f"set_physics cannot change {sorted(unknown)}; it changes {list(RUNTIME_PARAMETERS)}. "
                             "Build a new model with make_cloth_model for other changes")
        for name in ("stretch_stiffness_n", "bend_stiffness_nm"):
            if name in changes:
                changes[name] = _per_group("set_physics", name, changes[name], self.model.n_groups)
        for name in ("stretch_damping_ratio", "bend_damping_ratio", "air_density_kg_m3", "drag_normal",
                     "drag_tangent", "lift"):
            if name in changes:
                changes[name] = _positive("set_physics", name, changes[name], allow_zero=True)
        if "gravity_m_s2" in changes:
            g = np.asarray(changes["gravity_m_s2"], np.float32)
            if g.shape != (3,) or not np.isfinite(g).all():
                raise ValueError(f"set_physics: gravity_m_s2 must be 3 finite numbers, got {changes['gravity_m_s2']!r}")
            changes["gravity_m_s2"] = g
        if "wind" in changes and not isinstance(changes["wind"], WindField):
            raise ValueError(f"set_physics: wind must be a WindField, got {type(changes['wind']).__name__}")
        model = dataclasses.replace(self.model, **changes)
        if _has_damping(model) and not self.has_damping:
            raise ValueError("set_physics: this solver was built without damping (compiled out): build the model "
                             "with a damping ratio > 0 to vary it")
        if (_has_air(model) or model.wind.speed_m_s > 0) and not self.has_air:
            raise ValueError("set_physics: this solver was built without air forces (compiled out): build the model "
                             "with drag or lift > 0 to vary wind and air coefficients")
        self.model = model
        self._upload_physics()

    def reset(self, positions: np.ndarray | None = None, velocities: np.ndarray | None = None) -> None:
        """Back to the rest mesh (or the given (V, 3) state) at rest, pins at their model targets, t = 0."""
        m = self.model
        x = m.rest_positions_m if positions is None else np.asarray(positions, np.float32)
        v = np.zeros_like(x) if velocities is None else np.asarray(velocities, np.float32)
        for name, a in (("positions", x), ("velocities", v)):
            if a.shape != (self.n, 3) or not np.isfinite(a).all():
                raise ValueError(f"XPBDClothSolver.reset: {name} must be finite with shape ({self.n}, 3), "
                                 f"got {a.shape}")
        self.x.from_numpy(x)
        self.v.from_numpy(v)
        self._frame = None
        if self.has_pins:
            self.pin_from.from_numpy(m.pin_targets_m)
            self.pin_to.from_numpy(m.pin_targets_m)
        self.time_s = 0.0

    def set_pin_targets(self, targets_m: np.ndarray) -> None:
        """Where the pins are at the end of the next frame (P, 3); they move linearly during it."""
        t = np.asarray(targets_m, np.float32)
        if t.shape != (len(self.model.pin_ids), 3) or not np.isfinite(t).all():
            raise ValueError(f"pin targets must be finite with shape ({len(self.model.pin_ids)}, 3), got {t.shape}")
        if self.has_pins:
            self.pin_to.from_numpy(t)

    def positions(self) -> np.ndarray:
        """Vertex positions (V, 3) float32 in the model's (persistent) vertex order."""
        return self.x.to_numpy()

    def velocities(self) -> np.ndarray:
        """Vertex velocities (V, 3) float32 in vertex order."""
        return self.v.to_numpy()

    def get_state(self) -> dict[str, np.ndarray]:
        """A copy of the dynamic state (positions, velocities, pin targets, rigid poses, time)."""
        state = {"x": self.x.to_numpy(), "v": self.v.to_numpy(), "t": np.array(self.time_s)}
        if self.has_pins:
            state["pin_from"] = self.pin_from.to_numpy()
            state["pin_to"] = self.pin_to.to_numpy()
        if self.has_rigid:
            state["rigid"] = self._rigid_state.copy()
        return state

    def set_state(self, state: dict[str, np.ndarray]) -> None:
        """Restore a `get_state` copy; continuing from it reproduces the original run bitwise."""
        self.reset(state["x"], state["v"])
        if self.has_pins:
            self.pin_from.from_numpy(np.asarray(state["pin_from"], np.float32))
            self.pin_to.from_numpy(np.asarray(state["pin_to"], np.float32))
        if self.has_rigid:
            rigid = np.asarray(state["rigid"], np.float64)
            self.set_rigid_state(rigid[:, :7], rigid[:, 7:])
        self.time_s = float(state["t"])

    def set_rigid_state(self, poses, velocities) -> None:
        """The rigid bodies' poses (R, 7: COM xyz, quaternion w x y z) and world velocities (R, 6:
        COM linear, angular) for the next substep(s): the cloth collides with them there."""
        r = self.n_rigid
        pose = np.asarray(poses, np.float64)
        vel = np.asarray(velocities, np.float64)
        if pose.shape != (r, 7) or vel.shape != (r, 6) or not (np.isfinite(pose).all() and np.isfinite(vel).all()):
            raise ValueError(f"set_rigid_state: poses must be finite ({r}, 7) and velocities finite ({r}, 6) for the "
                             f"model's {r} rigid bodies, got {pose.shape} and {vel.shape}")
        if r == 0:
            return
        state = np.concatenate([pose, vel], axis=1)
        self._rigid_state = state
        self._upload_rigid(state)
        radius = self.model.rigid_bound_radius_m
        speed = np.linalg.norm(vel[:, :3], axis=1) + np.linalg.norm(vel[:, 3:], axis=1) * radius
        self._rigid_surface_speed = float(speed.max())

    def _upload_rigid(self, state: np.ndarray) -> None:
        rot = quaternion_matrices(state[:, 3:7])
        packed = np.concatenate([state[:, :3], rot.reshape(-1, 9), state[:, 7:]], axis=1).astype(np.float32)
        self._upload_rigid_kernel(packed)

    def rigid_contact_wrench(self) -> np.ndarray:
        """(R, 6) float64 force (N) and torque (N m, about each body's COM) the cloth exerted on each
        rigid body during the last substep: minus the contact impulse on the cloth over dt,
        summed over vertices in a fixed order (deterministic)."""
        if not self.has_rigid:
            return np.zeros((0, 6))
        return self.rigid_wrench.to_numpy()

    def substeps_for_frame(self, frame_dt: float) -> tuple[int, str]:
        """(substeps, limiting term) of the time-step rule (module docstring) for the next frame."""
        v = self.v.to_numpy()
        if not np.isfinite(v).all():
            raise DivergenceError("cloth vertex velocities are not finite")
        m = self.model
        vmax = float(np.sqrt((v.astype(np.float64) ** 2).sum(1).max()))
        wind = m.wind.peak_speed_m_s
        motion = vmax + float(np.linalg.norm(m.gravity_m_s2)) * frame_dt + wind + self._rigid_surface_speed
        candidates = {"min_substeps": self.min_substeps}
        if self.has_grid or m.ground_planes or self.self_collision or self.has_rigid:  # only contacts tunnel
            candidates["motion"] = math.ceil(frame_dt * motion / (self.cfl * m.thickness_m) - 1e-9)
        if self.has_air:
            coeff = 0.5 * m.air_density_kg_m3 * (m.drag_normal + m.drag_tangent + m.lift) * self._tri_area_max
            min_vertex_mass = float(m.vertex_mass_kg.min())
            tau = min_vertex_mass / max(coeff * (vmax + wind), 1e-30)
            candidates["wind"] = math.ceil(frame_dt / (self.cfl * tau) - 1e-9)
        term = max(candidates, key=candidates.get)
        n = max(1, candidates[term])
        if n > self.max_substeps_per_frame:
            raise SubstepLimitError(
                f"the cloth time-step rule needs {n} substeps per frame ({term}: max speed {vmax:.3g} m/s, "
                f"peak wind {wind:.3g} m/s, thickness {m.thickness_m:.3g} m), more than "
                f"max_substeps_per_frame={self.max_substeps_per_frame}: lower the wind or speeds, thicken the "
                "cloth, or raise max_substeps_per_frame", term)
        return n, term

    def advance(self, frame_dt: float, substeps: int | None = None) -> ClothFrameStats:
        """Advance one frame of `frame_dt` seconds in equal substeps (the time-step rule's count
        unless `substeps` is given); pins move to the targets of `set_pin_targets`."""
        if not (math.isfinite(frame_dt) and frame_dt > 0):
            raise ValueError(f"frame_dt must be a finite number > 0 seconds, got {frame_dt!r}")
        if substeps is None:
            n_sub, term = self.substeps_for_frame(frame_dt)
        else:
            n_sub, term = int(substeps), "given"
        self.begin_frame(frame_dt, n_sub, term)
        for s in range(n_sub):
            self.substep(s)
        return self.end_frame()

    def begin_frame(self, frame_dt: float, n_substeps: int, term: str = "given") -> None:
        """Start a frame of `frame_dt` s in `n_substeps` equal substeps (`term`: the time-step rule's
        limiting term, for the stats); then call `substep(0)` .. `substep(n - 1)` and `end_frame()`.
        A coupled solver steps in between (e.g. `set_rigid_state` before each substep)."""
        if not (math.isfinite(frame_dt) and frame_dt > 0):
            raise ValueError(f"frame_dt must be a finite number > 0 seconds, got {frame_dt!r}")
        if int(n_substeps) != n_substeps or n_substeps < 1:
            raise ValueError(f"n_substeps must be an integer >= 1, got {n_substeps!r}")
        if self._frame is not None:
            raise RuntimeError("begin_frame called inside a frame: finish it with end_frame() first")
        n_sub = int(n_substeps)
        dt = frame_dt / n_sub
        self._set_compliance(dt)
        interval, margin = self._contact_interval(frame_dt, n_sub) if self.self_collision else (n_sub, 0.0)
        self._frame = dict(frame_dt=frame_dt, n=n_sub, dt=dt, term=term, interval=interval, margin=margin,
                           t0=self.time_s, next=0)

    def substep(self, index: int) -> None:
        """Substep `index` (0, 1, ... in order) of the frame begun by `begin_frame`."""
        f = self._frame
        if f is None or index != f["next"]:
            expected = "begin_frame first" if f is None else f"substep {f['next']} next"
            raise RuntimeError(f"substep({index}) out of order: call {expected}")
        if self.self_collision and index % f["interval"] == 0:
            self._find_self_contacts(f["margin"])
        self._substep(f["dt"], (index + 1) / f["n"], f["t0"] + index * f["dt"])
        f["next"] = index + 1

    def end_frame(self) -> ClothFrameStats:
        """Finish the frame after its last substep: pins reach their targets; the frame's stats."""
        f = self._frame
        if f is None or f["next"] != f["n"]:
            raise RuntimeError("end_frame before the frame's last substep (or without begin_frame)")
        self._frame = None
        if self.has_pins:
            self.pin_from.copy_from(self.pin_to)
        self.time_s = f["t0"] + f["frame_dt"]
        return self._stats(f["n"], f["dt"], f["term"])

    def _set_compliance(self, dt: float) -> None:
        """Upload alpha~ = 1 / (k dt^2) per group (float32, as the kernels read it) if dt or k changed."""
        stretch, bend = self.model.group_stiffness()
        key = (dt, tuple(stretch), tuple(bend))
        if key != self._alpha_key:
            self.s_alpha.from_numpy((1.0 / (stretch * dt * dt)).astype(np.float32))
            self.b_alpha.from_numpy((1.0 / (bend * dt * dt)).astype(np.float32))
            self._alpha_key = key

    def _substep(self, dt: float, pin_frac: float, t: float) -> None:
        if not self.parallel:
            self._substep_serial(dt, pin_frac, t)
            return
        self._predict(dt, pin_frac, t)
        for _ in range(self.iterations):
            for lo, hi in self._edge_ranges:  # one launch per colour: its constraints share no vertex
                self._project(lo, hi, 0, 0, 0, 0)
            for lo, hi in self._flat_ranges:
                self._project(0, 0, lo, hi, 0, 0)
            for lo, hi in self._bend_ranges:
                self._project(0, 0, 0, 0, lo, hi)
            if self.has_lra:
                self._attach()
        self._finish(dt)

    def _contact_interval(self, frame_dt: float, n_sub: int) -> tuple[int, float]:
        """(substeps between self-contact pair searches, search margin m): pairs are searched again
        before any vertex can have moved m / 2 towards a triangle, m half the mean edge length."""
        m = self.model
        v = self.v.to_numpy().astype(np.float64)
        bound = float(np.sqrt((v * v).sum(1).max())) + float(np.linalg.norm(m.gravity_m_s2)) * frame_dt
        bound += m.wind.peak_speed_m_s if self.has_air else 0.0
        margin = 0.5 * float(m.edge_rest_m.mean())
        step = 2.0 * bound * frame_dt / n_sub
        interval = n_sub if step <= 0.0 else int(min(n_sub, max(1, margin // step)))
        return interval, max(margin, step * interval)

    def _find_self_contacts(self, margin: float) -> None:
        """Candidate (vertex, triangle) pairs within the triangle's size + thickness + `margin`,
        excluding each triangle's own vertices and their neighbours (sorted: deterministic)."""
        m = self.model
        x = self.x.to_numpy().astype(np.float64)
        tris = m.triangles
        centroid = x[tris].mean(axis=1)
        tri_radius = float(np.linalg.norm(x[tris] - centroid[:, None, :], axis=2).max())
        radius = tri_radius + m.thickness_m + margin
        pairs = cKDTree(x).sparse_distance_matrix(cKDTree(centroid), radius, output_type="ndarray")
        vert = pairs["i"].astype(np.int64)
        tri_id = pairs["j"].astype(np.int64)
        t = tris[tri_id]
        near = np.zeros(len(vert), bool)
        keys = self._adjacency_keys
        for corner in range(3):
            query = vert * self.n + t[:, corner]
            found = np.searchsorted(keys, query)
            near |= keys[np.minimum(found, len(keys) - 1)] == query
        vert, tri_id, t = vert[~near], tri_id[~near], t[~near]
        order = np.lexsort((tri_id, vert))
        vert, tri_id, t = vert[order], tri_id[order], t[order]
        if len(vert) > self.sc_capacity:  # keep the closest pairs per the capacity (deterministic)
            d = np.linalg.norm(x[vert] - centroid[tri_id], axis=1)
            keep = np.sort(np.argsort(d, kind="stable")[: self.sc_capacity])
            vert, tri_id, t = vert[keep], tri_id[keep], t[keep]
        k = len(vert)
        self.n_pairs_host = k
        pair = np.zeros((self.sc_capacity, 2), np.int32)
        pair[:k, 0], pair[:k, 1] = vert, tri_id
        # per-vertex list of (pair * 4 + slot): slot 0 the vertex, 1-3 the triangle's corners
        owner = np.concatenate([vert, t[:, 0], t[:, 1], t[:, 2]])
        entry = np.concatenate([np.arange(k) * 4 + s for s in range(4)])
        o = np.lexsort((entry, owner))
        start = np.searchsorted(owner[o], np.arange(self.n + 1)).astype(np.int32)
        lst = np.zeros(4 * self.sc_capacity, np.int32)
        lst[: 4 * k] = entry[o]
        self._upload_pairs(k, pair, start, lst)

    def _stats(self, n_sub: int, dt: float, term: str) -> ClothFrameStats:
        x = self.x.to_numpy().astype(np.float64)
        v = self.v.to_numpy().astype(np.float64)
        if not (np.isfinite(x).all() and np.isfinite(v).all()):
            bad = int((~np.isfinite(x).all(1) | ~np.isfinite(v).all(1)).sum())
            raise DivergenceError(f"{bad} cloth vertices became non-finite (t = {self.time_s:.4g} s, {n_sub} substeps "
                                  "of the frame): raise substeps or lower wind / speeds")
        speed = np.sqrt((v * v).sum(1))
        if speed.max() > self.max_speed_m_s:
            raise DivergenceError(
                f"a cloth vertex moves at {speed.max():.3g} m/s > max_speed_m_s={self.max_speed_m_s} "
                f"(t = {self.time_s:.4g} s): the cloth diverged; raise substeps or lower wind / speeds")
        e = self.model.edges
        strain = np.abs(np.linalg.norm(x[e[:, 0]] - x[e[:, 1]], axis=1) / self.model.edge_rest_m - 1.0)
        m = self._mass64
        contacts, rigid_contacts = self._count_collider_contacts()
        return ClothFrameStats(
            substeps=n_sub, dt_s=dt, limiting_term=term,
            mean_strain=float(strain.mean()), max_strain=float(strain.max()), max_speed_m_s=float(speed.max()),
            kinetic_energy_j=float(0.5 * (m * speed * speed).sum()),
            momentum_kg_m_s=tuple(float(c) for c in (m[:, None] * v).sum(0)),
            mass_kg=float(m.sum()), self_contact_pairs=int(self.n_pairs_host),
            collider_contacts=contacts, rigid_contacts=rigid_contacts,
        )

    def _count_collider_contacts(self) -> tuple[int, int]:
        """(static collider contacts at the frame's end, vertices in rigid contact in its last substep)."""
        if not (self.has_grid or self.model.ground_planes or self.has_rigid):
            return 0, 0
        self._contacts()
        return int(self.contact_count[None]), int(self.rigid_contact_count[None])

    # ------------------------------------------------------------------ kernels
    @ti.kernel
    def _upload_pairs(self, k: ti.i32, pair: ti.types.ndarray(dtype=ti.i32, ndim=2),
                      start: ti.types.ndarray(dtype=ti.i32, ndim=1), lst: ti.types.ndarray(dtype=ti.i32, ndim=1)):
        self.n_pairs[None] = k
        for p in range(k):
            self.sc_pair[p] = ti.Vector([pair[p, 0], pair[p, 1]])
        for i in range(self.n + 1):
            self.sc_start[i] = start[i]
        for j in range(4 * k):
            self.sc_list[j] = lst[j]

    @ti.func
    def _wind_at(self, c, t):
        u = self.wind_u[None]
        speed = u.norm()
        out = u
        if speed > 0.0:
            e_u = u / speed
            e_perp = ti.Vector([-e_u[2], 0.0, e_u[0]])
            along = 0.0
            across = 0.0
            for k in ti.static(range(WIND_MODES)):
                md = self.wind_modes[k]
                s = ti.sin(2.0 * math.pi * md[2] * t - (c[0] * md[3] + c[2] * md[4]) + md[5])
                along += md[0] * s
                across += md[1] * s
            g = self.params[None][6]
            out = u + speed * g * (along * e_u + across * e_perp)
        return out

    @ti.func
    def _aero_force(self, t_id, t):
        i, j, k = self.tri[t_id][0], self.tri[t_id][1], self.tri[t_id][2]
        a, b, c = self.x[i], self.x[j], self.x[k]
        cr = (b - a).cross(c - a)
        area2 = cr.norm()
        f = ti.Vector([0.0, 0.0, 0.0])
        if area2 > 1e-20:
            n = cr / area2
            area = 0.5 * area2
            r = (self.v[i] + self.v[j] + self.v[k]) / 3.0
            r -= self._wind_at((a + b + c) / 3.0, t)
            rn = r.dot(n)
            rt = r - rn * n
            prm = self.params[None]
            q = 0.5 * prm[2] * area
            f = -q * prm[3] * ti.abs(rn) * rn * n - q * prm[4] * rt.norm() * rt
            if prm[5] > 0.0:
                r2 = r.dot(r)
                if r2 > 1e-12:
                    r_hat = r / ti.sqrt(r2)
                    sin_a = ti.abs(r_hat.dot(n))
                    cos_a = ti.sqrt(ti.max(0.0, 1.0 - sin_a * sin_a))
                    nf = n if rn > 0.0 else -n  # windward face normal
                    perp = nf - nf.dot(r_hat) * r_hat
                    pl = perp.norm()
                    if pl > 1e-6:
                        f += -q * prm[5] * r2 * 2.0 * sin_a * cos_a * (perp / pl)
        return f

    @ti.func
    def _project_edge(self, k, lam_on: ti.template()):
        """Stretch: C = l - L with the edge's spring compliance alpha~ L (alpha~ = 1 / (k_s dt^2),
        k_s its group's)."""
        alpha = self.s_alpha[self.e_grp[k]]
        ij = self.e_ij[k]
        i, j = ij[0], ij[1]
        wi, wj = self.w[i], self.w[j]
        wsum = wi + wj
        if wsum > 0.0:
            rest = self.e_rest[k]
            alpha_e = alpha * rest
            d = self.x[i] - self.x[j]
            l2 = d.dot(d)
            if l2 > 1e-24:
                inv_l = ti.rsqrt(l2)
                num = rest - l2 * inv_l  # -C
                lam = 0.0
                if ti.static(lam_on):
                    lam = self.e_lambda[k]
                    num -= alpha_e * lam
                den = wsum + alpha_e
                if ti.static(self.has_damping):
                    gamma = 2.0 * self.params[None][0] * ti.sqrt(alpha_e / wsum)  # 2 zeta / (omega dt)
                    rel = (self.x[i] - self.xp[i]) - (self.x[j] - self.xp[j])
                    num -= gamma * inv_l * d.dot(rel)
                    den += gamma * wsum
                dl = num / den
                if ti.static(lam_on):
                    self.e_lambda[k] = lam + dl
                corr = (dl * inv_l) * d
                self.x[i] += wi * corr
                self.x[j] -= wj * corr

    @ti.func
    def _project_flat(self, k, lam_on: ti.template()):
        """Isometric bending of a flat-rest stencil: vector C = sum_i K_i x_i, constant gradients K_i I."""
        alpha = self.b_alpha[self.f_grp[k]]
        ids = self.f_ids[k]
        c4 = self.f_coeff[k]
        w1, w2, w3, w4 = self.w[ids[0]], self.w[ids[1]], self.w[ids[2]], self.w[ids[3]]
        g2 = w1 * c4[0] * c4[0] + w2 * c4[1] * c4[1] + w3 * c4[2] * c4[2] + w4 * c4[3] * c4[3]
        if g2 > 0.0:
            x1, x2, x3, x4 = self.x[ids[0]], self.x[ids[1]], self.x[ids[2]], self.x[ids[3]]
            num = -(c4[0] * x1 + c4[1] * x2 + c4[2] * x3 + c4[3] * x4)
            lam = ti.Vector([0.0, 0.0, 0.0])
            if ti.static(lam_on):
                lam = self.f_lambda[k]
                num -= alpha * lam
            den = g2 + alpha
            if ti.static(self.has_damping):
                gamma = 2.0 * self.params[None][1] * ti.sqrt(alpha / g2)
                rel = (c4[0] * (x1 - self.xp[ids[0]]) + c4[1] * (x2 - self.xp[ids[1]])
                       + c4[2] * (x3 - self.xp[ids[2]]) + c4[3] * (x4 - self.xp[ids[3]]))
                num -= gamma * rel
                den += gamma * g2
            dl = num / den
            if ti.static(lam_on):
                self.f_lambda[k] = lam + dl
            self.x[ids[0]] = x1 + (w1 * c4[0]) * dl
            self.x[ids[1]] = x2 + (w2 * c4[1]) * dl
            self.x[ids[2]] = x3 + (w3 * c4[2]) * dl
            self.x[ids[3]] = x4 + (w4 * c4[3]) * dl

    @ti.func
    def _project_bend(self, k, lam_on: ti.template()):
        alpha = self.b_alpha[self.b_grp[k]]
        ids = self.b_ids[k]
        w1, w2, w3, w4 = self.w[ids[0]], self.w[ids[1]], self.w[ids[2]], self.w[ids[3]]
        if w1 + w2 + w3 + w4 > 0.0:
            x1, x2, x3, x4 = self.x[ids[0]], self.x[ids[1]], self.x[ids[2]], self.x[ids[3]]
            n1 = (x3 - x1).cross(x4 - x1)
            n2 = (x4 - x2).cross(x3 - x2)
            e = x4 - x3
            l1, l2, ee = n1.dot(n1), n2.dot(n2), e.dot(e)
            if l1 > 1e-24 and l2 > 1e-24 and ee > 1e-24:
                inv_le = ti.rsqrt(ee)
                le = ee * inv_le
                e_hat = e * inv_le
                theta = ti.atan2(n2.cross(n1).dot(e), n1.dot(n2) * le)
                c = theta - self.b_rest[k]
                if c > math.pi:
                    c -= 2.0 * math.pi
                elif c < -math.pi:
                    c += 2.0 * math.pi
                n1s = n1 * (1.0 / l1)
                n2s = n2 * (1.0 / l2)
                d1 = n1s * le
                d2 = n2s * le
                d3 = n1s * (x1 - x4).dot(e_hat) + n2s * (x2 - x4).dot(e_hat)
                d4 = n1s * (x3 - x1).dot(e_hat) + n2s * (x3 - x2).dot(e_hat)
                g2 = w1 * d1.dot(d1) + w2 * d2.dot(d2) + w3 * d3.dot(d3) + w4 * d4.dot(d4)
                if g2 > 1e-20:
                    num = -c
                    lam = 0.0
                    if ti.static(lam_on):
                        lam = self.b_lambda[k]
                        num -= alpha * lam
                    den = g2 + alpha
                    if ti.static(self.has_damping):
                        gamma = 2.0 * self.params[None][1] / ti.sqrt(g2 / alpha)
                        rel = (d1.dot(x1 - self.xp[ids[0]]) + d2.dot(x2 - self.xp[ids[1]])
                               + d3.dot(x3 - self.xp[ids[2]]) + d4.dot(x4 - self.xp[ids[3]]))
                        num -= gamma * rel
                        den += gamma * g2
                    dl = num / den
                    if ti.static(lam_on):
                        self.b_lambda[k] = lam + dl
                    self.x[ids[0]] += w1 * dl * d1
                    self.x[ids[1]] += w2 * dl * d2
                    self.x[ids[2]] += w3 * dl * d3
                    self.x[ids[3]] += w4 * dl * d4

    @ti.func
    def _grid_node(self, node):
        """(pool block, index inside it) of a collider-grid node (`_collider_blocks`)."""
        b = ti.static(self.col_block_edge)
        block = node // b
        return self.col_block[block], node - block * b

    @ti.func
    def _sample_grid(self, p):
        """(signed distance, unit normal, friction) of the collider grid at p; far outside the grid."""
        sdf = FAR_SDF_M
        nrm = ti.Vector([0.0, 0.0, 0.0])
        mu = 0.0
        if ti.static(self.has_grid):
            g = (p - self.col_origin[None]) / ti.static(self.model.collider_dx_m)
            base = ti.floor(g, ti.i32)
            inside = True
            for d in ti.static(range(3)):
                inside = inside and base[d] >= 0 and base[d] < ti.static(self.grid_shape[d] - 1)
            if inside:
                f = g - base
                sdf = 0.0
                for ox, oy, oz in ti.static(ti.ndrange(2, 2, 2)):
                    wgt = ((ox * f[0] + (1 - ox) * (1.0 - f[0])) * (oy * f[1] + (1 - oy) * (1.0 - f[1]))
                           * (oz * f[2] + (1 - oz) * (1.0 - f[2])))
                    blk, local = self._grid_node(base + ti.Vector([ox, oy, oz]))
                    sdf += wgt * self.col_sdf[blk, local[0], local[1], local[2]]
                    nrm += wgt * self.col_n[blk, local[0], local[1], local[2]]
                blk, local = self._grid_node(base + ti.cast(ti.round(f), ti.i32))
                mu = self.col_mu[blk, local[0], local[1], local[2]]
                ln = nrm.norm()
                if ln > 1e-9:
                    nrm /= ln
                else:
                    sdf = FAR_SDF_M
        return sdf, nrm, mu

    @ti.func
    def _sample_rigid(self, b, xb):
        """(signed distance, unit normal) of body b's body-frame grid at xb; far outside the grid."""
        sdf = FAR_SDF_M
        nrm = ti.Vector([0.0, 0.0, 0.0])
        g = (xb - self.rigid_origin[b]) / self.rigid_dx[b]
        base = ti.floor(g, ti.i32)
        shp = self.rigid_shape[b]
        inside = True
        for d in ti.static(range(3)):
            inside = inside and base[d] >= 0 and base[d] < shp[d] - 1
        if inside:
            f = g - base
            sdf = 0.0
            off = self.rigid_off[b]
            for ox, oy, oz in ti.static(ti.ndrange(2, 2, 2)):
                wgt = ((ox * f[0] + (1 - ox) * (1.0 - f[0])) * (oy * f[1] + (1 - oy) * (1.0 - f[1]))
                       * (oz * f[2] + (1 - oz) * (1.0 - f[2])))
                node = off + ((base[0] + ox) * shp[1] + base[1] + oy) * shp[2] + base[2] + oz
                sdf += wgt * self.rigid_sdf[node]
                nrm += wgt * self.rigid_nrm[node]
            ln = nrm.norm()
            if ln > 1e-9:
                nrm /= ln
            else:
                sdf = FAR_SDF_M
        return sdf, nrm

    @ti.func
    def _collide_vertex(self, i, dt):
        h = ti.static(self.model.thickness_m)
        x = self.x[i]
        xp = self.xp[i]
        for plane in ti.static(self.model.ground_planes):
            normal = ti.Vector(plane[0], ti.f32)
            depth = h - (normal.dot(x) - plane[1])
            if depth > 0.0:
                x += depth * normal
                x = _friction(x, xp, normal, depth, plane[2])
        if ti.static(self.has_grid):
            sdf, nrm, mu = self._sample_grid(x)
            depth = h - sdf
            if depth > 0.0:
                x += depth * nrm
                x = _friction(x, xp, nrm, depth, mu)
        if ti.static(self.has_rigid):
            for b in range(self.n_rigid):
                self.rc_hit[i, b] = 0
                p = self.rigid_p[b]
                rot = self.rigid_rot[b]
                sdf, nb = self._sample_rigid(b, rot.transpose() @ (x - p))
                depth = h - sdf
                if depth > 0.0:
                    nrm = rot @ nb
                    before = x
                    x += depth * nrm
                    # friction on the motion relative to the body's surface (v_b + w x r) over the substep
                    surface = (self.rigid_v[b] + self.rigid_w[b].cross(x - p)) * dt
                    x = _friction(x, xp + surface, nrm, depth, self.rigid_mu[b])
                    self.rc_dx[i, b] = x - before
                    self.rc_hit[i, b] = 1
        self.x[i] = x

    @ti.func
    def _self_contact_pair(self, p):
        h = ti.static(self.model.thickness_m)
        pr = self.sc_pair[p]
        vi = pr[0]
        t = self.tri[pr[1]]
        xv, xa, xb, xc = self.x[vi], self.x[t[0]], self.x[t[1]], self.x[t[2]]
        # the side the vertex was on at the substep's start (it moves < thickness / 2 a substep)
        pa = self.xp[t[0]]
        side = 1.0
        if (self.xp[t[1]] - pa).cross(self.xp[t[2]] - pa).dot(self.xp[vi] - pa) < 0.0:
            side = -1.0
        cr = (xb - xa).cross(xc - xa)
        a2 = cr.norm()
        hit = 0
        for s in ti.static(range(4)):
            self.sc_corr[p, s] = ti.Vector([0.0, 0.0, 0.0])
            self.sc_dv[p, s] = ti.Vector([0.0, 0.0, 0.0])
        if a2 > 1e-20:
            n = side * cr / a2
            dist = n.dot(xv - xa)
            if dist < h and dist > -h:
                # barycentrics of xv's projection on the triangle's plane
                q = xv - dist * n
                e0, e1, e2 = xb - xa, xc - xa, q - xa
                d00, d01, d11 = e0.dot(e0), e0.dot(e1), e1.dot(e1)
                d20, d21 = e2.dot(e0), e2.dot(e1)
                den = d00 * d11 - d01 * d01
                bv = (d11 * d20 - d01 * d21) / den
                bw = (d00 * d21 - d01 * d20) / den
                bu = 1.0 - bv - bw
                if bu >= -EDGE_TOLERANCE and bv >= -EDGE_TOLERANCE and bw >= -EDGE_TOLERANCE:
                    # a little past an edge still counts (a vertex over a boundary edge would slip
                    # between two triangles' tests); the weights are clamped into the triangle
                    bu, bv, bw = ti.max(bu, 0.0), ti.max(bv, 0.0), ti.max(bw, 0.0)
                    total = bu + bv + bw
                    bu, bv, bw = bu / total, bv / total, bw / total
                    wv, wa, wb, wc = self.w[vi], self.w[t[0]], self.w[t[1]], self.w[t[2]]
                    g2 = wv + bu * bu * wa + bv * bv * wb + bw * bw * wc
                    if g2 > 0.0:
                        dl = (h - dist) / g2
                        self.sc_corr[p, 0] = wv * dl * n
                        self.sc_corr[p, 1] = -wa * dl * bu * n
                        self.sc_corr[p, 2] = -wb * dl * bv * n
                        self.sc_corr[p, 3] = -wc * dl * bw * n
                        # the velocity change: only the approach along n is removed (no bounce)
                        dt_move = (xv - self.xp[vi]) - (bu * (xa - self.xp[t[0]]) + bv * (xb - self.xp[t[1]])
                                                         + bw * (xc - pa))
                        approach = n.dot(dt_move)
                        if approach < 0.0:
                            dv = -approach / g2
                            self.sc_dv[p, 0] = wv * dv * n
                            self.sc_dv[p, 1] = -wa * dv * bu * n
                            self.sc_dv[p, 2] = -wb * dv * bv * n
                            self.sc_dv[p, 3] = -wc * dv * bw * n
                        hit = 1
        self.sc_hit[p] = hit

    @ti.func
    def _predict_loops(self, dt, pin_frac, t):
        """Wind forces, explicit velocity / position prediction, pin motion, lambda reset."""
        serial = ti.static(not self.parallel)
        if ti.static(self.has_air):
            ti.loop_config(serialize=serial)
            for k in range(self.n_tri):
                self.tri_force[k] = self._aero_force(k, t)
        ti.loop_config(serialize=serial)
        for i in range(self.n):
            self.xp[i] = self.x[i]
            if self.w[i] > 0.0:
                a = self.gravity[None]
                if ti.static(self.has_air):
                    f = ti.Vector([0.0, 0.0, 0.0])
                    for s in range(self.vt_start[i], self.vt_start[i + 1]):  # fixed order: no atomics
                        f += self.tri_force[self.vt_list[s]]
                    a += f * (self.w[i] / 3.0)
                self.v[i] += dt * a
                self.x[i] += dt * self.v[i]
        if ti.static(self.has_pins):
            ti.loop_config(serialize=serial)
            for k in range(self.n_pins):
                self.x[self.pin_id[k]] = self.pin_from[k] + pin_frac * (self.pin_to[k] - self.pin_from[k])
        if ti.static(self.iterations > 1):
            ti.loop_config(serialize=serial)
            for k in range(self.n_edges):
                self.e_lambda[k] = 0.0
            ti.loop_config(serialize=serial)
            for k in range(self.n_bend):
                self.b_lambda[k] = 0.0
            ti.loop_config(serialize=serial)
            for k in range(self.n_flat):
                self.f_lambda[k] = ti.Vector([0.0, 0.0, 0.0])

    @ti.func
    def _project_loops(self, e_lo, e_hi, f_lo, f_hi, b_lo, b_hi):
        """Stretch [e_lo, e_hi), flat-rest bending [f_lo, f_hi), curved bending [b_lo, b_hi), each
        in colour-sorted order.

        Serial mode runs the whole colour-sorted list in one loop; parallel mode is called once per
        colour (constraints of a colour share no vertex). Both give the same bits.
        """
        serial = ti.static(not self.parallel)
        lam_on = ti.static(self.iterations > 1)
        ti.loop_config(serialize=serial)
        for k in range(e_lo, e_hi):
            self._project_edge(k, lam_on)
        ti.loop_config(serialize=serial)
        for k in range(f_lo, f_hi):
            self._project_flat(k, lam_on)
        ti.loop_config(serialize=serial)
        for k in range(b_lo, b_hi):
            self._project_bend(k, lam_on)

    @ti.func
    def _attach_loops(self):
        """Long-range attachments: each free vertex within its rest geodesic distance of its pin."""
        ti.loop_config(serialize=ti.static(not self.parallel))
        for i in range(self.n):
            anchor = self.lra_anchor[i]
            if anchor >= 0:
                d = self.x[i] - self.x[anchor]
                length = d.norm()
                if length > self.lra_dist[i]:
                    self.x[i] -= (length - self.lra_dist[i]) / length * d

    @ti.func
    def _finish_loops(self, dt):
        """Self-contact (Jacobi, gathered per vertex in a fixed order), colliders, velocity update."""
        serial = ti.static(not self.parallel)
        if ti.static(self.self_collision):
            ti.loop_config(serialize=serial)
            for p in range(self.n_pairs[None]):
                self._self_contact_pair(p)
            ti.loop_config(serialize=serial)
            for i in range(self.n):
                corr = ti.Vector([0.0, 0.0, 0.0])
                dmove = ti.Vector([0.0, 0.0, 0.0])
                count = 0
                for s in range(self.sc_start[i], self.sc_start[i + 1]):
                    e = self.sc_list[s]
                    if self.sc_hit[e // 4]:
                        corr += self.sc_corr[e // 4, e % 4]
                        dmove += self.sc_dv[e // 4, e % 4]
                        count += 1
                if count > 0:
                    corr /= count
                    dmove /= count
                self.x[i] += corr
                self.x_sc[i] = corr
                self.v_sc[i] = dmove
        # with rigid bodies on one thread in parallel mode too: a parallel loop compiled the rigid
        # contact's arithmetic differently (last-bit differences from serial mode)
        ti.loop_config(serialize=ti.static(serial or self.has_rigid))
        for i in range(self.n):
            if ti.static(self.has_grid or len(self.model.ground_planes) > 0 or self.has_rigid):
                if self.w[i] > 0.0:
                    self._collide_vertex(i, dt)
            if self.w[i] > 0.0:
                predicted = self.xp[i] + dt * self.v[i]  # bit-identical to _predict's x
                if ti.static(self.self_collision):  # a contact push moves x; v loses only the approach
                    self.v[i] += (self.x[i] - predicted - self.x_sc[i] + self.v_sc[i]) / dt
                else:
                    self.v[i] += (self.x[i] - predicted) / dt
            else:
                self.v[i] = (self.x[i] - self.xp[i]) / dt
        if ti.static(self.has_rigid):
            self._rigid_wrench_loops(dt)

    @ti.func
    def _rigid_wrench_loops(self, dt):
        """Force and torque on each body: minus the momentum its contact gave the cloth, over dt
        (-m_i dx_i / dt^2 at the vertex), summed in vertex order on one thread (no float atomics)."""
        ti.loop_config(serialize=True)
        for b in range(self.n_rigid):
            self.rigid_wrench[b] = ti.Vector([0.0, 0.0, 0.0, 0.0, 0.0, 0.0], ti.f64)
        ti.loop_config(serialize=True)
        for i in range(self.n):
            for b in range(self.n_rigid):
                if self.rc_hit[i, b]:
                    dt64 = ti.cast(dt, ti.f64)
                    f = -(ti.cast(self.mass[i], ti.f64) / (dt64 * dt64)) * ti.cast(self.rc_dx[i, b], ti.f64)
                    arm = ti.cast(self.x[i] - self.rigid_p[b], ti.f64)
                    tq = arm.cross(f)
                    self.rigid_wrench[b] += ti.Vector([f[0], f[1], f[2], tq[0], tq[1], tq[2]], ti.f64)

    @ti.kernel
    def _upload_rigid_kernel(self, s: ti.types.ndarray(dtype=ti.f32, ndim=2)):
        for b in range(self.n_rigid):
            self.rigid_p[b] = ti.Vector([s[b, 0], s[b, 1], s[b, 2]])
            self.rigid_rot[b] = ti.Matrix([[s[b, 3], s[b, 4], s[b, 5]], [s[b, 6], s[b, 7], s[b, 8]],
                                           [s[b, 9], s[b, 10], s[b, 11]]])
            self.rigid_v[b] = ti.Vector([s[b, 12], s[b, 13], s[b, 14]])
            self.rigid_w[b] = ti.Vector([s[b, 15], s[b, 16], s[b, 17]])

    @ti.kernel
    def _predict(self, dt: ti.f32, pin_frac: ti.f32, t: ti.f32):
        self._predict_loops(dt, pin_frac, t)

    @ti.kernel
    def _project(self, e_lo: ti.i32, e_hi: ti.i32, f_lo: ti.i32, f_hi: ti.i32, b_lo: ti.i32, b_hi: ti.i32):
        self._project_loops(e_lo, e_hi, f_lo, f_hi, b_lo, b_hi)

    @ti.kernel
    def _attach(self):
        self._attach_loops()

    @ti.kernel
    def _finish(self, dt: ti.f32):
        self._finish_loops(dt)

    @ti.kernel
    def _substep_serial(self, dt: ti.f32, pin_frac: ti.f32, t: ti.f32):
        """A whole substep in one launch (serial mode): the per-launch cost is paid once."""
        self._predict_loops(dt, pin_frac, t)
        for _ in ti.static(range(self.iterations)):
            self._project_loops(0, self.n_edges, 0, self.n_flat, 0, self.n_bend)
            if ti.static(self.has_lra):
                self._attach_loops()
        self._finish_loops(dt)

    @ti.kernel
    def _contacts(self):
        """Vertices within 1.01 thickness of a collider, and vertices a rigid body pushed in the
        last substep (no float sums: integer counts)."""
        self.contact_count[None] = 0
        self.rigid_contact_count[None] = 0
        h = ti.static(self.model.thickness_m)
        for i in range(self.n):
            x = self.x[i]
            touching = False
            for plane in ti.static(self.model.ground_planes):
                if ti.Vector(plane[0], ti.f32).dot(x) - plane[1] < 1.01 * h:
                    touching = True
            if ti.static(self.has_grid):
                sdf, nrm, mu = self._sample_grid(x)
                if sdf < 1.01 * h:
                    touching = True
            if touching:
                ti.atomic_add(self.contact_count[None], 1)
            if ti.static(self.has_rigid):
                pushed = 0
                for b in range(self.n_rigid):
                    pushed = ti.max(pushed, self.rc_hit[i, b])
                ti.atomic_add(self.rigid_contact_count[None], pushed)
