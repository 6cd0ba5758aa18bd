"""3D MLS-MPM / APIC solver in Taichi (struct-of-arrays, compiled once per model).

Equations
---------
Particles p carry position x_p, velocity v_p, APIC affine matrix C_p (approximates grad v),
deformation gradient F_p and a polar-rotation warm start q_p. One substep of length dt
(Hu et al. 2018, "A moving least squares material point method"):

1. P2G with quadratic B-spline weights w_ip:
   m_i = sum_p w_ip m_p,
   (m v)_i = sum_p w_ip [m_p (v_p + dt a_body) + (m_p C_p - dt V_p (4 / dx^2) tau_p)(x_i - x_p)],
   tau_p the Kirchhoff stress (below), V_p the rest volume.
2. Grid: v_i = (m v)_i / m_i + dt g; static colliders (signed distance sampled on the nodes)
   remove the inward normal velocity and apply Coulomb friction to the tangential part.
3. G2P: v_p = sum_i w_ip v_i, C_p = (4 / dx^2) sum_i w_ip v_i (x_i - x_p)^T, x_p += dt v_p,
   F_p <- (I + dt C_p) F_p.

Kirchhoff stress tau = P F^T, with mu = E / (2 (1 + nu)), lambda from nu capped at `nu_cap`,
D = sym(C) the strain rate and J = det F:
- elastic (fixed corotated, Stomakhin et al. 2012) + Kelvin-Voigt viscosity:
  tau = 2 mu (F - R) F^T + lambda (J - 1) J I + J (2 eta dev(D) + zeta tr(D) I),
  R the rotation of F's polar decomposition, tracked per particle without an SVD (below).
- viscous (honey): tau = K (J - 1) J I + J (2 eta dev(D) + zeta tr(D) I), K = lambda + 2 mu / 3;
  F is reset to J^(1/3) I after each step (no shear memory: the material flows).
- chunky (pancakes): elastic law on the elastic part of F; after each step F's singular values
  are clamped to [1 - theta_c, 1 + theta_s] (SVD, skipped when Gershgorin bounds on F^T F show
  every singular value is inside the range), the excess is plastic.
- muscle actuation (the cow): tau += a s (F d)(F d)^T with activation a in [-1, 1], peak stress s
  and fibre direction d of the particle's actuator group.

Rotation tracking and angular momentum
--------------------------------------
(F - R) F^T is symmetric only if R is F's polar rotation; any lag of R behind it leaves an
antisymmetric part, a torque that brakes rotation. Each substep first predicts R with the
substep's spin, q <- q + (dt / 2) (0, w) q with w the axial vector of skew(C) (exact for a rigid
rotation, where F turns by exp(dt [w]_x)), then takes one warm-started corrector step of Mueller
et al. 2016 towards polar(F) (`_rotation_step`); the corrector's fixed point is polar(F)
(tested from rest and half-turn starts). Without the predictor, one corrector step a substep
lagged polar(F) by about omega dt / 2 in steady rotation, and a free spinning box lost 20-80 %
(reference to draft) of its kinetic energy in the first frame and nearly all of it within 2 s.
With it, the lag is second order in omega dt: a free elastic box spinning at 1 turn/s
(tests/test_mpm_physics.py) stays within 1e-7 rad of polar(F), keeps its total APIC angular
momentum (the particles' x x m v plus the affine part (dx^2 / 4) m eps : C^T) to 2e-4 (draft)
and 2e-5 (default) and loses 0.25 % (draft) and 0.21 % (default) of its kinetic energy over two
turns; the tests bound these at 1e-3 and 1 %. A body's initial C is its rigid velocity gradient
[omega]_x (a spinning body is not a translating one). The remaining energy loss is the
transfers' and the explicit step's, not a torque.

Time-step rule (CFL)
--------------------
dt <= cfl * dx / (c + |v|_max), c = sqrt((lambda + 2 mu) / rho) the P-wave speed (sqrt(K / rho)
for fluids), and dt <= cfl * rho dx^2 / (6 (eta + zeta)) for explicit viscosity. The substep
count of a frame is fixed at the frame's start from the current |v|_max plus the speed gravity
and actuation can add during the frame; the realised max CFL number dt |v| / dx (and with the
wave speed) is reported. A frame that needs more than `max_substeps_per_frame` raises
`SubstepLimitError` instead of running for hours.

Limits
------
- nu = 0.5 exactly (the bouncing balls): the volumetric penalty uses nu_cap (0.49 by default),
  so such a material is nearly incompressible (bulk/shear ratio 50), not exactly.
- Open boundaries: the grid covers the scene's domain only. A particle whose stencil leaves the
  grid moves ballistically (gravity + body force, no stress, no contact with other particles)
  and is never indexed out of bounds, however far it flies; it rejoins the grid if it comes
  back. Unbounded planar colliders (the ground) extend past the grid: a ballistic particle that
  crosses one is put back on the plane, its inward normal velocity removed and Coulomb friction
  applied to the rest, as on the grid nodes; bounded colliders exist only inside the grid.
- Explicit integration: stiff or very viscous materials cost substeps in proportion to
  sqrt(E) and eta; the step limit turns an impractical run into a clear error.
- Determinism: on the CPU the P2G scatter goes to one private window per particle chunk (a fixed
  number of chunks, `CPU_P2G_CHUNKS`, whatever the core or thread count; no float atomics; chunks are
  merged in a fixed order) and particles are counting-sorted by cell at every frame (in canonical
  id order within a cell), so a run is bit-for-bit reproducible on one machine with any number of
  threads (the compiled code, and so the last bits, may differ between CPU models). On CUDA, P2G
  uses float atomics, whose order varies: runs agree statistically, not bitwise.
- Scatter memory: a chunk's scatter window is not a whole grid but the slab of
  x-planes its particles' stencils reach (all y and z), packed one after another into one pool.
  Sorted chunks are consecutive slabs, so right after a sort the windows hold at most
  nx - 1 + 3 * chunks planes; the pool holds `SCATTER_DRIFT_PLANES` more per chunk for the
  particles' drift between sorts, and if the windows outgrow it within a frame the particles
  are sorted again at once (deterministic: the sort depends on positions only). Node values and
  summation order are those of whole per-chunk grids, so this saves memory without changing a bit.

Performance
-----------
Struct-of-arrays particle fields; kernels compile once per model, with only what the model has:
its material kinds, the Kelvin-Voigt stress only if a material is viscous, muscle stress only if
it has actuators (`set_materials` may change constants, not these; `accepts` tells). Each frame,
particles are counting-sorted by grid cell, so each chunk is a spatial slab whose scatter stays
in cache and touches only its own box of nodes; grid loops run over the active box only. A
substep is three kernels: P2G, the grid update (merging chunks) and G2P with the particle update.
The code is shaped for the CPU's SIMD units, which the compiler only uses when all four lanes of
a 4-vector do the same thing: grid nodes are (v, 0) / (m v, m) 4-vectors on flat arrays indexed
from one masked base (constant stencil offsets, no per-node address arithmetic); C and F are
stored transposed with a padding lane, so their columns, the quantities the transfers and the
F update combine, are 4-lane rows; padding lanes hold runtime zeros the compiler cannot fold.
Stencil sums are separable (one axis at a time). ``benchmarks/bench_mpm_throughput.py`` measures
particle-substeps per second next to Taichi's own mpm3d example (README).
"""

# No `from __future__ import annotations`: Taichi reads kernel annotations at runtime.
import math
from dataclasses import dataclass, field

import numpy as np
import taichi as ti

from .common import CHUNK_STRIDE, DivergenceError, SubstepLimitError

KIND_ELASTIC = 0
KIND_VISCOUS = 1
KIND_CHUNKY = 2

#: Cap on nu in the volumetric (lambda) term; see `Material.lame_lambda_pa`.
NU_CAP = 0.49
#: Particle chunks, each with its own scatter window, on the CPU backend. Fixed, not derived from the core count, so the
#: order of the floating-point sums (and so every bit of a run) does not depend on the machine's
#: cores or Taichi's thread count; eight chunks also keep a few cores busy when one is loaded.
CPU_P2G_CHUNKS = 8
#: x-planes of slack per chunk in the scatter pool for the particles' drift between two sorts (see
#: "Scatter memory" above); outgrowing it costs one extra sort, never a wrong result.
SCATTER_DRIFT_PLANES = 2


@dataclass(frozen=True)
class MPMMaterialTable:
    """Per-material constants, indexed by the particles' material id."""

    kind: np.ndarray  # (M,) int32, KIND_*
    mu_pa: np.ndarray  # (M,) shear modulus
    lambda_pa: np.ndarray  # (M,) first Lame parameter, nu capped (bulk modulus K for viscous fluids, whose mu is 0)
    shear_viscosity_pa_s: np.ndarray
    bulk_viscosity_pa_s: np.ndarray
    density_kg_m3: np.ndarray
    critical_compression: np.ndarray
    critical_stretch: np.ndarray

    def wave_speed_m_s(self) -> np.ndarray:
        """P-wave speed per material (bulk sound speed for fluids)."""
        fluid = self.kind == KIND_VISCOUS
        modulus = np.where(fluid, self.lambda_pa + 2.0 * self.mu_pa / 3.0, self.lambda_pa + 2.0 * self.mu_pa)
        return np.sqrt(modulus / self.density_kg_m3)


@dataclass(frozen=True)
class MPMModel:
    """Everything that does not change during a run: grid, particles at rest, materials, colliders.

    Arrays are numpy, in canonical particle order (the order `positions()` reports).
    """

    grid_origin_m: np.ndarray  # (3,) world position of node (0, 0, 0)
    dx_m: float
    grid_shape: tuple[int, int, int]
    particle_volume_m3: float
    positions_m: np.ndarray  # (N, 3) float32, initial
    velocities_m_s: np.ndarray  # (N, 3) float32, initial
    material_id: np.ndarray  # (N,) int32 index into `materials`
    body_id: np.ndarray  # (N,) int32
    actuator_id: np.ndarray  # (N,) int32, -1 for passive particles
    materials: MPMMaterialTable
    n_bodies: int
    actuator_fibre: np.ndarray  # (A, 3) unit fibre directions (rest configuration)
    actuator_max_stress_pa: np.ndarray  # (A,)
    collider_sdf_m: np.ndarray | None  # grid_shape float32: signed distance to static colliders
    collider_normal: np.ndarray | None  # grid_shape + (3,) float32: outward unit normal
    collider_friction: np.ndarray | None  # grid_shape float32: Coulomb coefficient of the nearest collider
    ground_planes: tuple = ()  # ((normal xyz, offset m, friction), ...): unbounded planes, also outside the grid
    gravity_m_s2: np.ndarray = field(default_factory=lambda: np.array([0.0, -9.81, 0.0]))
    affine_velocity_1_s: np.ndarray | None = None  # (N, 3, 3) float32 initial APIC C (grad v); None: zero

    @property
    def n_particles(self) -> int:
        return int(self.positions_m.shape[0])

    @property
    def n_actuators(self) -> int:
        return int(self.actuator_fibre.shape[0])

    @property
    def particle_mass_kg(self) -> np.ndarray:
        return (self.materials.density_kg_m3[self.material_id] * self.particle_volume_m3).astype(np.float32)


@dataclass(frozen=True)
class FrameStats:
    """Telemetry of one `MPMSolver.advance` call (one frame)."""

    substeps: int
    dt_s: float
    max_cfl: float  # max over substeps of dt (c + |v|_max) / dx, wave speed included
    max_speed_m_s: float  # max over the frame's substeps
    kinetic_energy_j: float
    momentum_kg_m_s: tuple[float, float, float]
    mass_kg: float
    min_jacobian: float
    max_jacobian: float
    particles_outside_grid: int


@ti.func
def _collide(vel, n, mu):
    """Velocity after contact with a static surface of outward normal n and Coulomb coefficient mu.

    An approaching velocity (v . n < 0) loses its normal part; the tangential part shrinks by
    mu |v . n| (kinetic friction) and stops if that exceeds it (static friction).
    """
    vn = vel.dot(n)
    if vn < 0.0:
        vt = vel - vn * n
        vt_norm = vt.norm()
        scale = 0.0
        if vt_norm > 1e-12:
            scale = ti.max(0.0, 1.0 + mu * vn / vt_norm)
        vel = vt * scale
    return vel


@ti.func
def _block(M):
    """The leading 3 x 3 block of a lane-padded 3 x 4 matrix."""
    return ti.Matrix([[M[i, j] for j in ti.static(range(3))] for i in ti.static(range(3))])


@ti.func
def _pad(M, lane):
    """A 3 x 3 matrix as lane-padded 3 x 4 rows, the fourth lane set to `lane`."""
    return ti.Matrix([[M[i, 0], M[i, 1], M[i, 2], lane] for i in ti.static(range(3))])


@ti.func
def _quat_to_scaled_matrix(q):
    """|q|^2 R(q / |q|) for any non-zero quaternion q = (w, x, y, z): no division."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    ww, xx, yy, zz = w * w, x * x, y * y, z * z
    return ti.Matrix(
        [
            [ww + xx - yy - zz, 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), ww - xx + yy - zz, 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), ww - xx - yy + zz],
        ]
    )


@ti.func
def _rotation_step(At, q):
    """One warm-started corrector step of Mueller et al. 2016 towards the rotation closest to A
    (given as `At`, whose rows are A's columns: the solver's F^T storage). `_gather` first
    predicts q with the substep's spin (module docstring), so the step corrects a second-order
    residual; alone, one step a substep removes only about two thirds of each substep's turn.

    With R = R(q / |q|), omega = sum_c R_c x A_c / |sum_c R_c . A_c| is the rotation that
    reduces the misfit; for the small per-substep increments the quaternion update
    q <- q + (0, omega / 2) q is the exponential map to first order. The fixed point (omega = 0,
    R = polar rotation of A) does not depend on that approximation, and warm starting keeps one
    step per substep accurate. Tracking the nearest fixed point keeps R continuous in time; a
    method that jumps to the global optimum (power iteration on Davenport's quaternion matrix
    was tried) flips R when strongly compressed particles' singular values cross, and the
    stress jump kept colliding jellies from coming to rest.

    q need not be a unit quaternion (the stress uses |q|^2 R(q / |q|), see `_quat_to_scaled_matrix`),
    so the norm is kept near 1 without a square root on the critical path: with n2 = |q|^2 the
    step is scaled by (1 + n2) / (2 n2), which maps a norm n to about (1 + n^2) / (2 n) >= 1:
    back to 1 quadratically (the step itself lengthens q only to second order in the small
    rotation, (0, h) q being orthogonal to q). Sums use Rs = n2 R, so the one division is last.
    """
    n2 = q.dot(q)
    R = _quat_to_scaled_matrix(q)  # n2 R: omega, dot and s below carry the factor n2
    omega = ti.Vector([0.0, 0.0, 0.0])
    dot = 0.0
    for c in ti.static(range(3)):
        rc = ti.Vector([R[0, c], R[1, c], R[2, c]])
        ac = ti.Vector([At[c, 0], At[c, 1], At[c, 2]])
        omega += rc.cross(ac)
        dot += rc.dot(ac)
    s = ti.abs(dot) + 1e-9
    q_new = _quat_increment(q, s, 0.5 * omega)
    return q_new * ((1.0 + n2) / (2.0 * s * n2))  # q_new = n2 s (q + (0, omega / (2 s)) q)


@ti.func
def _quat_increment(q, s, h):
    """s q + (0, h) q: q turned by the small rotation vector 2 h / s, scaled by s (quaternion product)."""
    return ti.Vector(
        [
            s * q[0] - h[0] * q[1] - h[1] * q[2] - h[2] * q[3],
            s * q[1] + h[0] * q[0] + h[1] * q[3] - h[2] * q[2],
            s * q[2] - h[0] * q[3] + h[1] * q[0] + h[2] * q[1],
            s * q[3] + h[0] * q[2] - h[1] * q[1] + h[2] * q[0],
        ]
    )


def _has_viscosity(table: MPMMaterialTable) -> bool:
    return bool(np.any(np.asarray(table.shear_viscosity_pa_s) > 0) or np.any(np.asarray(table.bulk_viscosity_pa_s) > 0))


def scatter_pool_planes(nx: int, n_chunks: int) -> int:
    """x-planes of the scatter pool: one grid on the GPU (atomics), else the windows' bound right
    after a sort (nx - 1 + 3 per chunk) plus the drift slack, never more than a grid per chunk."""
    if n_chunks == 0:
        return nx
    return min(n_chunks * nx, nx - 1 + (3 + SCATTER_DRIFT_PLANES) * n_chunks)


def _index_mask(size: int) -> int:
    """All-ones mask covering indices 0 .. size - 1 (see `MPMSolver._grid_index`)."""
    return (1 << max(1, (size - 1).bit_length())) - 1


def default_p2g_chunks() -> int:
    """Number of particle chunks (scatter windows) on the CPU backend; 0 means atomics (GPU).

    Chunks are spatial slabs (particles are sorted), so each writes and clears only its box.
    """
    if ti.lang.impl.current_cfg().arch not in (ti.x64, ti.arm64):
        return 0
    return CPU_P2G_CHUNKS


@ti.data_oriented
class MPMSolver:
    """MLS-MPM state on Taichi fields and the kernels that advance it (see module docstring).

    Build once per model (kernels compile on first use and are cached on disk by Taichi's
    offline cache); `reset` reloads the initial state without recompiling.
    """

    def __init__(self, model: MPMModel, *, cfl: float = 0.5, max_substeps_per_frame: int = 4000):
        if not 0.0 < cfl <= 1.0:
            raise ValueError(f"cfl must be in (0, 1], got {cfl}")
        self.model = model
        self.cfl = float(cfl)
        self.max_substeps_per_frame = int(max_substeps_per_frame)
        self.limiting_term = "stiffness"  # set by each substeps_for_frame
        self.n = model.n_particles
        self.kinds = frozenset(int(k) for k in model.materials.kind)  # compiled in: others drop out
        self.viscous_terms = _has_viscosity(model.materials)  # Kelvin-Voigt stress compiled in only if used
        self.n_chunks = default_p2g_chunks()
        self.private = self.n_chunks > 0
        chunks = max(self.n_chunks, 1)
        nx, ny, nz = model.grid_shape
        self.grid_shape = (nx, ny, nz)
        n, n_mat = self.n, len(model.materials.kind)
        n_act = max(model.n_actuators, 1)

        # Particles (struct of arrays) and sort scratch.
        self.x = ti.Vector.field(3, ti.f32, n)
        self.v = ti.Vector.field(3, ti.f32, n)
        self.Ct = ti.Matrix.field(3, 4, ti.f32, n)  # C transposed, rows padded to 4 lanes (see _gather)
        self.FT = ti.Matrix.field(3, 4, ti.f32, n)  # F transposed, rows padded to 4 lanes (see _gather)
        self.q = ti.Vector.field(4, ti.f32, n)
        self.mat = ti.field(ti.i32, n)
        self.body = ti.field(ti.i32, n)
        self.act = ti.field(ti.i32, n)
        self.pid = ti.field(ti.i32, n)  # canonical id of the particle in this slot
        self.slot = ti.field(ti.i32, n)  # slot of canonical id
        self.key = ti.field(ti.i32, n)
        self.dest = ti.field(ti.i32, n)
        self.tmp_v3 = ti.Vector.field(3, ti.f32, n)
        self.tmp_m34 = ti.Matrix.field(3, 4, ti.f32, n)
        self.tmp_v4 = ti.Vector.field(4, ti.f32, n)
        self.tmp_i = ti.field(ti.i32, n)
        n_cells = nx * ny * nz
        self.cell_start = ti.field(ti.i32, n_cells + 1)

        # Grid: the chunks' scatter windows (momentum, mass) in one pool, and the resolved velocity.
        # Flat node arrays: node (i, j, k) of grid_v at (i * ny + j) * nz + k (`_grid_index`), of
        # chunk t's window at window_base[t] + ((i - chunk_lo[t].x) * ny + j) * nz + k (`_scatter_index`).
        self.n_nodes = nx * ny * nz
        self.pool_planes = scatter_pool_planes(nx, self.n_chunks)
        self.pool_nodes = self.pool_planes * ny * nz
        self.grid_mask = _index_mask(self.n_nodes)
        self.pool_mask = _index_mask(self.pool_nodes)
        if self.pool_mask >= 1 << 30:
            raise ValueError(f"a scatter pool of {self.pool_nodes} nodes ({self.pool_planes} planes of {ny}x{nz}) is too large for 32-bit indices")
        self.grid_mv = ti.Vector.field(4, ti.f32, self.pool_nodes)
        self.grid_v = ti.Vector.field(4, ti.f32, self.n_nodes)  # (v, 0): 16-byte nodes for SIMD loads
        self.col_sdf = ti.field(ti.f32, (nx, ny, nz))
        self.col_n = ti.Vector.field(3, ti.f32, (nx, ny, nz))
        self.col_mu = ti.field(ti.f32, (nx, ny, nz))

        # Active node box (union over chunks) and per-chunk reductions.
        self.chunk_lo = ti.Vector.field(3, ti.i32, chunks)
        self.chunk_hi = ti.Vector.field(3, ti.i32, chunks)
        self.chunk_vmax = ti.field(ti.f32, chunks)
        self.window_base = ti.field(ti.i32, chunks)
        self.window_overflow = ti.field(ti.i32, ())
        self.resorts = 0  # sorts forced within a frame by windows that outgrew the pool
        self.box_lo = ti.Vector.field(3, ti.i32, ())
        self.box_size = ti.Vector.field(3, ti.i32, ())
        self.frame_vmax = ti.field(ti.f32, ())
        self.lane_zero = ti.field(ti.f32, ())  # 0.0 the compiler cannot fold (see _scatter)
        self.diag = ti.field(ti.f64, (chunks, 10))

        # Materials, actuators, scalars.
        self.m_kind = ti.field(ti.i32, n_mat)
        self.m_mu = ti.field(ti.f32, n_mat)
        self.m_lam = ti.field(ti.f32, n_mat)
        self.m_eta = ti.field(ti.f32, n_mat)
        self.m_zeta = ti.field(ti.f32, n_mat)
        self.m_rho = ti.field(ti.f32, n_mat)
        self.m_crit_c = ti.field(ti.f32, n_mat)
        self.m_crit_s = ti.field(ti.f32, n_mat)
        self.a_fibre = ti.Vector.field(3, ti.f32, n_act)
        self.a_stress = ti.field(ti.f32, n_act)
        self.a_level = ti.field(ti.f32, n_act)
        self.body_accel = ti.Vector.field(3, ti.f32, max(model.n_bodies, 1))
        self.origin = ti.Vector.field(3, ti.f32, ())
        self.gravity = ti.Vector.field(3, ti.f32, ())
        self.dx = model.dx_m
        self.p_vol = model.particle_volume_m3
        self._upload_static()
        self.reset()

    # ------------------------------------------------------------------ host-side API
    # Host data reaches the fields through a few kernels taking numpy arrays (one compiled kernel
    # each) rather than `field.from_numpy`, which compiles and loads one copy kernel per field.
    def _upload_static(self) -> None:
        m = self.model
        shape = self.grid_shape
        if m.collider_sdf_m is None:  # no collider: every node far outside
            sdf = np.full(shape, 1e6, np.float32)
            normal = np.zeros(shape + (3,), np.float32)
            friction = np.zeros(shape, np.float32)
        else:
            sdf = np.ascontiguousarray(m.collider_sdf_m, np.float32)
            normal = np.ascontiguousarray(m.collider_normal, np.float32)
            friction = np.ascontiguousarray(m.collider_friction, np.float32)
        n_act = self.a_stress.shape[0]
        fibre = np.zeros((n_act, 3), np.float32)
        stress = np.zeros(n_act, np.float32)
        fibre[: m.n_actuators] = m.actuator_fibre
        stress[: m.n_actuators] = m.actuator_max_stress_pa
        origin_gravity = np.array([m.grid_origin_m, m.gravity_m_s2], np.float32)
        self._upload_constants(origin_gravity, sdf, normal, friction, fibre, stress)
        self.set_materials(m.materials)

    def accepts(self, table: MPMMaterialTable) -> bool:
        """Whether `set_materials(table)` can run on these kernels: the same material kinds, and
        viscosity only if the kernels were built with the viscous stress."""
        same_kinds = np.array_equal(np.asarray(table.kind), self.model.materials.kind)
        return same_kinds and (self.viscous_terms or not _has_viscosity(table))

    def set_materials(self, table: MPMMaterialTable) -> None:
        """Replace material constants; used for parameter overrides at reset (see `accepts`)."""
        if not self.accepts(table):
            raise ValueError(
                "material kinds, and whether any material is viscous, are compiled into the solver's kernels; "
                "build a new solver for this material table"
            )
        self.materials = table
        columns = (
            table.mu_pa,
            table.lambda_pa,
            table.shear_viscosity_pa_s,
            table.bulk_viscosity_pa_s,
            table.density_kg_m3,
            table.critical_compression,
            table.critical_stretch,
        )
        self._upload_materials(np.ascontiguousarray(table.kind, np.int32), np.array(columns, np.float32))
        present = np.unique(self.model.material_id)
        self._wave_speed = float(table.wave_speed_m_s()[present].max())
        viscosity = (table.shear_viscosity_pa_s + table.bulk_viscosity_pa_s)[present]
        rho = table.density_kg_m3[present]
        self._viscous_dt = float(np.min(np.where(viscosity > 0, rho * self.dx**2 / (6.0 * np.maximum(viscosity, 1e-30)), np.inf)))

    def reset(self, positions: np.ndarray | None = None, velocities: np.ndarray | None = None,
              affine_velocities: np.ndarray | None = None) -> None:
        """Load the model's initial state, or the given canonical-order positions, velocities and
        APIC matrices C (zero if not given), at rest deformation F = I, R = I."""
        m = self.model
        if positions is None:
            positions, velocities, affine_velocities = m.positions_m, m.velocities_m_s, m.affine_velocity_1_s
        if affine_velocities is None:
            self._load(positions, velocities)
        else:
            rest_F = np.broadcast_to(np.eye(3, dtype=np.float32), (self.n, 3, 3))
            unit_q = np.broadcast_to(np.array([1.0, 0.0, 0.0, 0.0], np.float32), (self.n, 4))
            self._load(positions, velocities, affine_velocities, rest_F, unit_q)
        self.set_actuation(np.zeros(max(m.n_actuators, 1)), np.zeros((max(m.n_bodies, 1), 3)))

    def _load(self, x, v, C=None, F=None, q=None) -> None:
        """Write a canonical-order state into the slots, then sort (canonical order within cells)."""
        m = self.model
        ids = np.stack([m.material_id, m.body_id, m.actuator_id], axis=1).astype(np.int32)
        self._load_particles(np.ascontiguousarray(x, np.float32), np.ascontiguousarray(v, np.float32), ids)
        if C is not None:
            self._load_deformation(*(np.ascontiguousarray(a, np.float32) for a in (C, F, q)))
        self._sort()

    def set_actuation(self, muscle_levels: np.ndarray, body_accel_m_s2: np.ndarray) -> None:
        """Muscle activations in [-1, 1] per actuator and an extra acceleration per body."""
        self._upload_actuation(
            np.ascontiguousarray(np.asarray(muscle_levels, np.float32).reshape(-1)[: self.a_level.shape[0]]),
            np.ascontiguousarray(np.asarray(body_accel_m_s2, np.float32).reshape(-1, 3)),
        )

    def substeps_for_frame(self, frame_dt: float, extra_speed_m_s: float = 0.0) -> int:
        """Substeps the CFL rule asks for this frame (raises SubstepLimitError past the cap).

        Also sets `limiting_term`, the term that set the step (see SubstepLimitError.cause).
        """
        self._reduce_vmax()
        vmax = float(self.frame_vmax[None])
        if not math.isfinite(vmax):
            raise DivergenceError("particle velocities are not finite")
        gain = float(np.linalg.norm(self.model.gravity_m_s2)) * frame_dt + extra_speed_m_s
        dt_cfl = self.cfl * self.dx / (self._wave_speed + vmax + gain)
        dt = min(dt_cfl, self.cfl * self._viscous_dt)
        n = max(1, math.ceil(frame_dt / dt - 1e-9))
        speeds = {"stiffness": self._wave_speed, "motion": vmax, "forcing": gain}
        self.limiting_term = "viscosity" if self.cfl * self._viscous_dt < dt_cfl else max(speeds, key=speeds.get)
        if n > self.max_substeps_per_frame:
            raise SubstepLimitError(
                f"the CFL rule needs {n} substeps per frame (wave speed {self._wave_speed:.3g} m/s, "
                f"max speed {vmax:.3g} m/s, speed gravity and actuation can add this frame {gain:.3g} m/s, "
                f"dx {self.dx:.3g} m, viscous step limit {self._viscous_dt:.3g} s), "
                f"more than max_substeps_per_frame={self.max_substeps_per_frame}",
                self.limiting_term,
            )
        return n

    def advance(self, frame_dt: float, extra_speed_m_s: float = 0.0, substeps: int | None = None) -> FrameStats:
        """Advance one frame of length `frame_dt` in equal substeps: `substeps` if given (from
        `substeps_for_frame`, called once by a caller that plans the frame), else the CFL count."""
        n_sub = self.substeps_for_frame(frame_dt, extra_speed_m_s) if substeps is None else int(substeps)
        dt = frame_dt / n_sub
        if self.private:
            self._sort()
        self.frame_vmax[None] = 0.0
        self._run(dt, n_sub)
        return self._stats(n_sub, dt)

    def run_substeps(self, dt: float, count: int) -> None:
        """Run `count` substeps of a fixed dt (benchmarks and tests; no CFL adaptation)."""
        if self.private:
            self._sort()
        self._run(dt, count)

    def positions(self) -> np.ndarray:
        """Particle positions (N, 3) float32 in canonical order."""
        out = np.empty((self.n, 3), np.float32)
        self._gather_canonical(0, out)
        return out

    def velocities(self) -> np.ndarray:
        """Particle velocities (N, 3) float32 in canonical order."""
        out = np.empty((self.n, 3), np.float32)
        self._gather_canonical(1, out)
        return out

    def get_state(self) -> dict[str, np.ndarray]:
        """A copy of the dynamic state in canonical order (for checkpoints and counterfactuals)."""
        order = self.slot.to_numpy()
        return {
            "x": self.x.to_numpy()[order],
            "v": self.v.to_numpy()[order],
            "C": np.swapaxes(self.Ct.to_numpy()[order][:, :, :3], 1, 2),
            "F": np.swapaxes(self.FT.to_numpy()[order][:, :, :3], 1, 2),
            "q": self.q.to_numpy()[order],
        }

    def set_state(self, state: dict[str, np.ndarray]) -> None:
        """Restore a `get_state` copy; continuing from it reproduces the original run bitwise."""
        self._load(state["x"], state["v"], state["C"], state["F"], state["q"])

    def _run(self, dt: float, count: int) -> None:
        """`count` substeps of (P2G, grid update, G2P), three kernels each.

        The chunk boxes and windows P2G clears and scatters into come from the last sort or G2P;
        on the CPU path, windows that outgrew the scatter pool are fixed by sorting again.
        """
        for _ in range(count):
            self._p2g(dt)
            self._grid_update(dt)
            if not self.private:
                self._g2p_atomic(dt)
            elif self._g2p_chunks(dt):
                self._sort()
                self.resorts += 1

    def _stats(self, n_sub: int, dt: float) -> FrameStats:
        self._diagnostics()
        rows = self.diag.to_numpy()
        d = rows.sum(axis=0)
        nonfinite = int(d[9])
        vmax_frame = float(self.frame_vmax[None])
        if nonfinite:
            raise DivergenceError(f"{nonfinite} particles have non-finite position, velocity or deformation")
        return FrameStats(
            substeps=n_sub,
            dt_s=dt,
            max_cfl=dt * (self._wave_speed + vmax_frame) / self.dx,
            max_speed_m_s=max(vmax_frame, float(rows[:, 6].max())),
            kinetic_energy_j=float(d[0]),
            momentum_kg_m_s=(float(d[1]), float(d[2]), float(d[3])),
            mass_kg=float(d[4]),
            min_jacobian=float(rows[:, 7].min()),
            max_jacobian=float(rows[:, 8].max()),
            particles_outside_grid=int(d[5]),
        )

    # ------------------------------------------------------------------ kernels
    @ti.kernel
    def _upload_constants(
        self,
        origin_gravity: ti.types.ndarray(dtype=ti.f32, ndim=2),
        sdf: ti.types.ndarray(dtype=ti.f32, ndim=3),
        normal: ti.types.ndarray(dtype=ti.f32, ndim=4),
        friction: ti.types.ndarray(dtype=ti.f32, ndim=3),
        fibre: ti.types.ndarray(dtype=ti.f32, ndim=2),
        stress: ti.types.ndarray(dtype=ti.f32, ndim=1),
    ):
        """Grid origin and gravity (rows of `origin_gravity`), collider nodes, actuator constants."""
        self.origin[None] = ti.Vector([origin_gravity[0, 0], origin_gravity[0, 1], origin_gravity[0, 2]])
        self.gravity[None] = ti.Vector([origin_gravity[1, 0], origin_gravity[1, 1], origin_gravity[1, 2]])
        for i, j, k in self.col_sdf:
            self.col_sdf[i, j, k] = sdf[i, j, k]
            self.col_n[i, j, k] = ti.Vector([normal[i, j, k, 0], normal[i, j, k, 1], normal[i, j, k, 2]])
            self.col_mu[i, j, k] = friction[i, j, k]
        for a in self.a_stress:
            self.a_fibre[a] = ti.Vector([fibre[a, 0], fibre[a, 1], fibre[a, 2]])
            self.a_stress[a] = stress[a]

    @ti.kernel
    def _upload_materials(self, kind: ti.types.ndarray(dtype=ti.i32, ndim=1), columns: ti.types.ndarray(dtype=ti.f32, ndim=2)):
        """Material constants; `columns` rows: mu, lambda, eta, zeta, rho, theta_c, theta_s."""
        for m in self.m_kind:
            self.m_kind[m] = kind[m]
            self.m_mu[m] = columns[0, m]
            self.m_lam[m] = columns[1, m]
            self.m_eta[m] = columns[2, m]
            self.m_zeta[m] = columns[3, m]
            self.m_rho[m] = columns[4, m]
            self.m_crit_c[m] = columns[5, m]
            self.m_crit_s[m] = columns[6, m]

    @ti.kernel
    def _upload_actuation(self, levels: ti.types.ndarray(dtype=ti.f32, ndim=1), accel: ti.types.ndarray(dtype=ti.f32, ndim=2)):
        for a in self.a_level:
            self.a_level[a] = levels[a]
        for b in self.body_accel:
            self.body_accel[b] = ti.Vector([accel[b, 0], accel[b, 1], accel[b, 2]])

    @ti.kernel
    def _load_particles(
        self,
        x: ti.types.ndarray(dtype=ti.f32, ndim=2),
        v: ti.types.ndarray(dtype=ti.f32, ndim=2),
        ids: ti.types.ndarray(dtype=ti.i32, ndim=2),
    ):
        """Canonical-order positions, velocities and (material, body, actuator) ids; rest deformation."""
        for p in self.x:
            self.x[p] = ti.Vector([x[p, 0], x[p, 1], x[p, 2]])
            self.v[p] = ti.Vector([v[p, 0], v[p, 1], v[p, 2]])
            self.mat[p] = ids[p, 0]
            self.body[p] = ids[p, 1]
            self.act[p] = ids[p, 2]
            self.Ct[p] = ti.Matrix.zero(ti.f32, 3, 4)
            self.FT[p] = _pad(ti.Matrix.identity(ti.f32, 3), 0.0)
            self.q[p] = ti.Vector([1.0, 0.0, 0.0, 0.0])
            self.pid[p] = p
            self.slot[p] = p

    @ti.kernel
    def _load_deformation(
        self,
        C: ti.types.ndarray(dtype=ti.f32, ndim=3),
        F: ti.types.ndarray(dtype=ti.f32, ndim=3),
        q: ti.types.ndarray(dtype=ti.f32, ndim=2),
    ):
        """Canonical-order C, F and rotation q (restoring a checkpoint; slots are still canonical)."""
        for p in self.x:
            for i, j in ti.static(ti.ndrange(3, 3)):
                self.Ct[p][j, i] = C[p, i, j]
                self.FT[p][j, i] = F[p, i, j]
            for d in ti.static(range(3)):
                self.Ct[p][d, 3] = 0.0
                self.FT[p][d, 3] = 0.0
            for c in ti.static(range(4)):
                self.q[p][c] = q[p, c]

    @ti.func
    def _cell_of(self, xp):
        """(inside, base node) for a particle; inside means its 3x3x3 stencil is on the grid."""
        g = (xp - self.origin[None]) / self.dx - 0.5
        nx, ny, nz = ti.static(self.grid_shape)
        inside = (g[0] >= 0.0) and (g[1] >= 0.0) and (g[2] >= 0.0)
        inside = inside and (g[0] < nx - 3) and (g[1] < ny - 3) and (g[2] < nz - 3)
        base = ti.Vector([0, 0, 0])
        if inside:
            base = ti.cast(g, ti.i32)
        return inside, base

    def _sort(self) -> None:
        """Sort the particles and place the chunks' windows (`_sort_kernel`); after a sort the
        windows always fit the pool, so not fitting is a sizing bug, raised as such."""
        if self._sort_kernel():
            raise RuntimeError(
                f"the scatter windows of a freshly sorted state do not fit the pool's {self.pool_planes} x-planes; "
                "scatter_pool_planes must give at least nx - 1 + 3 planes per chunk"
            )

    @ti.kernel
    def _sort_kernel(self) -> ti.i32:
        """Counting-sort particles by cell (canonical order within a cell) when each chunk has its
        own scatter window, then record every chunk's stencil box and window; one kernel, run at
        every frame. Returns 1 if the windows do not fit the pool."""
        if ti.static(self.private):
            self._count_cells()
            self._assign_slots()
            self._permute()
        self._chunk_boxes()
        if ti.static(self.private):
            for _ in range(1):
                self.window_overflow[None] = self._place_windows()
        return self.window_overflow[None]

    @ti.func
    def _count_cells(self):
        """Sort key (cell index, outside particles last) of every particle and the count per cell."""
        nx, ny, nz = ti.static(self.grid_shape)
        for c in self.cell_start:
            self.cell_start[c] = 0
        for p in self.x:
            inside, base = self._cell_of(self.x[p])
            k = nx * ny * nz  # outside particles go last
            if inside:
                k = (base[0] * ny + base[1]) * nz + base[2]
            self.key[p] = k
            ti.atomic_add(self.cell_start[k], 1)

    @ti.func
    def _assign_slots(self):
        """Prefix-sum the cell counts and give each particle its sorted slot (`dest`)."""
        ti.loop_config(serialize=True)
        for _ in range(1):
            running = 0
            for c in range(self.cell_start.shape[0]):
                count = self.cell_start[c]
                self.cell_start[c] = running
                running += count
            for i in range(self.n):  # canonical order within each cell
                p = self.slot[i]
                k = self.key[p]
                self.dest[p] = self.cell_start[k]
                self.cell_start[k] += 1

    @ti.func
    def _permute(self):
        """Move every per-particle field to its sorted slot (`dest`), then update `slot`."""
        for src, tmp in ti.static(
            (
                (self.x, self.tmp_v3), (self.v, self.tmp_v3), (self.Ct, self.tmp_m34), (self.FT, self.tmp_m34),
                (self.q, self.tmp_v4), (self.mat, self.tmp_i), (self.body, self.tmp_i), (self.act, self.tmp_i),
                (self.pid, self.tmp_i),
            )
        ):
            for p in range(self.n):
                tmp[self.dest[p]] = src[p]
            for p in range(self.n):
                src[p] = tmp[p]
        for p in range(self.n):
            self.slot[self.pid[p]] = p

    @ti.func
    def _chunk_range(self, t):
        chunks = ti.static(max(self.n_chunks, 1))
        return (self.n * t) // chunks, (self.n * (t + 1)) // chunks

    @ti.func
    def _chunk_boxes(self):
        for lane in range(CHUNK_STRIDE * max(self.n_chunks, 1)):
            if lane % CHUNK_STRIDE != 0:
                continue
            t = lane // CHUNK_STRIDE
            lo = ti.Vector([1 << 30, 1 << 30, 1 << 30])
            hi = ti.Vector([-1, -1, -1])
            start, end = self._chunk_range(t)
            for p in range(start, end):
                inside, base = self._cell_of(self.x[p])
                if inside:
                    lo = ti.min(lo, base)
                    hi = ti.max(hi, base)
            self.chunk_lo[t] = lo
            self.chunk_hi[t] = hi

    @ti.func
    def _place_windows(self) -> ti.i32:
        """Pack the chunks' scatter windows (x-slabs of their stencil boxes) into the pool, in chunk
        order (serial: a few chunks); returns 1 if they do not fit, when the caller must sort."""
        _, ny, nz = ti.static(self.grid_shape)
        running = 0
        for t in range(self.n_chunks):
            self.window_base[t] = running
            running += ti.max(self.chunk_hi[t][0] + 3 - self.chunk_lo[t][0], 0) * (ny * nz)
        return ti.cast(running > ti.static(self.pool_nodes), ti.i32)

    @ti.func
    def _union_box(self):
        """Active node box: the union of the chunks' stencil boxes (serial; a few chunks)."""
        for _ in range(1):
            lo = ti.Vector([1 << 30, 1 << 30, 1 << 30])
            hi = ti.Vector([-1, -1, -1])
            for c in range(max(self.n_chunks, 1)):
                lo = ti.min(lo, self.chunk_lo[c])
                hi = ti.max(hi, self.chunk_hi[c])
            if hi[0] < 0:
                lo = ti.Vector([0, 0, 0])
                hi = ti.Vector([-3, -3, -3])
            self.box_lo[None] = lo
            self.box_size[None] = hi + 3 - lo  # stencil nodes base .. base + 2

    @ti.func
    def _box_node(self, flat):
        s = self.box_size[None]
        k = flat % s[2]
        j = (flat // s[2]) % s[1]
        i = flat // (s[1] * s[2])
        return self.box_lo[None] + ti.Vector([i, j, k])

    @ti.func
    def _is_kind(self, m, kind: ti.template()):
        """Whether material m is of `kind`; compiled to False when no material of the model is."""
        result = False
        if ti.static(kind in self.kinds):
            result = self.m_kind[m] == kind
        return result

    @ti.func
    def _stress_columns(self, p, Ct, FT, q, scale):
        """Columns of scale * Kirchhoff stress of particle p, as the lane-padded rows of tau^T.

        Inputs in the solver's storage: `Ct` and `FT` hold the columns of C and F as rows (see
        `_gather`), q the stored (not necessarily unit) quaternion of the rotation R. Every term is
        built from 4-lane rows whose fourth lane is a runtime zero (see `_scatter`); `scale` is
        folded into the scalar coefficients.
        """
        m = self.mat[p]
        F = _block(FT).transpose()
        J = F.determinant()
        z = self.lane_zero[None]
        eye = ti.Matrix.identity(ti.f32, 3)
        tau_t = ti.Matrix.zero(ti.f32, 3, 4)
        if ti.static(self.viscous_terms):
            eta = self.m_eta[m]
            zeta = self.m_zeta[m]
            if eta != 0.0 or zeta != 0.0:  # skipped for inviscid materials (it would add exact zeros)
                Cb = _block(Ct)
                D = 0.5 * (Cb + Cb.transpose())  # sym(C) = sym(C^T)
                trD = D.trace()
                tau_t = _pad((scale * J) * (2.0 * eta * (D - trD / 3.0 * eye) + zeta * trD * eye), z)  # symmetric
        volumetric = 0.0
        if self._is_kind(m, KIND_VISCOUS):
            volumetric = (self.m_lam[m] + 2.0 * self.m_mu[m] / 3.0) * (J - 1.0) * J
        else:
            # 2 mu (F - R) F^T: its column d is 2 mu sum_c (F - R)[:, c] F[d, c], so
            # tau^T = 2 mu F (F^T - R^T), row c of F^T - R^T being column c of F - R. With
            # Rs = |q|^2 R and n2 = |q|^2 that is (2 mu / n2) F (n2 F^T - Rs^T): the division
            # goes into a scalar, off the critical path.
            n2 = q.dot(q)
            Rs = _quat_to_scaled_matrix(q)
            tau_t += (scale * 2.0 * self.m_mu[m] / n2) * (F @ (n2 * FT - _pad(Rs.transpose(), z)))
            volumetric = self.m_lam[m] * (J - 1.0) * J
        for d in ti.static(range(3)):
            tau_t[d, d] += scale * volumetric
        if ti.static(self.model.n_actuators > 0):
            a = self.act[p]
            if a >= 0:  # s (F d)(F d)^T is symmetric: its column e is (F d)_e (F d)
                d = self.a_fibre[a]
                fibre = d[0] * ti.Vector([FT[0, 0], FT[0, 1], FT[0, 2], FT[0, 3]])
                fibre += d[1] * ti.Vector([FT[1, 0], FT[1, 1], FT[1, 2], FT[1, 3]])
                fibre += d[2] * ti.Vector([FT[2, 0], FT[2, 1], FT[2, 2], FT[2, 3]])
                s_a = scale * self.a_level[a] * self.a_stress[a]
                for e in ti.static(range(3)):
                    for l in ti.static(range(4)):
                        tau_t[e, l] += (s_a * fibre[e]) * fibre[l]
        return tau_t

    @ti.func
    def _weights(self, xp, base):
        """fx = (x_p - origin) / dx - base and the per-axis quadratic B-spline weights w[offset][axis].

        The weight of stencil node base + (i, j, k) is w[i][0] w[j][1] w[k][2]: P2G and G2P below
        sum over the stencil one axis at a time instead of forming all 27 products.
        """
        fx = (xp - self.origin[None]) * (1.0 / self.dx) - ti.cast(base, ti.f32)
        return fx, [0.5 * (1.5 - fx) ** 2, 0.75 - (fx - 1.0) ** 2, 0.5 * (fx - 0.5) ** 2]

    @ti.func
    def _scatter(self, p, t, dt, xp, vp, Ct, FT, q, base):
        """P2G of one particle (state passed in) into chunk t's scatter window (atomics on the GPU path).

        Node base + (i, j, k) receives w_ijk (P + i A0 + j A1 + k A2) with P = (momentum, mass)
        and A_d = dx (column d of the affine matrix m C + scaled stress, 0), factored axis by
        axis: two 4-wide operations a node. With the columns of C and of the stress held as
        4-lane rows, A_d is one row operation. Padding lanes are runtime zeros (`lane_zero`, or
        loaded from padded storage), never literal ones the compiler could fold away: all four
        lanes then compute alike and compile to one SIMD instruction per row.
        """
        fx, w = self._weights(xp, base)
        m = self.m_rho[self.mat[p]] * self.p_vol
        inv_dx = 1.0 / self.dx
        A = self.dx * (m * Ct + self._stress_columns(p, Ct, FT, q, -dt * self.p_vol * 4.0 * inv_dx * inv_dx))
        A0 = ti.Vector([A[0, 0], A[0, 1], A[0, 2], A[0, 3]])
        A1 = ti.Vector([A[1, 0], A[1, 1], A[1, 2], A[1, 3]])
        A2 = ti.Vector([A[2, 0], A[2, 1], A[2, 2], A[2, 3]])
        v4 = vp + dt * self.body_accel[self.body[p]]
        P = m * ti.Vector([v4[0], v4[1], v4[2], 1.0]) - (fx[0] * A0 + fx[1] * A1 + fx[2] * A2)
        b = self._scatter_index(t, base)
        for i in ti.static(range(3)):
            P_i = w[i][0] * (P + i * A0)
            A1_i = w[i][0] * A1
            A2_i = w[i][0] * A2
            for j in ti.static(range(3)):
                P_ij = w[j][1] * (P_i + j * A1_i)
                A2_ij = w[j][1] * A2_i
                for k in ti.static(range(3)):
                    contribution = w[k][2] * (P_ij + k * A2_ij)
                    node = b + ti.static((i * self.grid_shape[1] + j) * self.grid_shape[2] + k)
                    if ti.static(self.private):
                        self.grid_mv[node] = self.grid_mv[node] + contribution
                    else:
                        self.grid_mv[node] += contribution

    @ti.func
    def _grid_index(self, node):
        """Flat index of `node` in grid_v (and in the single scatter grid of the GPU path), masked
        to its known range.

        The mask is a no-op on valid indices; it tells the compiler that the index is small and
        non-negative, so index + constant stencil offset cannot overflow and the 27 stencil
        addresses become one base register plus constant displacements.
        """
        _, ny, nz = ti.static(self.grid_shape)
        return ((node[0] * ny + node[1]) * nz + node[2]) & ti.static(self.grid_mask)

    @ti.func
    def _scatter_index(self, t, node):
        """Flat index of `node` in chunk t's scatter window (the node must lie in the chunk's
        stencil box), masked like `_grid_index`; the y and z strides are the grid's, so stencil
        offsets stay constants."""
        index = self._grid_index(node)
        if ti.static(self.private):
            _, ny, nz = ti.static(self.grid_shape)
            index = (self.window_base[t] + ((node[0] - self.chunk_lo[t][0]) * ny + node[1]) * nz + node[2]) & ti.static(self.pool_mask)
        return index

    @ti.func
    def _clear_scatter_window(self, t):
        """Zero chunk t's scatter window over its stencil box, the only nodes the grid update reads."""
        lo = self.chunk_lo[t]
        size = ti.max(self.chunk_hi[t] + 3 - lo, 0)
        zero = ti.Vector([0.0, 0.0, 0.0, 0.0])
        if ti.static(self.private):  # serial within the chunk's task: plain loops, rows contiguous in k
            for i in range(size[0]):
                for j in range(size[1]):
                    row = self._scatter_index(t, lo + ti.Vector([i, j, 0]))
                    for k in range(size[2]):
                        self.grid_mv[row + k] = zero
        else:  # top-level parallel loop on the GPU
            for flat in range(size[0] * size[1] * size[2]):
                k = flat % size[2]
                j = (flat // size[2]) % size[1]
                i = flat // (size[1] * size[2])
                self.grid_mv[self._scatter_index(t, lo + ti.Vector([i, j, k]))] = zero

    @ti.kernel
    def _p2g(self, dt: ti.f32):
        """P2G from the stored state into each chunk's scatter window (atomics into one grid on the GPU)."""
        if ti.static(self.private):
            for lane in range(CHUNK_STRIDE * self.n_chunks):
                if lane % CHUNK_STRIDE != 0:
                    continue
                t = lane // CHUNK_STRIDE
                self._clear_scatter_window(t)
                start, end = self._chunk_range(t)
                for p in range(start, end):
                    inside, base = self._cell_of(self.x[p])
                    if inside:
                        self._scatter(p, t, dt, self.x[p], self.v[p], self.Ct[p], self.FT[p], self.q[p], base)
        else:
            self._clear_scatter_window(0)
            for p in range(self.n):
                inside, base = self._cell_of(self.x[p])
                if inside:
                    self._scatter(p, 0, dt, self.x[p], self.v[p], self.Ct[p], self.FT[p], self.q[p], base)

    @ti.kernel
    def _grid_update(self, dt: ti.f32):
        """Merge the chunks' scatter windows over the active box, then velocity, gravity, contact."""
        self._union_box()
        n_box = self.box_size[None][0] * self.box_size[None][1] * self.box_size[None][2]
        for flat in range(n_box):
            node = self._box_node(flat)
            acc = ti.Vector([0.0, 0.0, 0.0, 0.0])
            for t in ti.static(range(max(self.n_chunks, 1))):  # only chunks whose stencils reach the node
                if all(node >= self.chunk_lo[t]) and all(node <= self.chunk_hi[t] + 2):
                    acc += self.grid_mv[self._scatter_index(t, node)]
            vel = ti.Vector([0.0, 0.0, 0.0])
            if acc[3] > 0.0:
                vel = ti.Vector([acc[0], acc[1], acc[2]]) / acc[3] + dt * self.gravity[None]
                if self.col_sdf[node] < 0.0:
                    vel = _collide(vel, self.col_n[node], self.col_mu[node])
            self.grid_v[self._grid_index(node)] = ti.Vector([vel[0], vel[1], vel[2], 0.0])

    @ti.func
    def _inside_elastic_range(self, F, m):
        """True if every singular value of F is surely in [1 - theta_c, 1 + theta_s] (no plastic flow).

        The squared singular values are the eigenvalues of F^T F, which Gershgorin's discs bound by
        diag_i -/+ sum_{j != i} |off_ij|: a cheap, exact sufficient test that skips the SVD for the
        (common) elastically strained particles.
        """
        B = F.transpose() @ F
        low = 1e30
        high = -1e30
        for i in ti.static(range(3)):
            radius = 0.0
            for j in ti.static(range(3)):
                if ti.static(i != j):
                    radius += ti.abs(B[i, j])
            low = ti.min(low, B[i, i] - radius)
            high = ti.max(high, B[i, i] + radius)
        lo = 1.0 - self.m_crit_c[m]
        hi = 1.0 + self.m_crit_s[m]
        return low >= lo * lo and high <= hi * hi

    @ti.func
    def _gather(self, p, dt):
        """G2P and update of one particle: stores its new (x, v, C, F, q) and returns (x, v)."""
        xp = self.x[p]
        vp = self.v[p]
        q = self.q[p]
        inside, base = self._cell_of(xp)
        if inside:
            # v_p = sum w_ijk v_ijk and the first moments s_d = sum w_ijk v_ijk o_d of the stencil
            # offsets o = (i, j, k), summed along k, then j, then i (4-wide: grid_v is (v, 0)).
            fx, w = self._weights(xp, base)
            b = self._grid_index(base)
            zero = ti.Vector([0.0, 0.0, 0.0, 0.0])
            v4, s0, s1, s2 = zero, zero, zero, zero
            for i in ti.static(range(3)):
                v_i, s1_i, s2_i = zero, zero, zero
                for j in ti.static(range(3)):
                    v_ij, s2_ij = zero, zero
                    for k in ti.static(range(3)):
                        g = self.grid_v[b + ti.static((i * self.grid_shape[1] + j) * self.grid_shape[2] + k)]
                        v_ij += w[k][2] * g
                        if ti.static(k > 0):
                            s2_ij += (k * w[k][2]) * g
                    v_i += w[j][1] * v_ij
                    if ti.static(j > 0):
                        s1_i += (j * w[j][1]) * v_ij
                    s2_i += w[j][1] * s2_ij
                v4 += w[i][0] * v_i
                if ti.static(i > 0):
                    s0 += (i * w[i][0]) * v_i
                s1 += w[i][0] * s1_i
                s2 += w[i][0] * s2_i
            vp = ti.Vector([v4[0], v4[1], v4[2]])
            # C = (4 / dx^2) sum w v (x_i - x_p)^T = (4 / dx) (S - v fx^T), S's columns the moments
            # s_d. C and F are stored transposed (their columns as rows) with a fourth lane
            # (zero, carried by grid_v's zero lane): C's columns are then the 4-wide moment sums
            # s_d - fx_d v, F's update column b <- column b + dt sum_c F[c, b] (column c of C) is
            # three row operations, and the compiler vectorises along lanes instead of shuffling.
            c = 4.0 / self.dx
            Ct = ti.Matrix.rows([c * (s0 - fx[0] * v4), c * (s1 - fx[1] * v4), c * (s2 - fx[2] * v4)])
            xp = xp + dt * vp
            FT = self.FT[p]
            FT = FT + dt * (_block(FT) @ Ct)  # F <- (I + dt C) F
            m = self.mat[p]
            viscous = self._is_kind(m, KIND_VISCOUS)
            if viscous:
                J = ti.max(_block(FT).determinant(), 1e-6)
                FT = _pad(ti.Matrix.identity(ti.f32, 3) * ti.pow(J, 1.0 / 3.0), 0.0)
            elif self._is_kind(m, KIND_CHUNKY):
                F = _block(FT).transpose()
                if not self._inside_elastic_range(F, m):
                    U, sig, V = ti.svd(F)
                    for d in ti.static(range(3)):
                        sig[d, d] = ti.min(ti.max(sig[d, d], 1.0 - self.m_crit_c[m]), 1.0 + self.m_crit_s[m])
                    FT = _pad((U @ sig @ V.transpose()).transpose(), 0.0)
            if not viscous:
                # Predict R with the substep's spin, the skew part of C (exact for a rigid rotation),
                # then correct towards the polar rotation of the new F (see `_rotation_step`).
                spin = ti.Vector([Ct[1, 2] - Ct[2, 1], Ct[2, 0] - Ct[0, 2], Ct[0, 1] - Ct[1, 0]])
                self.q[p] = _rotation_step(FT, _quat_increment(q, 1.0, (0.25 * dt) * spin))
            self.Ct[p] = Ct
            self.FT[p] = FT
        else:  # ballistic outside the grid (open boundary)
            vp = vp + dt * (self.gravity[None] + self.body_accel[self.body[p]])
            xp = xp + dt * vp
            for plane in ti.static(self.model.ground_planes):  # unrolled: planes are compile-time constants
                normal = ti.Vector(plane[0], ti.f32)
                depth = normal.dot(xp) - plane[1]
                if depth < 0.0:
                    xp -= depth * normal
                    vp = _collide(vp, normal, plane[2])
        self.x[p] = xp
        self.v[p] = vp
        return xp, vp

    @ti.kernel
    def _g2p_chunks(self, dt: ti.f32) -> ti.i32:
        """G2P and particle update on the CPU path; records each chunk's new stencil box and scatter
        window (what the next P2G clears and fills) and the frame's max speed. Returns 1 if the
        windows outgrew the pool: the particles must be sorted before the next P2G."""
        for lane in range(CHUNK_STRIDE * self.n_chunks):
            if lane % CHUNK_STRIDE != 0:
                continue
            t = lane // CHUNK_STRIDE
            lo = ti.Vector([1 << 30, 1 << 30, 1 << 30])
            hi = ti.Vector([-1, -1, -1])
            vmax2 = 0.0  # max |v|^2 (sqrt is monotonic: one square root a chunk)
            start, end = self._chunk_range(t)
            for p in range(start, end):
                xp, vp = self._gather(p, dt)
                vmax2 = ti.max(vmax2, vp.dot(vp))
                inside, base = self._cell_of(xp)
                if inside:
                    lo = ti.min(lo, base)
                    hi = ti.max(hi, base)
            self.chunk_lo[t] = lo
            self.chunk_hi[t] = hi
            self.chunk_vmax[t] = ti.sqrt(vmax2)
        for _ in range(1):
            for t in range(self.n_chunks):
                self.frame_vmax[None] = ti.max(self.frame_vmax[None], self.chunk_vmax[t])
            self.window_overflow[None] = self._place_windows()
        return self.window_overflow[None]

    @ti.kernel
    def _g2p_atomic(self, dt: ti.f32):
        """G2P and particle update on the GPU path; records the particles' stencil box and the
        frame's max speed with atomics."""
        self.chunk_lo[0] = ti.Vector([1 << 30, 1 << 30, 1 << 30])
        self.chunk_hi[0] = ti.Vector([-1, -1, -1])
        for p in range(self.n):
            xp, vp = self._gather(p, dt)
            ti.atomic_max(self.frame_vmax[None], vp.norm())
            inside, base = self._cell_of(xp)
            if inside:
                ti.atomic_min(self.chunk_lo[0], base)
                ti.atomic_max(self.chunk_hi[0], base)

    @ti.kernel
    def _reduce_vmax(self):
        self.frame_vmax[None] = 0.0
        for p in range(self.n):
            ti.atomic_max(self.frame_vmax[None], self.v[p].norm())

    @ti.kernel
    def _gather_canonical(self, which: ti.i32, out: ti.types.ndarray(dtype=ti.f32, ndim=2)):
        """Positions (`which` 0) or velocities (1) into `out` (N, 3), in canonical order."""
        for p in range(self.n):
            value = self.x[p]
            if which == 1:
                value = self.v[p]
            for d in ti.static(range(3)):
                out[self.pid[p], d] = value[d]

    @ti.kernel
    def _diagnostics(self):
        """Per-chunk sums: 0 KE, 1-3 momentum, 4 mass, 5 outside, 6 max speed, 7 min J, 8 max J, 9 non-finite."""
        chunks = ti.static(max(self.n_chunks, 1))
        for lane in range(CHUNK_STRIDE * chunks):
            if lane % CHUNK_STRIDE != 0:
                continue
            t = lane // CHUNK_STRIDE
            ke = ti.f64(0.0)
            px = ti.f64(0.0)
            py = ti.f64(0.0)
            pz = ti.f64(0.0)
            mass = ti.f64(0.0)
            outside = ti.f64(0.0)
            vmax = ti.f64(0.0)
            jmin = ti.f64(1e30)
            jmax = ti.f64(-1e30)
            bad = ti.f64(0.0)
            start, end = (self.n * t) // chunks, (self.n * (t + 1)) // chunks
            for p in range(start, end):
                m = ti.cast(self.m_rho[self.mat[p]] * self.p_vol, ti.f64)
                v = self.v[p]
                J = _block(self.FT[p]).determinant()
                finite = True
                for d in ti.static(range(3)):
                    finite = finite and not ti.math.isnan(self.x[p][d]) and not ti.math.isinf(self.x[p][d])
                    finite = finite and not ti.math.isnan(v[d]) and not ti.math.isinf(v[d])
                finite = finite and not ti.math.isnan(J) and not ti.math.isinf(J)
                if finite:
                    v64 = ti.cast(v, ti.f64)
                    ke += 0.5 * m * v64.dot(v64)
                    px += m * v64[0]
                    py += m * v64[1]
                    pz += m * v64[2]
                    vmax = ti.max(vmax, ti.cast(v.norm(), ti.f64))
                    jmin = ti.min(jmin, ti.cast(J, ti.f64))
                    jmax = ti.max(jmax, ti.cast(J, ti.f64))
                else:
                    bad += 1.0
                mass += m
                inside, base = self._cell_of(self.x[p])
                if not inside:
                    outside += 1.0
            self.diag[t, 0] = ke
            self.diag[t, 1] = px
            self.diag[t, 2] = py
            self.diag[t, 3] = pz
            self.diag[t, 4] = mass
            self.diag[t, 5] = outside
            self.diag[t, 6] = vmax
            self.diag[t, 7] = jmin
            self.diag[t, 8] = jmax
            self.diag[t, 9] = bad
