"""3D APIC liquid on a MAC grid in Taichi, with a variational pressure solve and rigid bodies
inside it (struct-of-arrays, compiled once per model).

Transfers: APIC, not a PIC/FLIP blend
-------------------------------------
Particles carry position x_p, velocity v_p and the affine matrix C_p (row a = the gradient of
velocity component a). APIC (Jiang et al. 2015) transfers conserve linear and angular momentum
and keep rotation (a FLIP blend keeps it too but adds particle noise that needs the PIC share
to damp, and PIC alone dissipates rotation): with trilinear weights w on the MAC faces,

- P2G: u_f = sum_p w_fp (v_pa + c_pa . (x_f - x_p)) / sum_p w_fp, as a scatter without float
  atomics: the cell-sorted particles are cut into `P2G_CHUNKS` chunks, each scattered serially
  into its own window of cells, the windows summed per cell in chunk order (MPM's design). It
  replaced a gather over each cell's 27 neighbour cells, which visited every particle 27 times
  and took 61 % of a substep (0.32 s of 0.52 s for the 130k-particle dam at 32^3 under load;
  the scatter's P2G is 3x faster there, the same fields to f32 rounding);
- G2P: v_pa = sum_f w_fp u_f, c_pa = sum_f grad w_fp u_f (exact for an affine field), x_p += dt v_p.
  Between a wall and the first row of faces along it (the quarter cell next to the tank's walls
  that particles may enter) the weights are clamped: the nearest faces' value, no gradient
  across. Unclamped, they extrapolated (1.25 u_0 - 0.25 u_1 at a quarter cell): a splash
  particle (no affine part) on a wall gave that back to the grid in P2G, so a film running up a
  wall faster than the liquid beside it sped itself up every substep (a dam break gained a third
  of its potential energy as it ran up the far wall at 16^3 and diverged at 32^3;
  tests/test_flip_dam_break.py).

One substep of length dt
------------------------
1. Jets add particles (seeded lattice discs, persistent rows); particles are counting-sorted by cell.
2. Solids: the colliders' signed distance (cached on the nodes) and each rigid body's body-frame
   signed distance at its pose give node phi; a face is open by the fraction w_f of its area
   outside every solid (from its 4 corners, Batty et al. 2007) and a covered face moves with
   its solid (static: 0; rigid: U + Omega x (x_f - X)).
3. P2G; body forces: u* = u + dt (g + a_push) on faces that received particles.
4. Liquid cells and ghost fluid: the particle density rho_c = sum_p w(x_c - x_p) / K_c (8 in the
   bulk; K_c is the part of the kernel outside solids and inside the domain, from the cells' open
   fractions, so a cell against a wall, a collider or a rigid body is not read as half empty)
   marks a cell liquid (and a cell mostly inside a solid next to one: never air against a wall) when rho_c > 4 (its centre is inside the liquid); the free surface lies
   where rho crosses 4, at theta = (rho_c - 4) / (rho_c - rho_n) of the way to an air
   neighbour (ghost-fluid Dirichlet p = 0 there, Gibou et al. 2002).
5. Implicit viscosity when nu > 0 (`solvers.viscosity`).
6. Pressure, variational (Batty, Bertails & Bridson 2007), one solve per substep: with
   P = dt p / (rho dx), the fluid face update u_f = u*_f + (P_L - P_R) and each rigid body's
   update V = V* + rho dx^3 M^-1 J^T P, incompressibility sum_f s_f (w_f u_f + (1 - w_f) u_s,f) = 0
   in every liquid cell gives the SPD system (A + rho dx^3 sum_b J_b M_b^-1 J_b^T) P = -(div* + J V*),
   solved by the shared MGPCG (`solvers.pressure`) to the preset's relative residual. J_b maps
   the body's 6-velocity to the flux it pushes through the faces it covers; rho dx^3 J_b^T P is
   the impulse the liquid gives the body, applied to MuJoCo as a wrench for the substep. The
   body is inside the solve, so it is stable at any density ratio (no added-mass instability).
   Volume correction (Kugelstadt et al. 2019): a liquid cell whose density exceeds the rest
   density by e gets the divergence target `VOLUME_CORRECTION` min(e, `MAX_DENSITY_EXCESS`) dx / (k dt),
   pushing clustered particles apart, so volume lost to drift comes back; the cap keeps a
   misread density next to thin solids from throwing particles at cells per substep. k is 1 on
   a frame's first try and the rerun's factor on the rule's substeps after a `TimeStepError`:
   the correction is a rate per second set by the time-step rule, which a rerun refines.
7. Velocities are extrapolated `EXTRAPOLATION_LAYERS` faces into the air; G2P; advection;
   particles inside a solid (or within `SOLID_MARGIN_CELLS` of it) are moved out along its
   normal and lose their velocity into it (relative to the solid); the domain is a closed tank.

Time-step rule (CFL, Bridson 2015): dt <= cfl dx / (u_max + sqrt(5 dx |g + a|)), u_max the fastest
particle, jet or rigid surface point; the second term bounds the speed gravity adds in a step.
The frame's rule at its start bounds every substep (rigid contacts included); each substep then
takes the rule again from the speeds the last one left, so a splash that speeds up within the frame
gets shorter substeps. Past `max_substeps_per_frame` a `SubstepLimitError` says why. A substep
can still speed particles up past the rule (a heavy body's impact: its impulse enters the pressure
solve at once); a frame whose fastest particle moved more than `MAX_REALISED_CFL` cells in a substep
raises `TimeStepError`, and `World` reruns it from its start with 2x, then 4x the substeps.

Limits
------
- One liquid per scene (one density in the pressure solve); no surface tension.
- Free-slip solid walls (the variational face weights); particles never leave the domain.
- Thin walls leak below about 2 cells (the colliders should be at least 2 dx thick).
- The volume correction's push on a frame's first try is set per substep in cells: over a large
  over-dense region it can add up past `MAX_REALISED_CFL` (Cereal at reference, seed 2, frame 1:
  2.67 cells; 0.57 with the correction off). The rerun's k shrinks it with the step (that frame:
  1.24 cells at 2x the substeps); a rerun that kept it per substep stayed at 2.2 cells at 4x.
- Momentum between a body and the liquid is exchanged equal and opposite on the grid, but the
  particles' face masses next to a body are not the variational rho dx^3 w_f, and the ghost-fluid
  surface is not conservative: the liquid gains too much momentum from a pushed body, an error
  falling with dx (tests/test_flip_physics.py: 29 % at 2.4 cells across a box, 18 % at 4.8).
- Buoyancy comes from the face fractions: a body a few cells across carries a few per cent of
  discretisation error in its displaced volume (a neutrally dense 3-cell box drifts at ~3 % of g).
- A particle in a cell below the surface density (a splash) carries no affine part: it keeps
  its velocity, not its velocity gradient (APIC's affine part amplified lone particles' jumps).
- Determinism: no float atomics (P2G chunks fixed in number and summed in order, gathers in
  canonical order, integer counts, deterministic reductions in the pressure solve): a run is bit-for-bit reproducible on one machine with any
  thread count on the CPU.
"""

# No `from __future__ import annotations`: Taichi reads kernel annotations at runtime.
import math
from dataclasses import dataclass

import numpy as np
import taichi as ti

from .common import CHUNK_STRIDE, DivergenceError, SubstepLimitError, TimeStepError
from .pressure import PressureSolver
from .viscosity import ImplicitViscosity

#: Rest particles per cell (2 per axis).
PARTICLES_PER_CELL = 8
#: Density threshold (of `PARTICLES_PER_CELL`) above which a cell centre is inside the liquid.
SURFACE_DENSITY = 0.5 * PARTICLES_PER_CELL
#: Fraction of a density excess the volume correction removes per substep, and the largest excess it acts on.
VOLUME_CORRECTION = 0.5
MAX_DENSITY_EXCESS = 0.5
#: Faces of extrapolated velocity around the liquid.
EXTRAPOLATION_LAYERS = 3
#: Particles are kept at least this many cells outside solids.
SOLID_MARGIN_CELLS = 0.05
#: A face open by less than this fraction is closed: incompressibility through a sliver of a face
#: next to a moving body would ask the liquid there for the body's speed / the fraction.
MIN_OPEN_FRACTION = 0.1
#: Smallest ghost-fluid fraction (caps the Dirichlet coefficient at 1 / this).
MIN_THETA = 0.2
#: Ceiling on the pressure solver's iterations per substep.
MAX_PRESSURE_ITERATIONS = 1000
#: A particle moving more than this many cells in a substep means the step failed (`TimeStepError`).
MAX_REALISED_CFL = 2.0
#: Least kernel open fraction a cell's density is divided by (a cell nearly inside a solid).
MIN_KERNEL_OPEN = 0.25
#: Particle chunks of the P2G scatter, each into its own window (fixed, not the core count: the
#: order of the sums, so every bit of a run, does not depend on the machine or thread count).
P2G_CHUNKS = 8
#: Node sdf value standing for "far outside every solid".
FAR = 1e6


@dataclass
class FlipModel:
    """What a run never changes: the grid, the particle rows and where they are born, the solids."""

    origin_m: np.ndarray  # (3,) the grid's lowest corner
    dx_m: float
    shape: tuple  # cells (nx, ny, nz)
    density_kg_m3: float
    kinematic_viscosity_m2_s: float
    gravity_m_s2: np.ndarray
    birth_position_m: np.ndarray  # (N, 3) float32: initial particles, then every jet's rows at their nozzle
    jet_rows: np.ndarray  # (J, 2) int: [start, stop) rows of each jet
    jet_disc: int  # particles per emitted layer (the same disc lattice for every jet)
    jet_centre_m: np.ndarray  # (J, 3)
    jet_direction: np.ndarray  # (J, 3) unit
    jet_speed_m_s: np.ndarray  # (J,)
    jet_window_s: np.ndarray  # (J, 2) start, stop
    static_sdf_nodes: np.ndarray  # (nx+1, ny+1, nz+1) float32 colliders' signed distance (FAR without colliders)
    n_initial: int  # rows alive at t = 0
    rigid: object = None  # `solvers.rigid.RigidModel` of the rigid bodies in the liquid, or None

    @property
    def n_rows(self) -> int:
        return len(self.birth_position_m)

    @property
    def spacing_m(self) -> float:
        return self.dx_m / 2.0


@dataclass(frozen=True)
class LiquidFrameStats:
    substeps: int
    dt_s: float
    limiting_term: str
    max_cfl: float  # realised max |v| dt / dx
    pressure_iterations: int  # the frame's largest
    pressure_residual: float  # the frame's largest relative residual reached
    pressure_pockets: int  # closed pockets pinned after a failed solve, summed over the frame's substeps
    viscosity_iterations: int
    particles: int  # alive
    liquid_volume_m3: float  # sum over cells of min(rho_c / rest, 1) dx^3
    kinetic_energy_j: float
    momentum_kg_m_s: tuple
    max_speed_m_s: float


@ti.func
def _hat(t):
    return ti.max(0.0, 1.0 - ti.abs(t))


@ti.func
def _triangle_fraction(a, b, c):
    """Fraction of a triangle's area where the linear interpolant of corner values a, b, c is < 0."""
    # sort so that a <= b <= c
    if a > b:
        a, b = b, a
    if b > c:
        b, c = c, b
    if a > b:
        a, b = b, a
    out = 0.0
    if c <= 0.0:
        out = 1.0
    elif a >= 0.0:
        out = 0.0
    elif b < 0.0:  # two inside: one minus the outside corner's triangle
        out = 1.0 - (c / (c - a)) * (c / (c - b))
    else:  # one inside
        out = (a / (a - b)) * (a / (a - c))
    return out


@ti.func
def _square_fraction(p00, p10, p11, p01):
    """Fraction of a square face inside solids (phi < 0) from its corner values: four triangles
    around the centre (the corners' mean), each linear."""
    m = 0.25 * (p00 + p10 + p11 + p01)
    return 0.25 * (_triangle_fraction(p00, p10, m) + _triangle_fraction(p10, p11, m)
                   + _triangle_fraction(p11, p01, m) + _triangle_fraction(p01, p00, m))


@ti.data_oriented
class FlipSolver:
    """A `FlipModel`'s dynamic state and its stepping (see the module docstring). Rigid bodies are
    stepped by the caller's `RigidSolver`, passed to `advance`."""

    def __init__(self, model: FlipModel, *, cfl: float = 0.8, pressure_tolerance: float = 1e-4,
                 max_substeps_per_frame: int = 2000):
        if not 0.0 < cfl <= 2.0:
            raise ValueError(f"cfl must be in (0, 2], got {cfl}")
        self.model = model
        self.cfl = float(cfl)
        self.pressure_tolerance = float(pressure_tolerance)
        self.max_substeps_per_frame = int(max_substeps_per_frame)
        nx, ny, nz = self.shape = tuple(int(n) for n in model.shape)
        self.n = model.n_rows
        self.n_cells = nx * ny * nz
        self.dx = float(model.dx_m)
        self.n_bodies = 0 if model.rigid is None else model.rigid.n_bodies
        self._build_fields()
        self._upload_static()
        self.gravity = np.asarray(model.gravity_m_s2, np.float64)
        self.accel = np.zeros(3)
        self.jet_scale = 1.0
        self.limiting_term = "motion"
        self.last_fluid_wrench = np.zeros((self.n_bodies, 6))
        self.reset(np.zeros(0, np.int64))

    # ------------------------------------------------------------------ fields
    def _build_fields(self) -> None:
        nx, ny, nz = self.shape
        n = max(self.n, 1)
        self.x = ti.Vector.field(3, ti.f32, shape=n)
        self.v = ti.Vector.field(3, ti.f32, shape=n)
        self.C = ti.Matrix.field(3, 3, ti.f32, shape=n)
        self.alive = ti.field(ti.i32, shape=n)
        self.birth = ti.Vector.field(3, ti.f32, shape=n)
        self.cell_of = ti.field(ti.i32, shape=n)
        self.sorted_ids = ti.field(ti.i32, shape=n)
        # particles in sorted (cell) order, copied once per substep so P2G reads them contiguously
        self.xs = ti.Vector.field(3, ti.f32, shape=n)
        self.vs = ti.Vector.field(3, ti.f32, shape=n)
        self.Cs = ti.Matrix.field(3, 3, ti.f32, shape=n)
        self.cell_start = ti.field(ti.i32, shape=self.n_cells + 1)
        self.cell_fill = ti.field(ti.i32, shape=self.n_cells)
        # P2G's per-chunk windows: chunk t's cells from window_lo[t] on, at window_offset[t] in `scatter`
        self.window_lo = ti.field(ti.i32, shape=P2G_CHUNKS)
        self.window_offset = ti.field(ti.i32, shape=P2G_CHUNKS)
        self.window_length = ti.field(ti.i32, shape=P2G_CHUNKS)
        # the windows overlap in at most one cell per chunk boundary, each reaches one stencil beyond
        self.scatter = ti.Vector.field(7, ti.f32, shape=self.n_cells + P2G_CHUNKS * (2 * (ny * nz + nz + 1) + 1))
        face_shapes = ((nx + 1, ny, nz), (nx, ny + 1, nz), (nx, ny, nz + 1))
        self.vel = [ti.field(ti.f32, shape=s) for s in face_shapes]
        self.vel_tmp = [ti.field(ti.f32, shape=s) for s in face_shapes]
        self.valid = [ti.field(ti.i8, shape=s) for s in face_shapes]
        self.valid_tmp = [ti.field(ti.i8, shape=s) for s in face_shapes]
        self.open = [ti.field(ti.f32, shape=s) for s in face_shapes]  # w_f, fraction outside solids
        self.solid_vel = [ti.field(ti.f32, shape=s) for s in face_shapes]
        self.owner = [ti.field(ti.i8, shape=s) for s in face_shapes]  # -1 static / none, else rigid body
        self.density = ti.field(ti.f32, shape=self.shape)
        self.cell_open = ti.field(ti.f32, shape=self.shape)  # fraction of each cell outside solids
        self.static_sdf = ti.field(ti.f32, shape=(nx + 1, ny + 1, nz + 1))
        self.node_sdf = ti.field(ti.f32, shape=(nx + 1, ny + 1, nz + 1))
        self.node_owner = ti.field(ti.i8, shape=(nx + 1, ny + 1, nz + 1))
        self.origin = ti.Vector.field(3, ti.f32, shape=())
        self.g = ti.Vector.field(3, ti.f32, shape=())
        self.vmax = ti.field(ti.f32, shape=())
        self.bad = ti.field(ti.i32, shape=())
        k = max(self.n_bodies, 1)
        self.body_pos = ti.Vector.field(3, ti.f32, shape=k)  # COM
        self.body_rot = ti.Matrix.field(3, 3, ti.f32, shape=k)  # body -> world
        self.body_lin = ti.Vector.field(3, ti.f32, shape=k)  # predicted velocity V*
        self.body_ang = ti.Vector.field(3, ti.f32, shape=k)
        self.body_radius = ti.field(ti.f32, shape=k)
        box = 1
        if self.n_bodies:
            rigid = self.model.rigid
            box = int(math.ceil(2.0 * float(rigid.bound_radius_m.max()) / self.dx)) + 4
            sizes = [int(np.prod(s.shape)) for s in rigid.sdf_m]
            self.sdf_offset = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int32)
            self.body_sdf = ti.field(ti.f32, shape=int(sum(sizes)))
            self.body_sdf_meta = ti.Vector.field(4, ti.f32, shape=k)  # origin xyz, dx
            self.body_sdf_dims = ti.Vector.field(4, ti.i32, shape=k)  # nx ny nz, offset
        self.rigid_box = box
        self.pressure = PressureSolver(self.shape, max_rigid_bodies=self.n_bodies, rigid_box=box if self.n_bodies else 0)
        self.viscosity = ImplicitViscosity(self, SURFACE_DENSITY) if self.model.kinematic_viscosity_m2_s > 0.0 else None

    def _upload_static(self) -> None:
        """The model's static arrays in one launch: a `from_numpy` per field is a kernel instance per
        field, each turned into IR and loaded from the cache again in every process."""
        m = self.model
        self.origin[None] = ti.Vector(np.asarray(m.origin_m, np.float32).tolist())
        k = max(self.n_bodies, 1)
        store = np.zeros(1, np.float32)
        meta, dims, radius = np.zeros((k, 4), np.float32), np.zeros((k, 4), np.int32), np.zeros(k, np.float32)
        if self.n_bodies:
            rigid = m.rigid
            store = np.concatenate([s.ravel() for s in rigid.sdf_m]).astype(np.float32)
            for b, grid in enumerate(rigid.sdf_m):
                meta[b, :3] = rigid.sdf_origin_m[b]
                meta[b, 3] = rigid.sdf_dx_m[b]
                dims[b, :3] = grid.shape
                dims[b, 3] = self.sdf_offset[b]
            radius[:] = rigid.bound_radius_m
        self._upload_static_arrays(np.asarray(m.static_sdf_nodes, np.float32), store, meta, dims, radius)

    @ti.kernel
    def _upload_static_arrays(self, static_sdf: ti.types.ndarray(dtype=ti.f32, ndim=3),
                              store: ti.types.ndarray(dtype=ti.f32, ndim=1), meta: ti.types.ndarray(dtype=ti.f32, ndim=2),
                              dims: ti.types.ndarray(dtype=ti.i32, ndim=2), radius: ti.types.ndarray(dtype=ti.f32, ndim=1)):
        for I in ti.grouped(self.static_sdf):
            self.static_sdf[I] = static_sdf[I]
        if ti.static(self.n_bodies > 0):
            for i in self.body_sdf:
                self.body_sdf[i] = store[i]
            for b in range(self.n_bodies):
                for c in ti.static(range(4)):
                    self.body_sdf_meta[b][c] = meta[b, c]
                    self.body_sdf_dims[b][c] = dims[b, c]
                self.body_radius[b] = radius[b]

    # ------------------------------------------------------------------ host API
    def reset(self, jitter_m: np.ndarray, velocity_m_s=(0.0, 0.0, 0.0)) -> None:
        """t = 0: the initial rows at their birth positions plus `jitter_m` ((N, 3) or empty),
        jets rewound; rows of jets are not alive."""
        birth = np.asarray(self.model.birth_position_m, np.float32)
        if len(jitter_m):
            birth = birth + np.asarray(jitter_m, np.float32)
        self._birth_now = birth
        alive = np.zeros(self.n, np.int32)
        alive[: self.model.n_initial] = 1
        v = np.zeros((self.n, 3), np.float32)
        v[: self.model.n_initial] = np.asarray(velocity_m_s, np.float32)
        self._load(birth, v, np.zeros((self.n, 3, 3), np.float32), alive)
        self.jet_length = np.zeros(len(self.model.jet_rows))  # liquid length each jet has pushed out
        self.jet_layers = np.zeros(len(self.model.jet_rows), np.int64)
        self.time_s = 0.0
        self.capacity_reached = False
        self._clear_grid()  # the pressure is the solves' warm start: part of the state, cleared with it

    @ti.kernel
    def _clear_grid(self):
        for f in ti.static(self.vel):
            for I in ti.grouped(f):
                f[I] = 0.0
        for I in ti.grouped(self.pressure.p):
            self.pressure.p[I] = 0.0

    def _load(self, x, v, C, alive) -> None:
        if self.n == 0:
            return
        birth = self._birth_now if len(self._birth_now) else np.zeros((self.n, 3), np.float32)
        self._load_particles(np.asarray(x, np.float32), np.asarray(v, np.float32), np.asarray(C, np.float32),
                             np.asarray(alive, np.int32), np.asarray(birth, np.float32), int(len(self._birth_now) > 0))

    @ti.kernel
    def _load_particles(self, x: ti.types.ndarray(dtype=ti.f32, ndim=2), v: ti.types.ndarray(dtype=ti.f32, ndim=2),
                        C: ti.types.ndarray(dtype=ti.f32, ndim=3), alive: ti.types.ndarray(dtype=ti.i32, ndim=1),
                        birth: ti.types.ndarray(dtype=ti.f32, ndim=2), with_birth: ti.i32):
        """Every row's state (and birth point, if `with_birth`) in one launch (see `_upload_static`)."""
        for p in range(self.n):
            for i in ti.static(range(3)):
                self.x[p][i] = x[p, i]
                self.v[p][i] = v[p, i]
                if with_birth != 0:
                    self.birth[p][i] = birth[p, i]
                for j in ti.static(range(3)):
                    self.C[p][i, j] = C[p, i, j]
            self.alive[p] = alive[p]

    @ti.kernel
    def _read_particles(self, x: ti.types.ndarray(dtype=ti.f32, ndim=2), v: ti.types.ndarray(dtype=ti.f32, ndim=2),
                        alive: ti.types.ndarray(dtype=ti.i32, ndim=1)):
        for p in range(self.n):
            for i in ti.static(range(3)):
                x[p, i] = self.x[p][i]
                v[p, i] = self.v[p][i]
            alive[p] = self.alive[p]

    def refresh_density(self, rigid=None) -> None:
        """Sort and P2G once without stepping, so the density (and `liquid_volume_m3`) describes
        the current particles (at reset, before the first substep)."""
        n_rigid = 0
        if rigid is not None:
            self._upload_poses(rigid.poses())
            n_rigid = self.n_bodies
        self.g[None] = ti.Vector([0.0, 0.0, 0.0])
        self._sort()
        self._solids(n_rigid)
        self._p2g(0.0)

    def set_forcing(self, accel_m_s2, jet_scale: float = 1.0) -> None:
        """Extra acceleration of the liquid (a push) and this frame's jet speed factor."""
        self.accel = np.asarray(accel_m_s2, np.float64)
        self.jet_scale = float(jet_scale)

    def particles(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(N, 3) positions, (N, 3) velocities and (N,) alive flags of every row, in one launch."""
        x, v, alive = np.empty((self.n, 3), np.float32), np.empty((self.n, 3), np.float32), np.empty(self.n, np.int32)
        if self.n:
            self._read_particles(x, v, alive)
        return x, v, alive.astype(bool)

    def positions(self) -> np.ndarray:
        return self.particles()[0]

    def velocities(self) -> np.ndarray:
        return self.particles()[1]

    def alive_rows(self) -> np.ndarray:
        return self.particles()[2]

    def get_state(self) -> dict:
        return {"x": self.positions(), "v": self.velocities(), "C": self.C.to_numpy()[: self.n],
                "alive": self.alive.to_numpy()[: self.n], "birth": self._birth_now.copy(),
                "jets": np.concatenate([self.jet_length, self.jet_layers.astype(np.float64), [self.time_s]]),
                "pressure": self.pressure.p.to_numpy()}  # the next solve's warm start

    def set_state(self, state: dict) -> None:
        self._birth_now = np.asarray(state["birth"], np.float32)
        self._load(state["x"], state["v"], state["C"], state["alive"])
        self.pressure.p.from_numpy(np.asarray(state["pressure"], np.float32))
        jets = np.asarray(state["jets"], np.float64)
        count = len(self.model.jet_rows)
        self.jet_length = jets[:count].copy()
        self.jet_layers = jets[count : 2 * count].astype(np.int64)
        self.time_s = float(jets[-1])

    # ------------------------------------------------------------------ time step
    def _speed_bound(self, extra_speed: float, rigid) -> tuple[float, str]:
        self.vmax[None] = 0.0
        self._reduce_vmax()
        speeds = {"motion": float(self.vmax[None]) + extra_speed}
        if len(self.model.jet_rows):
            speeds["jet"] = float(self.model.jet_speed_m_s.max()) * max(self.jet_scale, 0.0)
        if rigid is not None:
            velocity = rigid.velocities()
            speeds["rigid_motion"] = float((np.linalg.norm(velocity[:, :3], axis=1)
                                            + np.linalg.norm(velocity[:, 3:], axis=1) * self.model.rigid.bound_radius_m).max())
        term = max(speeds, key=speeds.get)
        return speeds[term], term

    def substeps_for_frame(self, frame_dt: float, extra_speed: float = 0.0, rigid=None) -> int:
        """Substeps of this frame by the CFL rule (module docstring); SubstepLimitError past the cap,
        DivergenceError if the state is not finite."""
        self._check_finite()
        speed, term = self._speed_bound(extra_speed, rigid)
        g = float(np.linalg.norm(self.gravity + self.accel))
        u_max = speed + math.sqrt(5.0 * self.dx * g)
        dt_max = self.cfl * self.dx / max(u_max, 1e-9)
        substeps = max(1, math.ceil(frame_dt / dt_max - 1e-9))
        if u_max < 1e-9:
            term = "motion"
        elif math.sqrt(5.0 * self.dx * g) > speed:
            term = "gravity"
        if rigid is not None:
            rigid_substeps, rigid_term = rigid.substeps_for_frame(frame_dt)
            if rigid_substeps > substeps:
                substeps, term = rigid_substeps, rigid_term
        self.limiting_term = term
        if substeps > self.max_substeps_per_frame:
            raise SubstepLimitError(
                f"the liquid needs {substeps} substeps this frame (|u|max {u_max:.3g} m/s at dx {self.dx:.3g} m, "
                f"cfl {self.cfl:g}), more than max_substeps_per_frame={self.max_substeps_per_frame}", term)
        return substeps

    def advance(self, frame_dt: float, substeps: int, rigid=None, wrench=None,
                time_step_factor: int = 1) -> LiquidFrameStats:
        """One frame of `substeps` substeps; with `rigid` (a `RigidSolver`), its bodies are inside
        the pressure solve and stepped by MuJoCo every substep (`wrench`: extra (R, 6) world wrench).

        `time_step_factor`: how many times the substeps of the time-step rule `substeps` is (a
        rerun); the volume correction per substep is divided by it, so its rate per second stays
        the rule's and the rerun refines the same equations in time."""
        correction = VOLUME_CORRECTION / time_step_factor
        dt_max = frame_dt / substeps  # the frame's rule at its start (rigid contacts included)
        gravity_speed = math.sqrt(5.0 * self.dx * float(np.linalg.norm(self.gravity + self.accel)))
        worst_iterations, worst_residual, visc_iterations, worst_cfl = 0, 0.0, 0, 0.0
        pockets = 0
        elapsed, taken = 0.0, 0
        while frame_dt - elapsed > 1e-9 * frame_dt:
            # the CFL rule again from this substep's speeds: a splash that speeds up within the
            # frame gets shorter substeps (deterministic: the speeds are)
            left = frame_dt - elapsed
            if not math.isfinite(float(self.vmax[None])):
                self._check_finite()  # raises, naming the particles
                raise DivergenceError("the liquid's speed became non-finite within the frame")
            dt_cfl = min(dt_max, self.cfl * self.dx / max(float(self.vmax[None]) + gravity_speed, 1e-9))
            dt = left / math.ceil(left / dt_cfl - 1e-9)
            taken += 1
            if taken > self.max_substeps_per_frame:
                raise SubstepLimitError(
                    f"the liquid sped up within the frame and needs more than max_substeps_per_frame="
                    f"{self.max_substeps_per_frame} substeps (|u|max {float(self.vmax[None]):.3g} m/s)", "motion")
            self._emit(dt)
            self._sort()
            g = self.gravity + self.accel
            self.g[None] = ti.Vector(g.astype(np.float32).tolist())
            predicted = None
            if rigid is not None:
                predicted = self._prepare_bodies(rigid, dt, g, wrench)
            self._solids(self.n_bodies if rigid is not None else 0)
            self._p2g(dt)
            self._liquid_cells()
            if self.viscosity is not None and self.model.kinematic_viscosity_m2_s > 0.0:
                visc_iterations = max(visc_iterations, self.viscosity.solve(dt, self.model.kinematic_viscosity_m2_s))
            self._pressure_system(dt, correction)
            n_rigid = self.n_bodies if rigid is not None else 0
            if n_rigid:
                self._rigid_jacobians(self.pressure.rigid_J, self.pressure.rigid_origin)
                self._upload_minv(rigid, dt)
            stats = self.pressure.solve(tolerance=self.pressure_tolerance, max_iterations=MAX_PRESSURE_ITERATIONS,
                                        warm_start=True, n_rigid=n_rigid)
            if not stats.converged:
                raise DivergenceError(
                    f"the liquid's pressure solve did not reach relative residual {self.pressure_tolerance:g} in "
                    f"{MAX_PRESSURE_ITERATIONS} iterations (reached {stats.relative_residual:.3g}): the liquid is in an "
                    "extreme state")
            worst_iterations = max(worst_iterations, stats.iterations)
            worst_residual = max(worst_residual, stats.relative_residual)
            pockets += stats.pockets
            if n_rigid:
                new_velocity = self._rigid_update(rigid, dt, predicted, wrench)
                self._set_body_velocity(new_velocity)
            self._project()
            self._extrapolate()
            if rigid is not None:
                self._set_poses(rigid)
            self._g2p(dt, n_rigid)
            self.vmax[None] = 0.0
            self._reduce_vmax()
            worst_cfl = max(worst_cfl, float(self.vmax[None]) * dt / self.dx)
            self.time_s += dt
            elapsed += dt
        self._check_finite()
        if not np.isfinite(worst_cfl):
            raise DivergenceError("the liquid's realised CFL number is not finite")
        if worst_cfl > MAX_REALISED_CFL:
            raise TimeStepError(
                f"liquid particles moved {worst_cfl:.3g} cells in one substep (limit {MAX_REALISED_CFL:g})")
        return self._stats(taken, frame_dt / taken, worst_iterations, worst_residual, pockets, visc_iterations, worst_cfl)

    # ------------------------------------------------------------------ jets
    def _emit(self, dt: float) -> None:
        m = self.model
        h = m.spacing_m
        for j, (start, stop) in enumerate(m.jet_rows):
            t0, t1 = m.jet_window_s[j]
            if not (t0 <= self.time_s < t1):
                continue
            speed = m.jet_speed_m_s[j] * max(self.jet_scale, 0.0)
            self.jet_length[j] += speed * dt
            layers = int(self.jet_length[j] / h)
            capacity = (stop - start) // m.jet_disc
            if layers > capacity:
                layers = capacity
                self.capacity_reached = True
            if layers > self.jet_layers[j]:
                first = start + int(self.jet_layers[j]) * m.jet_disc
                last = start + layers * m.jet_disc
                self._emit_rows(first, last, m.jet_disc, int(self.jet_layers[j]), float(self.jet_length[j]), float(h),
                                ti.Vector(m.jet_direction[j].astype(np.float32).tolist()), float(speed))
                self.jet_layers[j] = layers

    @ti.kernel
    def _emit_rows(self, first: ti.i32, last: ti.i32, disc: ti.i32, first_layer: ti.i32, length: ti.f32, h: ti.f32,
                   direction: ti.types.vector(3, ti.f32), speed: ti.f32):
        for r in range(first, last):
            layer = first_layer + (r - first) // disc
            self.x[r] = self.birth[r] + direction * (length - (layer + 0.5) * h)
            self.v[r] = direction * speed
            self.C[r] = ti.Matrix.zero(ti.f32, 3, 3)
            self.alive[r] = 1

    # ------------------------------------------------------------------ kernels
    @ti.func
    def _cell_index(self, xp):
        nx, ny, nz = ti.static(self.shape)
        g = (xp - self.origin[None]) / self.dx
        i = ti.min(ti.max(ti.cast(ti.floor(g[0]), ti.i32), 0), nx - 1)
        j = ti.min(ti.max(ti.cast(ti.floor(g[1]), ti.i32), 0), ny - 1)
        k = ti.min(ti.max(ti.cast(ti.floor(g[2]), ti.i32), 0), nz - 1)
        return ti.Vector([i, j, k])

    @ti.func
    def _flat(self, c):
        nx, ny, nz = ti.static(self.shape)
        return (c[0] * ny + c[1]) * nz + c[2]

    @ti.kernel
    def _sort(self):
        """Counting sort of the alive particles by cell, canonical (row) order within a cell."""
        for c in self.cell_fill:
            self.cell_fill[c] = 0
        for p in self.alive:
            self.cell_of[p] = -1
            if self.alive[p]:
                c = self._flat(self._cell_index(self.x[p]))
                self.cell_of[p] = c
                ti.atomic_add(self.cell_fill[c], 1)  # integer: exact in any order
        ti.loop_config(serialize=True)
        for _ in range(1):
            running = 0
            for c in range(self.n_cells):
                self.cell_start[c] = running
                running += self.cell_fill[c]
                self.cell_fill[c] = 0
            self.cell_start[self.n_cells] = running
            for p in range(self.x.shape[0]):
                c = self.cell_of[p]
                if c >= 0:
                    self.sorted_ids[self.cell_start[c] + self.cell_fill[c]] = p
                    self.cell_fill[c] += 1
        for s in range(self.cell_start[self.n_cells]):
            p = self.sorted_ids[s]
            self.xs[s] = self.x[p]
            self.vs[s] = self.v[p]
            self.Cs[s] = self.C[p]

    @ti.kernel
    def _p2g(self, dt: ti.f32):
        """APIC P2G as a scatter into `P2G_CHUNKS` private windows, merged in a fixed order: the
        sorted particles are cut into chunks of equal count, each chunk (one thread, serial)
        scatters into its own window of the flat cell range its particles' stencils reach
        (lane 0 its cells' centre density, 1-3 the weights and 4-6 the weighted velocities of
        their three low faces); each cell then sums the windows that hold it, chunk by chunk.
        No float atomics, the same sums whatever the thread count; then body forces."""
        nx, ny, nz = ti.static(self.shape)
        chunks = ti.static(P2G_CHUNKS)
        reach = ti.static(ny * nz + nz + 1)  # flat distance of a cell's farthest stencil neighbour
        total = self.cell_start[self.n_cells]
        ti.loop_config(serialize=True)
        for _ in range(1):
            offset = 0
            for t in range(chunks):
                first = total * t // chunks
                last = total * (t + 1) // chunks
                lo = 0
                length = 0
                if last > first:
                    lo = self.cell_of[self.sorted_ids[first]] - reach
                    length = self.cell_of[self.sorted_ids[last - 1]] + reach + 1 - lo
                self.window_lo[t] = lo
                self.window_offset[t] = offset
                self.window_length[t] = length
                offset += length
        dims = ti.Vector([nx, ny, nz])
        for lane in range(CHUNK_STRIDE * chunks):  # one chunk a thread-pool task (see common.CHUNK_STRIDE)
            if lane % CHUNK_STRIDE == 0:
                t = lane // CHUNK_STRIDE
                lo = self.window_lo[t]
                offset = self.window_offset[t]
                length = self.window_length[t]
                for q in range(length):
                    self.scatter[offset + q] = ti.Vector.zero(ti.f32, 7)
                for s in range(total * t // chunks, total * (t + 1) // chunks):
                    g = (self.xs[s] - self.origin[None]) / self.dx
                    base_c = ti.cast(ti.floor(g - 0.5), ti.i32)  # the cell whose centre is below, per axis
                    base_f = ti.cast(ti.floor(g), ti.i32)  # the face below
                    fc = g - 0.5 - ti.cast(base_c, ti.f32)
                    ff = g - ti.cast(base_f, ti.f32)
                    for o in ti.static(ti.grouped(ti.ndrange(2, 2, 2))):
                        J = base_c + o
                        q = (J[0] * ny + J[1]) * nz + J[2] - lo
                        if all(J >= 0) and all(J < dims) and 0 <= q < length:
                            w = 1.0
                            for d in ti.static(range(3)):
                                w *= fc[d] if o[d] else 1.0 - fc[d]
                            self.scatter[offset + q][0] += w
                    for a in ti.static(range(3)):
                        base = base_c
                        base[a] = base_f[a]
                        f = fc
                        f[a] = ff[a]
                        row = ti.Vector([self.Cs[s][a, 0], self.Cs[s][a, 1], self.Cs[s][a, 2]])
                        va = self.vs[s][a]
                        for o in ti.static(ti.grouped(ti.ndrange(2, 2, 2))):
                            J = base + o
                            q = (J[0] * ny + J[1]) * nz + J[2] - lo
                            if all(J >= 0) and all(J < dims) and 0 <= q < length:  # face index n: the high wall
                                w = 1.0
                                for d in ti.static(range(3)):
                                    w *= f[d] if o[d] else 1.0 - f[d]
                                # from the face to the particle, in cells: f (or f - 1) per axis
                                dpf = f - ti.cast(o, ti.f32)
                                self.scatter[offset + q][1 + a] += w
                                self.scatter[offset + q][4 + a] += w * (va - self.dx * row.dot(dpf))
        for I in ti.grouped(self.density):
            flat = (I[0] * ny + I[1]) * nz + I[2]
            acc = ti.Vector.zero(ti.f32, 7)
            for t in ti.static(range(chunks)):  # in chunk order
                q = flat - self.window_lo[t]
                if 0 <= q < self.window_length[t]:
                    acc += self.scatter[self.window_offset[t] + q]
            self.density[I] = acc[0] / ti.max(self._kernel_open(I), MIN_KERNEL_OPEN)
            for a in ti.static(range(3)):
                u = 0.0
                valid = 0
                if acc[1 + a] > 0.0:
                    u = acc[4 + a] / acc[1 + a] + dt * self.g[None][a]
                    valid = 1
                self.vel[a][I] = u
                self.valid[a][I] = ti.cast(valid, ti.i8)
        for a in ti.static(range(3)):  # the domain's high walls (no cell above them): overwritten by the walls
            for I in ti.grouped(self.vel[a]):
                if I[a] == ti.static((nx, ny, nz)[a]):
                    self.vel[a][I] = 0.0
                    self.valid[a][I] = ti.i8(0)

    @ti.func
    def _kernel_open(self, I):
        """The part of cell I's density kernel outside solids and inside the domain: the hat's mass
        per axis is 1/8, 3/4, 1/8 over the cell and its two neighbours, each neighbour counted by
        its open fraction (0 beyond the domain's walls)."""
        nx, ny, nz = ti.static(self.shape)
        total = 0.0
        for o in ti.static(ti.grouped(ti.ndrange(3, 3, 3))):
            J = I + o - 1
            if 0 <= J[0] < nx and 0 <= J[1] < ny and 0 <= J[2] < nz:
                w = 1.0
                for d in ti.static(range(3)):
                    w *= 0.75 if o[d] == 1 else 0.125
                total += w * self.cell_open[J]
        return total

    @ti.func
    def _body_sdf(self, b, xw):
        """Signed distance of world point `xw` to rigid body b at its current pose (FAR outside its grid)."""
        r = self.body_rot[b].transpose() @ (xw - self.body_pos[b])
        meta = self.body_sdf_meta[b]
        dims = self.body_sdf_dims[b]
        g = (r - ti.Vector([meta[0], meta[1], meta[2]])) / meta[3]
        out = FAR
        if g[0] >= 0 and g[1] >= 0 and g[2] >= 0 and g[0] < dims[0] - 1 and g[1] < dims[1] - 1 and g[2] < dims[2] - 1:
            base = ti.cast(ti.floor(g), ti.i32)
            f = g - ti.cast(base, ti.f32)
            out = 0.0
            for o in ti.static(ti.grouped(ti.ndrange(2, 2, 2))):
                n = base + o
                w = (f[0] if o[0] else 1.0 - f[0]) * (f[1] if o[1] else 1.0 - f[1]) * (f[2] if o[2] else 1.0 - f[2])
                out += w * self.body_sdf[dims[3] + (n[0] * dims[1] + n[1]) * dims[2] + n[2]]
        return out

    @ti.kernel
    def _solids(self, n_rigid: ti.i32):
        """Node signed distance (nearest solid), face open fractions and solid face velocities."""
        for I in ti.grouped(self.node_sdf):
            phi = self.static_sdf[I]
            owner = -1
            xw = self.origin[None] + ti.cast(I, ti.f32) * self.dx
            if ti.static(self.n_bodies > 0):
                for b in range(n_rigid):
                    if (xw - self.body_pos[b]).norm() < self.body_radius[b] + 2.0 * self.dx:
                        pb = self._body_sdf(b, xw)
                        if pb < phi:
                            phi = pb
                            owner = b
            self.node_sdf[I] = phi
            self.node_owner[I] = ti.cast(owner, ti.i8)
        for I in ti.grouped(self.cell_open):
            mean = 0.0
            for o in ti.static(ti.grouped(ti.ndrange(2, 2, 2))):
                mean += 0.125 * self.node_sdf[I + o]
            self.cell_open[I] = ti.min(ti.max(0.5 + mean / self.dx, 0.0), 1.0)
        nx, ny, nz = ti.static(self.shape)
        dims = ti.Vector([nx, ny, nz])
        for a in ti.static(range(3)):
            b1 = ti.static((a + 1) % 3)
            b2 = ti.static((a + 2) % 3)
            e1 = ti.Vector.unit(3, b1, ti.i32)
            e2 = ti.Vector.unit(3, b2, ti.i32)
            for I in ti.grouped(self.vel[a]):
                p00 = self.node_sdf[I]
                p10 = self.node_sdf[I + e1]
                p11 = self.node_sdf[I + e1 + e2]
                p01 = self.node_sdf[I + e2]
                w = 1.0 - _square_fraction(p00, p10, p11, p01)
                if I[a] == 0 or I[a] == dims[a] or w < MIN_OPEN_FRACTION:
                    w = 0.0  # the domain's walls; a sliver of a face is closed (see MIN_OPEN_FRACTION)
                self.open[a][I] = w
                # the solid that covers the face: its deepest corner's
                owner = ti.cast(self.node_owner[I], ti.i32)
                deepest = p00
                for corner in ti.static(range(3)):
                    n = I + (e1 if corner == 0 else (e1 + e2 if corner == 1 else e2))
                    if self.node_sdf[n] < deepest:
                        deepest = self.node_sdf[n]
                        owner = ti.cast(self.node_owner[n], ti.i32)
                self.owner[a][I] = ti.cast(owner, ti.i8)
                us = 0.0
                if owner >= 0:
                    xf = self.origin[None] + (ti.cast(I, ti.f32) + 0.5) * self.dx
                    xf[a] -= 0.5 * self.dx
                    vel = self.body_lin[owner] + self.body_ang[owner].cross(xf - self.body_pos[owner])
                    us = vel[a]
                self.solid_vel[a][I] = us

    @ti.func
    def _is_liquid(self, I):
        nx, ny, nz = ti.static(self.shape)
        inside = 0 <= I[0] < nx and 0 <= I[1] < ny and 0 <= I[2] < nz
        out = False
        if inside:
            out = self.pressure.mask[I] == 1
        return out

    @ti.kernel
    def _liquid_cells(self):
        """Liquid where the density exceeds the surface value; a cell mostly inside a solid next to
        such a cell is liquid too (the liquid extends into solids, as Batty's level set does), never
        air: an air cell there would put p = 0 against the wall and drain the liquid into it."""
        nx, ny, nz = ti.static(self.shape)
        for I in ti.grouped(self.density):
            liquid = self.density[I] > SURFACE_DENSITY
            if not liquid and self.cell_open[I] < 0.5:
                for d in ti.static(range(3)):
                    for side in ti.static((-1, 1)):
                        J = I + side * ti.Vector.unit(3, d, ti.i32)
                        if 0 <= J[d] < ti.static((nx, ny, nz)[d]):
                            if self.density[J] > SURFACE_DENSITY:
                                liquid = True
            self.pressure.mask[I] = ti.cast(1 if liquid else 0, ti.i8)

    @ti.func
    def _theta(self, liquid, air):
        """Fraction of the way from a liquid cell centre to an air neighbour's at which the density crosses the surface value."""
        rl = self.density[liquid]
        ra = 0.0
        nx, ny, nz = ti.static(self.shape)
        if 0 <= air[0] < nx and 0 <= air[1] < ny and 0 <= air[2] < nz:
            ra = self.density[air]
        return ti.max((rl - SURFACE_DENSITY) / ti.max(rl - ra, 1e-6), MIN_THETA)

    @ti.kernel
    def _pressure_system(self, dt: ti.f32, correction: ti.f32):
        """Face coefficients (w, or w / theta to air) and the right-hand side -(div* - target)."""
        for a in ti.static(range(3)):
            coef = ti.static((self.pressure.coef_x, self.pressure.coef_y, self.pressure.coef_z)[a])
            for I in ti.grouped(self.vel[a]):
                left = I - ti.Vector.unit(3, a, ti.i32)
                lw = self._is_liquid(left)
                rw = self._is_liquid(I)
                c = 0.0
                w = self.open[a][I]
                if lw and rw:
                    c = w
                elif lw:
                    c = w / self._theta(left, I)
                elif rw:
                    c = w / self._theta(I, left)
                coef[I] = c
        nx, ny, nz = ti.static(self.shape)
        for I in ti.grouped(self.density):
            div = 0.0
            for a in ti.static(range(3)):
                e = ti.Vector.unit(3, a, ti.i32)
                lo = I
                hi = I + e
                wl = self.open[a][lo]
                wh = self.open[a][hi]
                div += wh * self.vel[a][hi] + (1.0 - wh) * self.solid_vel[a][hi]
                div -= wl * self.vel[a][lo] + (1.0 - wl) * self.solid_vel[a][lo]
            # any liquid cell denser than the rest density is compressed (a surface cell reads low, never high)
            excess = ti.min(ti.max(self.density[I] / PARTICLES_PER_CELL - 1.0, 0.0), MAX_DENSITY_EXCESS)
            target = correction * excess / dt
            # div is in face-velocity units (dx times the divergence): the target too
            self.pressure.rhs[I] = -(div - target * self.dx) if self.pressure.mask[I] else 0.0

    @ti.kernel
    def _rigid_jacobians(self, J: ti.template(), origin: ti.template()):
        """J_b (cells x 6) on each body's box: sum over its faces covered by b of s_f (1 - w_f) [e_f, r_f x e_f].
        Its own rigid velocity term was put into the right-hand side through the solid face velocities."""
        B = ti.static(self.rigid_box)
        for b in range(self.n_bodies):
            base = ti.cast(ti.floor((self.body_pos[b] - self.origin[None]) / self.dx), ti.i32) - B // 2
            origin[b] = base
        for b, i, j, k in ti.ndrange(self.n_bodies, B, B, B):
            I = origin[b] + ti.Vector([i, j, k])
            row = ti.Vector.zero(ti.f32, 6)
            if self._is_liquid(I):
                for a in ti.static(range(3)):
                    e = ti.Vector.unit(3, a, ti.i32)
                    ef = ti.Vector.unit(3, a, ti.f32)
                    for side in ti.static(range(2)):
                        F = I + e * side
                        s = 1.0 if side == 1 else -1.0
                        if ti.cast(self.owner[a][F], ti.i32) == b:
                            xf = self.origin[None] + (ti.cast(F, ti.f32) + 0.5) * self.dx
                            xf[a] -= 0.5 * self.dx
                            cover = s * (1.0 - self.open[a][F])
                            r = xf - self.body_pos[b]
                            ang = r.cross(ef)
                            row += cover * ti.Vector([ef[0], ef[1], ef[2], ang[0], ang[1], ang[2]])
            J[b, i, j, k] = row

    def _prepare_bodies(self, rigid, dt: float, g: np.ndarray, wrench) -> np.ndarray:
        """Upload each body's pose and predicted velocity V* = V + dt (g + F_extra / m)."""
        poses = rigid.poses()
        velocity = rigid.velocities().copy()
        predicted = velocity.copy()
        predicted[:, :3] += dt * g  # MuJoCo's gravity is the scene's; pushes on bodies come as `wrench`
        if wrench is not None:
            predicted[:, :3] += dt * wrench[:, :3] / self.model.rigid.mass_kg[:, None]
            predicted[:, 3:] += dt * np.linalg.solve(self._inertia_world(rigid), wrench[:, 3:, None])[..., 0]
        self._upload_poses(poses, predicted)
        return predicted

    def _upload_poses(self, poses: np.ndarray, velocities: np.ndarray | None = None) -> None:
        """Bodies' COM positions and rotations (and predicted velocities, if given) in one launch."""
        from ..geometry.rotation import quaternion_matrices

        with_velocity = velocities is not None
        velocities = velocities if with_velocity else np.zeros((len(poses), 6))
        rows = np.concatenate([poses[:, :3], quaternion_matrices(poses[:, 3:]).reshape(-1, 9), velocities[:, :6]], axis=1)
        self._upload_body_rows(rows.astype(np.float32), int(with_velocity))

    @ti.kernel
    def _upload_body_rows(self, rows: ti.types.ndarray(dtype=ti.f32, ndim=2), with_velocity: ti.i32):
        """Each body's row: position (3), rotation (9, row-major), linear and angular velocity (3 + 3)."""
        for b in range(rows.shape[0]):
            for i in ti.static(range(3)):
                self.body_pos[b][i] = rows[b, i]
                if with_velocity != 0:
                    self.body_lin[b][i] = rows[b, 12 + i]
                    self.body_ang[b][i] = rows[b, 15 + i]
                for j in ti.static(range(3)):
                    self.body_rot[b][i, j] = rows[b, 3 + 3 * i + j]

    def _set_poses(self, rigid) -> None:
        self._upload_poses(rigid.poses())

    @staticmethod
    def _inertia_world(rigid) -> np.ndarray:
        from ..geometry.rotation import quaternion_matrices

        R = quaternion_matrices(rigid.poses()[:, 3:])
        return np.einsum("rij,rjk,rlk->ril", R, rigid.inertia_body_kg_m2, R)

    def _upload_minv(self, rigid, dt: float) -> None:
        scale = self.model.density_kg_m3 * self.dx**3
        minv = np.zeros((self.n_bodies, 6, 6))
        minv[:, :3, :3] = np.eye(3) / self.model.rigid.mass_kg[:, None, None]
        minv[:, 3:, 3:] = np.linalg.inv(self._inertia_world(rigid))
        self.pressure.rigid_minv.from_numpy((scale * minv).astype(np.float32))

    def _rigid_update(self, rigid, dt: float, predicted: np.ndarray, wrench) -> np.ndarray:
        """Step MuJoCo with the liquid's impulse (and `wrench`) as a wrench over dt; returns the
        solved velocities V = V* + M^-1 rho dx^3 J^T P the covered faces move with."""
        scale = self.model.density_kg_m3 * self.dx**3
        impulse = np.array([self.pressure.rigid_impulse(b) for b in range(self.n_bodies)]) * scale
        applied = impulse / dt
        if wrench is not None:
            applied = applied + wrench
        self.last_fluid_wrench = impulse / dt
        solved = predicted.copy()
        solved[:, :3] += impulse[:, :3] / self.model.rigid.mass_kg[:, None]
        solved[:, 3:] += np.linalg.solve(self._inertia_world(rigid), impulse[:, 3:, None])[..., 0]
        rigid.step(dt, applied)
        return solved

    def _set_body_velocity(self, velocity: np.ndarray) -> None:
        self.body_lin.from_numpy(velocity[:, :3].astype(np.float32))
        self.body_ang.from_numpy(velocity[:, 3:].astype(np.float32))

    @ti.kernel
    def _project(self):
        """u = u* + (P_L - P_R) (ghost values at air faces), covered faces take their solid's velocity
        (the solved rigid velocity), and what is valid for extrapolation."""
        for a in ti.static(range(3)):
            for I in ti.grouped(self.vel[a]):
                left = I - ti.Vector.unit(3, a, ti.i32)
                lw = self._is_liquid(left)
                rw = self._is_liquid(I)
                w = self.open[a][I]
                if w > 0.0 and (lw or rw):
                    pl = self.pressure.p[left] if lw else 0.0
                    pr = self.pressure.p[I] if rw else 0.0
                    if lw and not rw:
                        pr = pl * (1.0 - 1.0 / self._theta(left, I))
                    elif rw and not lw:
                        pl = pr * (1.0 - 1.0 / self._theta(I, left))
                    self.vel[a][I] += pl - pr
                    self.valid[a][I] = ti.i8(1)
                if w <= 0.0:
                    self.vel[a][I] = self.solid_vel[a][I]
                    self.valid[a][I] = ti.i8(1)

    @ti.kernel
    def _extrapolate_layer(self):
        for a in ti.static(range(3)):
            for I in ti.grouped(self.vel[a]):
                self.vel_tmp[a][I] = self.vel[a][I]
                self.valid_tmp[a][I] = self.valid[a][I]
                if not self.valid[a][I]:
                    total = 0.0
                    count = 0
                    for d in ti.static(range(3)):
                        for side in ti.static((-1, 1)):
                            J = I + side * ti.Vector.unit(3, d, ti.i32)
                            if 0 <= J[d] < self.vel[a].shape[d] and self.valid[a][J]:
                                total += self.vel[a][J]
                                count += 1
                    if count > 0:
                        self.vel_tmp[a][I] = total / count
                        self.valid_tmp[a][I] = ti.i8(1)
            for I in ti.grouped(self.vel[a]):
                self.vel[a][I] = self.vel_tmp[a][I]
                self.valid[a][I] = self.valid_tmp[a][I]

    def _extrapolate(self) -> None:
        for _ in range(EXTRAPOLATION_LAYERS):
            self._extrapolate_layer()

    @ti.func
    def _static_sdf_at(self, xp):
        """Trilinear colliders' signed distance at a point (clamped to the grid)."""
        nx, ny, nz = ti.static(self.shape)
        g = (xp - self.origin[None]) / self.dx
        base = ti.Vector([0, 0, 0])
        for d in ti.static(range(3)):
            base[d] = ti.min(ti.max(ti.cast(ti.floor(g[d]), ti.i32), 0), ti.static((nx, ny, nz)[d]) - 1)
        f = g - ti.cast(base, ti.f32)
        out = 0.0
        for o in ti.static(ti.grouped(ti.ndrange(2, 2, 2))):
            w = (f[0] if o[0] else 1.0 - f[0]) * (f[1] if o[1] else 1.0 - f[1]) * (f[2] if o[2] else 1.0 - f[2])
            out += w * self.static_sdf[base + o]
        return out

    @ti.func
    def _solid_distance(self, xp, n_rigid):
        """(distance, owner) of the nearest solid at xp: -1 for the colliders, else the rigid body."""
        phi = self._static_sdf_at(xp)
        owner = -1
        if ti.static(self.n_bodies > 0):
            for b in range(n_rigid):
                if (xp - self.body_pos[b]).norm() < self.body_radius[b] + self.dx:
                    pb = self._body_sdf(b, xp)
                    if pb < phi:
                        phi = pb
                        owner = b
        return phi, owner

    @ti.func
    def _solid_normal(self, xp, owner):
        """(outward normal, surface velocity) of solid `owner` at xp (central differences of its sdf)."""
        h = 0.25 * self.dx
        grad = ti.Vector.zero(ti.f32, 3)
        for d in ti.static(range(3)):
            e = ti.Vector.unit(3, d, ti.f32) * h
            hi = 0.0
            lo = 0.0
            if owner < 0:
                hi = self._static_sdf_at(xp + e)
                lo = self._static_sdf_at(xp - e)
            elif ti.static(self.n_bodies > 0):
                hi = self._body_sdf(owner, xp + e)
                lo = self._body_sdf(owner, xp - e)
            grad[d] = hi - lo
        normal = grad / ti.max(grad.norm(), 1e-12)
        velocity = ti.Vector.zero(ti.f32, 3)
        if ti.static(self.n_bodies > 0):
            if owner >= 0:
                velocity = self.body_lin[owner] + self.body_ang[owner].cross(xp - self.body_pos[owner])
        return normal, velocity

    @ti.kernel
    def _g2p(self, dt: ti.f32, n_rigid: ti.i32):
        """APIC G2P, advection, solids and the tank's walls."""
        nx, ny, nz = ti.static(self.shape)
        dims = ti.Vector([nx, ny, nz])
        lo_wall = self.origin[None] + 0.25 * self.dx
        hi_wall = self.origin[None] + (ti.cast(dims, ti.f32) - 0.25) * self.dx
        for p in self.x:
            if self.alive[p]:
                gpos = (self.x[p] - self.origin[None]) / self.dx
                v = ti.Vector.zero(ti.f32, 3)
                C = ti.Matrix.zero(ti.f32, 3, 3)
                for a in ti.static(range(3)):
                    ga = gpos - 0.5
                    ga[a] += 0.5
                    base = ti.cast(ti.floor(ga), ti.i32)
                    for d in ti.static(range(3)):
                        top = dims[d] - 1 if d != a else dims[d]
                        base[d] = ti.min(ti.max(base[d], 0), top - 1)
                    # between a wall and the first row of faces along it (a quarter cell from the
                    # wall), hold the face value: an unclamped f there extrapolates (weights 1.25 and
                    # -0.25), and a fast film on the wall fed that back into the grid every substep
                    f_raw = ga - ti.cast(base, ti.f32)
                    f = ti.min(ti.max(f_raw, 0.0), 1.0)
                    slope = ti.Vector([1.0 if f_raw[d] == f[d] else 0.0 for d in ti.static(range(3))])
                    for o in ti.static(ti.grouped(ti.ndrange(2, 2, 2))):
                        wx = f[0] if o[0] else 1.0 - f[0]
                        wy = f[1] if o[1] else 1.0 - f[1]
                        wz = f[2] if o[2] else 1.0 - f[2]
                        u = self.vel[a][base + o]
                        v[a] += wx * wy * wz * u
                        sx = slope[0] if o[0] else -slope[0]
                        sy = slope[1] if o[1] else -slope[1]
                        sz = slope[2] if o[2] else -slope[2]
                        C[a, 0] += sx * wy * wz * u / self.dx
                        C[a, 1] += wx * sy * wz * u / self.dx
                        C[a, 2] += wx * wy * sz * u / self.dx
                if self.density[self._cell_index(self.x[p])] <= SURFACE_DENSITY:
                    C = ti.Matrix.zero(ti.f32, 3, 3)  # a splash: no affine part (it amplifies a lone particle's jumps)
                x = self.x[p] + dt * v
                phi, owner = self._solid_distance(x, n_rigid)
                margin = SOLID_MARGIN_CELLS * self.dx
                if phi < margin:
                    normal, vs = self._solid_normal(x, owner)
                    x += (margin - phi) * normal
                    vn = (v - vs).dot(normal)
                    if vn < 0.0:
                        v -= vn * normal
                for d in ti.static(range(3)):
                    if x[d] < lo_wall[d]:
                        x[d] = lo_wall[d]
                        v[d] = ti.max(v[d], 0.0)
                    if x[d] > hi_wall[d]:
                        x[d] = hi_wall[d]
                        v[d] = ti.min(v[d], 0.0)
                self.x[p] = x
                self.v[p] = v
                self.C[p] = C

    def _check_finite(self) -> None:
        self.bad[None] = 0
        self._count_nonfinite()
        if self.bad[None]:
            raise DivergenceError(f"{self.bad[None]} liquid particles have non-finite positions or velocities")

    @ti.kernel
    def _count_nonfinite(self):
        for p in self.x:
            if self.alive[p]:
                ok = True
                for d in ti.static(range(3)):
                    ok = ok and not ti.math.isnan(self.x[p][d]) and not ti.math.isinf(self.x[p][d])
                    ok = ok and not ti.math.isnan(self.v[p][d]) and not ti.math.isinf(self.v[p][d])
                if not ok:
                    ti.atomic_add(self.bad[None], 1)

    @ti.kernel
    def _reduce_vmax(self):
        for p in self.v:
            if self.alive[p]:
                ti.atomic_max(self.vmax[None], self.v[p].norm())  # max is exact in any order

    # ------------------------------------------------------------------ telemetry
    def liquid_volume_m3(self) -> float:
        rho = self.density.to_numpy().astype(np.float64)
        return float(np.minimum(rho / PARTICLES_PER_CELL, 1.0).sum() * self.dx**3)

    def _stats(self, substeps, dt, iterations, residual, pockets, visc_iterations, cfl) -> LiquidFrameStats:
        _, v, alive = self.particles()
        v = v[alive].astype(np.float64)
        mass = self.model.density_kg_m3 * self.model.spacing_m**3
        return LiquidFrameStats(
            substeps=substeps, dt_s=dt, limiting_term=self.limiting_term, max_cfl=cfl,
            pressure_iterations=iterations, pressure_residual=residual, pressure_pockets=pockets,
            viscosity_iterations=visc_iterations,
            particles=int(alive.sum()), liquid_volume_m3=self.liquid_volume_m3(),
            kinetic_energy_j=float(0.5 * mass * (v**2).sum()),
            momentum_kg_m_s=tuple(float(c) for c in mass * v.sum(axis=0)),
            max_speed_m_s=float(np.linalg.norm(v, axis=1).max(initial=0.0)),
        )
