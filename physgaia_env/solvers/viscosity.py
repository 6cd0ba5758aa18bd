"""Implicit, variational viscosity on the liquid's MAC grid (Batty & Bridson 2008, simplified).

One backward-Euler step of the Navier-Stokes viscous term with the symmetric stress: the face
velocities u minimise

    (rho / 2) |u - u*|^2 + (dt / 2) Phi(u),   Phi = sum_cells 2 mu (d_a u_a)^2 + sum_edges mu (d_a u_b + d_b u_a)^2,

so (I + dt nu D^T W D) u = u* with nu = mu / rho the kinematic viscosity, D the strain rates
(diagonal ones at cell centres, shear ones at cell edges) and W their weights: 2 for a liquid
cell, 1 for an edge whose four cells are all liquid or solid. The symmetric stress (not the
velocity Laplacian) leaves rigid rotation free of viscous torque; the step is unconditionally
stable, so nu = 10 m^2/s (the Hanok snow) costs a linear solve, not the ~1000 explicit substeps
per frame its explicit limit dx^2 / (6 nu) would need.

Boundaries: faces inside colliders and rigid bodies keep their solid's velocity (no-slip,
Dirichlet, moved to the right-hand side); the domain's walls are free-slip (no shear stress: the
edges on them are dropped), as they are for the pressure, so a tank's walls add no drag (a scene
whose liquid must stick to the ground puts the ground collider inside the grid). The free surface is
traction-free only approximately: edges that touch an air cell are dropped (Batty & Bridson
weight them by their liquid fraction; dropping them makes the surface a little too free).

Solved by conjugate gradients with a Jacobi preconditioner to `TOLERANCE` relative residual,
with deterministic reductions (per-slice partial sums, summed in a fixed order): the same bits
for any thread count.
"""

# No `from __future__ import annotations`: Taichi reads kernel annotations at runtime.
import taichi as ti

from .common import DivergenceError

#: Relative residual the viscous solve reaches.
TOLERANCE = 1e-5
MAX_ITERATIONS = 1000
#: Edge (a, b) pairs: the shear strain rates.
PAIRS = ((0, 1), (0, 2), (1, 2))


@ti.data_oriented
class _Faces:
    """One scalar per MAC face, by component (`c[a]`): a CG vector (a kernel argument)."""

    def __init__(self, shapes):
        self.c = [ti.field(ti.f32, shape=s) for s in shapes]

    def __getitem__(self, a):
        return self.c[a]


@ti.data_oriented
class ImplicitViscosity:
    """The viscous step of a `FlipSolver` (reads its face velocities, open fractions, density)."""

    def __init__(self, flip, surface_density: float):
        self.flip = flip
        self.surface_density = float(surface_density)
        nx, ny, nz = self.shape = flip.shape
        dims = (nx, ny, nz)
        face_shapes = [tuple(d + (1 if k == a else 0) for k, d in enumerate(dims)) for a in range(3)]
        self.x, self.r, self.z, self.d, self.q, self.rhs, self.diag = (_Faces(face_shapes) for _ in range(7))
        self.unknown = [ti.field(ti.i8, shape=s) for s in face_shapes]
        self.cell_w = ti.field(ti.f32, shape=dims)
        self.cell_kind = ti.field(ti.i8, shape=dims)  # 0 air, 1 liquid, 2 solid
        self.edge_w = [ti.field(ti.f32, shape=tuple(d + (1 if k in pair else 0) for k, d in enumerate(dims))) for pair in PAIRS]
        self.partial = ti.field(ti.f64, shape=max(dims) + 1)
        self.result = ti.field(ti.f64, shape=())
        self.coefficient = ti.field(ti.f32, shape=())

    # ------------------------------------------------------------------ setup
    @ti.kernel
    def _classify(self):
        f = self.flip
        for I in ti.grouped(self.cell_kind):
            kind = 0
            if f.density[I] > ti.static(self.surface_density):
                kind = 1
            else:
                phi = 0.0
                for o in ti.static(ti.grouped(ti.ndrange(2, 2, 2))):
                    phi += f.node_sdf[I + o]
                if phi < 0.0:
                    kind = 2
            self.cell_kind[I] = ti.cast(kind, ti.i8)
            self.cell_w[I] = 2.0 if kind == 1 else 0.0
        for p in ti.static(range(3)):
            a, b = ti.static(PAIRS[p])
            for E in ti.grouped(self.edge_w[p]):
                liquid = 0
                air = 0
                for da, db in ti.static(((0, 0), (1, 0), (0, 1), (1, 1))):
                    C = E - da * ti.Vector.unit(3, a, ti.i32) - db * ti.Vector.unit(3, b, ti.i32)
                    k = self._kind(C)
                    if k == 1:
                        liquid += 1
                    elif k == 0:
                        air += 1
                wall = E[a] == 0 or E[a] == ti.static(self.shape[a]) or E[b] == 0 or E[b] == ti.static(self.shape[b])
                self.edge_w[p][E] = 1.0 if liquid > 0 and air == 0 and not wall else 0.0
        for a in ti.static(range(3)):
            for I in ti.grouped(self.unknown[a]):
                left = I - ti.Vector.unit(3, a, ti.i32)
                u = f.open[a][I] > 0.0 and (self._kind(left) == 1 or self._kind(I) == 1)
                self.unknown[a][I] = ti.cast(1 if u else 0, ti.i8)

    @ti.func
    def _kind(self, C):
        """Cell kind; outside the domain counts as solid (the tank's walls)."""
        nx, ny, nz = ti.static(self.shape)
        k = 2
        if 0 <= C[0] < nx and 0 <= C[1] < ny and 0 <= C[2] < nz:
            k = ti.cast(self.cell_kind[C], ti.i32)
        return k

    # ------------------------------------------------------------------ operator
    @ti.func
    def _shear(self, src: ti.template(), p: ti.template(), E):
        """d_b u_a + d_a u_b at interior edge E of pair p, in units of 1 / dx."""
        a, b = ti.static(PAIRS[p])
        ea = ti.Vector.unit(3, a, ti.i32)
        eb = ti.Vector.unit(3, b, ti.i32)
        return (src[a][E] - src[a][E - eb]) + (src[b][E] - src[b][E - ea])

    @ti.func
    def _in_edges(self, p: ti.template(), E):
        n = ti.static(self.edge_w[p].shape)
        return 0 <= E[0] < n[0] and 0 <= E[1] < n[1] and 0 <= E[2] < n[2]

    @ti.kernel
    def _apply(self, src: ti.template(), dst: ti.template(), with_mass: ti.i32):
        """dst = (with_mass ? src : 0) + c D^T W D src on unknown faces (c = dt nu / dx^2)."""
        c = self.coefficient[None]
        for a in ti.static(range(3)):
            ea = ti.Vector.unit(3, a, ti.i32)
            n = ti.static(self.shape[a])
            for I in ti.grouped(dst[a]):
                out = 0.0
                if self.unknown[a][I]:
                    if with_mass:
                        out = src[a][I]
                    if I[a] < n:  # the cell above the face along a
                        out += c * self.cell_w[I] * (src[a][I] - src[a][I + ea])
                    if I[a] > 0:  # the cell below
                        out += c * self.cell_w[I - ea] * (src[a][I] - src[a][I - ea])
                    for p in ti.static(range(3)):
                        pa, pb = ti.static(PAIRS[p])
                        if ti.static(a == pa or a == pb):
                            other = ti.static(pb if a == pa else pa)
                            eo = ti.Vector.unit(3, other, ti.i32)
                            for side in ti.static(range(2)):
                                E = I + side * eo
                                if self._in_edges(p, E):
                                    w = self.edge_w[p][E]
                                    if w > 0.0:
                                        out += c * w * self._shear(src, p, E) * (1.0 if side == 0 else -1.0)
                dst[a][I] = out

    @ti.kernel
    def _dot(self, u: ti.template(), v: ti.template()):
        """Deterministic sum over unknown faces of u v (per-x-slice partials, summed in order)."""
        for i in self.partial:
            total = ti.f64(0.0)
            for a in ti.static(range(3)):
                n = ti.static(u[a].shape)
                if i < n[0]:
                    for j in range(n[1]):
                        for k in range(n[2]):
                            if self.unknown[a][i, j, k]:
                                total += ti.cast(u[a][i, j, k], ti.f64) * ti.cast(v[a][i, j, k], ti.f64)
            self.partial[i] = total
        ti.loop_config(serialize=True)
        for _ in range(1):
            s = ti.f64(0.0)
            for i in range(self.partial.shape[0]):
                s += self.partial[i]
            self.result[None] = s

    def _dot_value(self, u, v) -> float:
        self._dot(u, v)
        return float(self.result[None])

    @ti.kernel
    def _prepare(self):
        """x = 0 on unknown faces and the fixed values elsewhere (for lifting); the Jacobi diagonal."""
        f = self.flip
        c = self.coefficient[None]
        for a in ti.static(range(3)):
            for I in ti.grouped(self.x[a]):
                self.x[a][I] = 0.0 if self.unknown[a][I] else f.vel[a][I]
                self.d[a][I] = self.x[a][I]
        for a in ti.static(range(3)):
            ea = ti.Vector.unit(3, a, ti.i32)
            n = ti.static(self.shape[a])
            for I in ti.grouped(self.diag[a]):
                dg = 1.0
                if I[a] < n:
                    dg += c * self.cell_w[I]
                if I[a] > 0:
                    dg += c * self.cell_w[I - ea]
                for p in ti.static(range(3)):
                    pa, pb = ti.static(PAIRS[p])
                    if ti.static(a == pa or a == pb):
                        other = ti.static(pb if a == pa else pa)
                        eo = ti.Vector.unit(3, other, ti.i32)
                        for side in ti.static(range(2)):
                            E = I + side * eo
                            if self._in_edges(p, E):
                                dg += c * self.edge_w[p][E]
                self.diag[a][I] = dg

    @ti.kernel
    def _initial_residual(self):
        """rhs = u* - K x_fixed (x_fixed held in q), r = rhs (x starts at 0 on unknowns), z = r / diag, d = z."""
        f = self.flip
        for a in ti.static(range(3)):
            for I in ti.grouped(self.r[a]):
                r = 0.0
                if self.unknown[a][I]:
                    r = f.vel[a][I] - self.q[a][I]
                self.rhs[a][I] = r
                self.r[a][I] = r
                self.x[a][I] = 0.0
                self.z[a][I] = r / self.diag[a][I]
                self.d[a][I] = self.z[a][I]

    @ti.kernel
    def _axpy_step(self, alpha: ti.f32):
        for a in ti.static(range(3)):
            for I in ti.grouped(self.x[a]):
                if self.unknown[a][I]:
                    self.x[a][I] += alpha * self.d[a][I]
                    self.r[a][I] -= alpha * self.q[a][I]
                    self.z[a][I] = self.r[a][I] / self.diag[a][I]

    @ti.kernel
    def _new_direction(self, beta: ti.f32):
        for a in ti.static(range(3)):
            for I in ti.grouped(self.d[a]):
                self.d[a][I] = self.z[a][I] + beta * self.d[a][I] if self.unknown[a][I] else 0.0

    @ti.kernel
    def _write_back(self):
        f = self.flip
        for a in ti.static(range(3)):
            for I in ti.grouped(self.x[a]):
                if self.unknown[a][I]:
                    f.vel[a][I] = self.x[a][I]

    def solve(self, dt: float, nu: float) -> int:
        """Replace the flip solver's face velocities by the viscous step's; returns CG iterations."""
        self.coefficient[None] = dt * nu / self.flip.dx**2
        self._classify()
        self._prepare()
        self._apply(self.d, self.q, 0)  # K x_fixed, lifted into the right-hand side
        self._initial_residual()
        rz = self._dot_value(self.r, self.z)
        norm0 = self._dot_value(self.rhs, self.rhs) ** 0.5
        if norm0 < 1e-12:
            return 0
        for iteration in range(1, MAX_ITERATIONS + 1):
            self._apply(self.d, self.q, 1)
            alpha = rz / self._dot_value(self.d, self.q)
            self._axpy_step(alpha)
            if self._dot_value(self.r, self.r) ** 0.5 <= TOLERANCE * norm0:
                self._write_back()
                return iteration
            rz_new = self._dot_value(self.r, self.z)
            self._new_direction(rz_new / rz)
            rz = rz_new
        raise DivergenceError(f"the liquid's implicit viscosity solve did not converge in {MAX_ITERATIONS} iterations: "
                              "lower kinematic_viscosity_m2_s")
