"""Matrix-free multigrid-preconditioned conjugate gradient (MGPCG) Poisson solver in Taichi.

Shared by the FLIP liquid and the smoke solvers: the caller fills the cell mask, the face
coefficients and the right-hand side, `solve` returns the pressure to a stated tolerance.

Equations
---------
Unknowns are the cells c with ``mask[c] == 1`` (liquid / fluid cells). For each such cell

    (A p)_c = sum over the 6 faces f of c of coef_f (p_c - p_nb(f)),

with p_nb the neighbour's pressure if the neighbour is an unknown, else 0 (Dirichlet: air, or
outside the domain). ``coef_x[i, j, k]`` is the face between cells (i-1, j, k) and (i, j, k);
i = 0 and i = nx are the domain's faces (likewise y, z). So coef 0 is a wall (Neumann), a
positive coef on a face to a mask-0 cell is a Dirichlet face that carries whatever ghost-fluid
weight the caller put there (e.g. w / theta). Rows exist only for unknown cells; p = 0 elsewhere.
An unknown whose six coefficients are all 0 has an empty row: it is left at p = 0 and is not
counted in the residual (mark such cells 0).

Optional low-rank rigid-body term (Batty, Bertails & Bridson 2007): for K <= max_rigid_bodies
bodies, A_total = A + sum_k J_k Minv_k J_k^T, J_k a (cells x 6) matrix stored on a box of
rigid_box^3 cells at ``rigid_origin[k]`` (entries outside the grid or on non-unknown cells are
ignored) and Minv_k a symmetric positive semi-definite 6x6 matrix. It is applied matrix-free:
per CG iteration one 6-vector J^T z per body, and one scatter of J_k (Minv_k g_k) into the box.

Discretisation and operator storage
-----------------------------------
Internally each level stores, per cell, the coupling to its lower x, y, z neighbour (the face
coefficient if both cells are unknowns, else 0), the Dirichlet weight D_c (sum of the
coefficients of its faces to non-unknowns) and 1 / diag_c with diag_c = D_c + sum of its six
couplings (0 for non-unknowns). Arrays carry one layer of zero ghost cells on every side and are
padded to even extents, so stencils need no mask tests or bounds checks and any grid shape works.

Stopping rule
-------------
relative residual = ||b - A_total x||_2 / ||b||_2 over the unknown cells, b the right-hand side
(with its mean removed if the system is singular, below). CG stops when the recursively updated
residual drops below `tolerance`; the true residual b - A_total x is then recomputed, and CG
restarts from it if the recursion had drifted (f32 storage), so the reported `relative_residual`
is always the true one. ||b|| ~ 0 returns p = 0, converged. Past `max_iterations` the result is
returned with ``converged=False`` (callers raise their own error); a breakdown (p^T A p <= 0 or a
non-finite scalar, i.e. a matrix that is not positive definite) stops at the last finite iterate
and is named in ``PressureStats.breakdown``. Inputs are checked each solve (negative or non-finite
coefficients, non-finite right-hand side, mask values other than 0 / 1, invalid Minv): ValueError.

Singular systems: if no unknown has a face with coef > 0 to a non-unknown or the outside (a closed
box), A is singular with the constant as its null space. This is detected each solve; the mean is
then removed from b, from each preconditioned residual and from the result (mean of p = 0). With
rigid bodies in a closed box the projection assumes J_k^T 1 = 0 (a uniform pressure exerts no net
force on a body enclosed by fluid). Either way the reported residual is the true one, so a
violated assumption shows as converged=False, not as a wrong p.

Closed pockets: a group of unknowns coupled only to one another, with no Dirichlet face (liquid
trapped in a cavity of the solids, e.g. two cells between a torus and a bowl), is a singular block
of its own; the global projection does not reach it and, if its right-hand side does not sum to
zero, CG diverges. Such pockets are rare and the check for them costs a host-side labelling of the
grid, so it runs only when a solve fails: the face-coupled components are labelled
(scipy.sparse.csgraph), each component whose Dirichlet weight is below `POCKET_DIRICHLET_RATIO`
of its diagonal gets one Dirichlet face on its lowest-index cell (weight = that cell's diagonal:
p = 0 there, as if the pocket touched air at one face; its incompatible divergence leaves through
it), and the solve is redone from p = 0 with the global projection off and a full iteration
budget. ``PressureStats.pockets`` counts the pinned components and ``iterations`` includes the
failed attempt. A solve that converges the first time is computed exactly as if this step did not
exist.

Multigrid preconditioner
------------------------
A geometric V-cycle on the same operator, levels halving each extent (rounded up) until the
smallest extent is <= 4. A coarse cell is an unknown if its 2x2x2 children have a positive
Galerkin diagonal. With piecewise-constant prolongation P and restriction P^T (the coarse
right-hand side is the sum of the 8 children's residuals), the coarse operator is
`COARSE_SCALE` (0.65) times Galerkin's P^T A P: coarse face coupling = 0.65 x (sum of the 4 child
couplings across the face), coarse D = 0.65 x (sum of the 8 children's D), so Dirichlet faces are
carried down through D and a closed box stays closed. The scale below 1 is the usual
over-correction of piecewise-constant aggregation (0.5 is the rediscretised operator for unit
coefficients, as in Taichi's example); measured at 64^3, 0.65 took 9 PCG iterations to 1e-4
where 0.35, 0.5, 0.8 and 1.0 took 17, 10, 10 and 14. Smoothing is red-black Gauss-Seidel
(red: i + j + k even): `FINE_SWEEPS` (1) sweep on the finest level and `COARSE_SWEEPS` (2) on the
coarser ones, red then black before the restriction and black then red after the prolongation;
the coarsest level runs `BOTTOM_SWEEPS` forward and as many backward sweeps. The sequence is a
palindrome, so the preconditioner is symmetric and PCG is valid. On a level with one sweep the
pre-smoothing starts from zero, so its red pass, the residual (non-zero on red cells only) and
the prolongation are folded into the neighbouring kernels: such a level costs four half-grid
passes. (2 coarse sweeps instead of 1 cut the 128^3 iterations to 1e-6 from 19 to 14.)

Determinism
-----------
No float atomics. Every reduction (dot products, norms, means, J^T p) is summed in f64 per grid
row (i, j) along k in a fixed order, then over rows in a fixed order (`ti.loop_config(
serialize=True)` for the final sums), so the result has the same bits whatever Taichi's thread
count. Integer counters (validation, singularity) use integer atomics, which are exact.

Performance
-----------
Dense f32 fields, every loop walks rows along k (contiguous). A CG iteration is six passes over the
finest grid (d, q update with A z; x, r update; four half-grid smoothing / transfer passes) plus
the coarse levels (~1/7 of that with two sweeps). Measured at 128^3 on two cores, each fine pass
runs at about the machine's streaming bandwidth (~12 GB/s for a plain 8-field copy kernel), so
more speed needs fewer iterations or fewer bytes, not fewer instructions.
``benchmarks/bench_pressure.py`` compares residual reduction per second with Taichi's own MGPCG
example (README).

Limits
------
- f32 storage, except the solution accumulator x (f64) and the f64 reductions and CG scalars:
  with x in f32 its rounding alone floored the true relative residual near 1e-5 on the 128^3
  Dirichlet box (Taichi's f32 example stops there too, at its recursive residual 1e-6). The
  returned p is f32. Tolerances much below ~1e-7 may not be reached; converged=False then says so.
- Loops are written for the CPU (each thread walks grid rows along k). Nothing in them is
  CPU-only, but on CUDA the rows would be uncoalesced (well below the GPU's bandwidth), and this
  version has not been run on a GPU yet.
- Very flat domains (one extent much smaller than the others) stop coarsening at their smallest
  extent, which leaves a large coarsest level and costs iterations.
"""

# No `from __future__ import annotations`: Taichi reads kernel annotations at runtime.
import dataclasses
import math
import time
from dataclasses import dataclass

import numpy as np
import taichi as ti

#: Symmetric Gauss-Seidel sweeps (each red-black forward, then as many backward) on the coarsest level.
BOTTOM_SWEEPS = 12
#: Red-black Gauss-Seidel sweeps before and after the coarse correction, on the finest level and below it.
FINE_SWEEPS = 1
COARSE_SWEEPS = 2
#: Coarsening stops once a level's smallest extent is at most this.
COARSEST_EXTENT = 4
#: Scale of the coarse operator relative to Galerkin's P^T A P (see the module docstring).
COARSE_SCALE = 0.65
#: A face-coupled component whose Dirichlet weight is below this fraction of its diagonal is a closed pocket.
POCKET_DIRICHLET_RATIO = 1e-5


@dataclass(frozen=True)
class PressureStats:
    """Outcome of one solve: iterations done, true relative residual reached, and wall time.

    ``relative_residual`` and ``initial_residual`` are ||b - A_total x||_2 / ||b||_2 over the
    unknown cells at the end and at the start. ``breakdown`` is empty unless CG stopped on a
    breakdown (then it says which), in which case ``converged`` is False. ``pockets`` is the number
    of closed pockets pinned after a failed first attempt (module docstring).
    """

    iterations: int
    relative_residual: float
    initial_residual: float
    converged: bool
    seconds: float
    breakdown: str = ""
    pockets: int = 0


def _level_shapes(shape):
    """Logical extents of every multigrid level, finest first."""
    shapes = [tuple(shape)]
    while min(shapes[-1]) > COARSEST_EXTENT:
        shapes.append(tuple((n + 1) // 2 for n in shapes[-1]))
    return shapes


@ti.data_oriented
class PressureSolver:
    """MGPCG for the masked, variable-coefficient 7-point Poisson operator (module docstring).

    Allocates the caller-facing fields ``mask``, ``coef_x``, ``coef_y``, ``coef_z``, ``rhs``, ``p``
    (and ``rigid_J``, ``rigid_origin``, ``rigid_minv`` if `max_rigid_bodies` > 0); kernels compile
    once per instance, on the first solve.
    """

    def __init__(self, shape, *, max_rigid_bodies: int = 0, rigid_box: int = 0):
        shape = tuple(int(n) for n in shape)
        if len(shape) != 3 or min(shape) < 1:
            raise ValueError(f"shape must be three positive cell counts (nx, ny, nz), got {shape!r}")
        if max_rigid_bodies < 0 or rigid_box < 0 or (max_rigid_bodies > 0) != (rigid_box > 0):
            raise ValueError(
                f"max_rigid_bodies={max_rigid_bodies} and rigid_box={rigid_box}: give both positive "
                "(rigid bodies, box edge in cells) or both 0 (no rigid bodies)"
            )
        self.shape = shape
        self.max_rigid_bodies = int(max_rigid_bodies)
        self.rigid_box = int(rigid_box)
        nx, ny, nz = shape
        f32 = ti.f32
        self.mask = ti.field(ti.i8, shape=shape)
        self.coef_x = ti.field(f32, shape=(nx + 1, ny, nz))
        self.coef_y = ti.field(f32, shape=(nx, ny + 1, nz))
        self.coef_z = ti.field(f32, shape=(nx, ny, nz + 1))
        self.rhs = ti.field(f32, shape=shape)
        self.p = ti.field(f32, shape=shape)

        self.logical = _level_shapes(shape)
        self.n_levels = len(self.logical)
        self.sweeps = [FINE_SWEEPS] + [COARSE_SWEEPS] * (self.n_levels - 1)
        # Padded (even) loop extents; arrays have one more ghost layer on each side.
        self.pad = [tuple(n + n % 2 for n in s) for s in self.logical]

        def grid(level):
            return ti.field(f32, shape=tuple(n + 2 for n in self.pad[level]), offset=(-1, -1, -1))

        self.cx = [grid(l) for l in range(self.n_levels)]
        self.cy = [grid(l) for l in range(self.n_levels)]
        self.cz = [grid(l) for l in range(self.n_levels)]
        self.dw = [grid(l) for l in range(self.n_levels)]  # Dirichlet weight D
        self.invd = [grid(l) for l in range(self.n_levels)]
        self.r = [grid(l) for l in range(self.n_levels)]  # level 0: CG residual; coarser: restricted residual
        self.z = [grid(l) for l in range(self.n_levels)]
        self.b, self.d, self.q = grid(0), grid(0), grid(0)
        # The solution accumulates in f64: in f32 its rounding alone (eps |x| per cell, times the stencil)
        # floors the true relative residual near 1e-5 on 128^3 grids.
        self.x = ti.field(ti.f64, shape=tuple(n + 2 for n in self.pad[0]), offset=(-1, -1, -1))

        p0 = self.pad[0]
        self._row_sum = ti.field(ti.f64, shape=(p0[0], p0[1]))
        self._slab_sum = ti.field(ti.f64, shape=(p0[0],))
        self._total = ti.field(ti.f64, shape=())
        self._counts = ti.field(ti.i32, shape=(5,))  # unknowns, with a Dirichlet face, bad coef, bad rhs, bad mask

        if self.max_rigid_bodies:
            kb, bb = self.max_rigid_bodies, self.rigid_box
            self.rigid_J = ti.Vector.field(6, f32, shape=(kb, bb, bb, bb))
            self.rigid_origin = ti.Vector.field(3, ti.i32, shape=(kb,))
            self.rigid_minv = ti.Matrix.field(6, 6, f32, shape=(kb,))
            self._box_part = ti.Vector.field(6, ti.f64, shape=(bb,))
            self._box_total = ti.Vector.field(6, ti.f64, shape=())
        else:
            self.rigid_J = self.rigid_origin = self.rigid_minv = None
        self._minv = np.zeros((self.max_rigid_bodies, 6, 6))
        self._singular = False
        self._n_unknown = 0

    # ------------------------------------------------------------------ host side

    def solve(self, *, tolerance: float, max_iterations: int, warm_start: bool = True, n_rigid: int = 0) -> PressureStats:
        """Solve A_total p = rhs on the unknown cells to `tolerance` (relative residual, module docstring)."""
        if not (tolerance > 0 and math.isfinite(tolerance)):
            raise ValueError(f"tolerance must be a positive relative residual (e.g. 1e-5), got {tolerance!r}")
        if int(max_iterations) < 1:
            raise ValueError(f"max_iterations must be at least 1, got {max_iterations!r}")
        if not 0 <= n_rigid <= self.max_rigid_bodies:
            raise ValueError(
                f"n_rigid={n_rigid} but this solver was built for max_rigid_bodies={self.max_rigid_bodies}: "
                "build PressureSolver(..., max_rigid_bodies=K, rigid_box=B) with K >= the body count"
            )
        start = time.perf_counter()
        self._n_rigid = int(n_rigid)
        self._check_rigid()
        self._setup(1 if warm_start else 0)
        counts = self._counts.to_numpy()
        self._check_counts(counts)
        self._n_unknown = int(counts[0])
        self._singular = counts[1] == 0
        for level in range(self.n_levels - 1):
            self._coarsen(level)
        stats = self._pcg(tolerance, max_iterations, start)
        if stats.converged:
            return stats
        # Retry once with the closed pockets pinned (module docstring); b and x are rebuilt from scratch.
        pins = self._closed_pockets()
        if not len(pins):
            return stats
        self._setup(0)
        self._pin_kernel(pins, len(pins))
        self._singular = False
        for level in range(self.n_levels - 1):
            self._coarsen(level)
        retry = self._pcg(tolerance, max_iterations, start)
        return dataclasses.replace(retry, iterations=stats.iterations + retry.iterations,
                                   initial_residual=stats.initial_residual, pockets=len(pins))

    def _closed_pockets(self) -> np.ndarray:
        """(n, 3) int32: the lowest-index cell of each closed face-coupled component of the level-0 operator."""
        nx, ny, nz = self.shape
        inner = (slice(1, nx + 1), slice(1, ny + 1), slice(1, nz + 1))
        invd = self.invd[0].to_numpy()[inner]
        unknown = invd > 0.0
        index = np.full(self.shape, -1, np.int64)
        index[unknown] = np.arange(int(unknown.sum()))
        rows, cols = [], []
        for axis, field in enumerate((self.cx[0], self.cy[0], self.cz[0])):
            coupling = field.to_numpy()[inner]  # coupling of each cell to its lower neighbour along `axis`
            lower = np.roll(index, 1, axis=axis)
            linked = (coupling > 0.0) & (index >= 0) & (lower >= 0)
            rows.append(index[linked])
            cols.append(lower[linked])
        n = int(unknown.sum())
        rows, cols = np.concatenate(rows), np.concatenate(cols)
        from scipy.sparse import coo_matrix  # here: only a failed solve needs it, and importing it takes 0.2 s
        from scipy.sparse.csgraph import connected_components

        graph = coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(n, n))
        n_components, label = connected_components(graph, directed=False)
        dirichlet = np.bincount(label, weights=self.dw[0].to_numpy()[inner][unknown].astype(np.float64), minlength=n_components)
        diag = 1.0 / invd[unknown].astype(np.float64)
        total = np.bincount(label, weights=diag, minlength=n_components)
        closed = np.flatnonzero(dirichlet <= POCKET_DIRICHLET_RATIO * total)
        first = np.full(n_components, n, np.int64)
        np.minimum.at(first, label, np.arange(n))  # lowest flat index of each component: a deterministic choice
        return np.ascontiguousarray(np.argwhere(unknown)[first[closed]], np.int32)

    def _pcg(self, tolerance, max_iterations, start) -> PressureStats:
        """PCG on the set-up system from the current x; copies the result to p."""
        if self._singular and self._n_unknown:
            self._remove_mean(self.b)
            self._remove_mean(self.x)
        bnorm = math.sqrt(self._dot(self.b, self.b))
        if self._n_unknown == 0 or bnorm <= 1e-30:
            self.p.fill(0.0)
            return PressureStats(0, 0.0, 0.0, True, time.perf_counter() - start)

        rel = math.sqrt(self._residual()) / bnorm
        initial = rel
        iterations, breakdown = 0, ""
        converged = rel < tolerance
        while not converged and iterations < max_iterations and not breakdown:
            iterations, rel, breakdown = self._cg(iterations, max_iterations, tolerance, bnorm)
            rel = math.sqrt(self._residual()) / bnorm  # true residual (restart point if it drifted)
            if not math.isfinite(rel):  # overflow on a breakdown: return p = 0 (residual 1), never NaN
                self.x.fill(0.0)
                rel = math.sqrt(self._residual()) / bnorm
                breakdown = breakdown or "non-finite iterate"
            converged = rel < tolerance and not breakdown
        if self._singular:
            self._remove_mean(self.x)
        self._copy_out()
        return PressureStats(iterations, rel, initial, converged, time.perf_counter() - start, breakdown)

    def rigid_impulse(self, k: int) -> np.ndarray:
        """J_k^T p (6,) float64 of body k for the last solution (the caller scales it into an impulse)."""
        if not 0 <= k < self.max_rigid_bodies:
            raise ValueError(
                f"rigid body index {k} is outside 0..{self.max_rigid_bodies - 1} (max_rigid_bodies="
                f"{self.max_rigid_bodies}: build PressureSolver(..., max_rigid_bodies=K, rigid_box=B) for bodies)"
            )
        return self._jt(k, self.x)

    def _cg(self, done, max_iterations, tolerance, bnorm):
        """PCG from the current x and residual r until the recursive residual is below tolerance."""
        rz = self._precondition()
        beta, first = 0.0, 1
        g = np.zeros((self._n_rigid, 6))
        rel = 1.0
        while done < max_iterations:
            if not (math.isfinite(rz) and rz > 0):
                return done, rel, f"r^T M^-1 r = {rz!r} (preconditioner not positive definite)"
            dq = self._direction(beta, first)
            for k in range(self._n_rigid):
                g[k] = self._jt(k, self.z[0]) + beta * g[k]
                dq += g[k] @ self._minv[k] @ g[k]
            if not (math.isfinite(dq) and dq > 0):
                return done, rel, f"p^T A p = {dq!r} (matrix not positive definite)"
            alpha = rz / dq
            for k in range(self._n_rigid):
                self._box_add(k, -alpha * (self._minv[k] @ g[k]), self.r[0])
            rr = self._update(alpha)
            done += 1
            rel = math.sqrt(rr) / bnorm
            if not math.isfinite(rel):
                return done, rel, f"residual norm {rel!r}"
            if rel < tolerance:
                break
            rz_new = self._precondition()
            beta, first, rz = rz_new / rz, 0, rz_new
        return done, rel, ""

    def _precondition(self) -> float:
        """z = M^-1 r (one V-cycle, mean removed if singular); returns r . z."""
        last = self.n_levels - 1
        for level in range(last):
            self._down_black(level)
            for _ in range(self.sweeps[level] - 1):
                self._smooth(level, 0)
                self._smooth(level, 1)
            if self.sweeps[level] == 1:
                self._restrict(level)
            else:
                self._restrict_full(level)
        self._bottom(last)
        for level in reversed(range(last)):
            if self.sweeps[level] == 1:
                self._up_black(level)
                self._up_red(level)
            else:
                self._prolong(level)
                for _ in range(self.sweeps[level]):
                    self._smooth(level, 1)
                    self._smooth(level, 0)
        if self._singular:
            self._remove_mean(self.z[0])
        return self._dot(self.r[0], self.z[0])

    def _residual(self) -> float:
        """r = b - A_total x; returns ||r||^2."""
        self._residual_kernel()
        for k in range(self._n_rigid):
            self._box_add(k, -(self._minv[k] @ self._jt(k, self.x)), self.r[0])
        return self._dot(self.r[0], self.r[0])

    def _dot(self, a, b) -> float:
        self._dot_kernel(a, b)
        return float(self._total[None])

    def _remove_mean(self, f) -> None:
        self._sum_unknown(f)
        self._shift_unknown(f, float(self._total[None]) / self._n_unknown, f.dtype)

    def _jt(self, k, src) -> np.ndarray:
        self._box_jt(k, src)
        return self._box_total[None].to_numpy().astype(np.float64)

    def _box_add(self, k, w, dst) -> None:
        self._box_add_kernel(k, ti.Vector([float(v) for v in w], ti.f32), dst)

    def _check_rigid(self) -> None:
        if not self._n_rigid:
            return
        minvs = self.rigid_minv.to_numpy().astype(np.float64)
        jays = self.rigid_J.to_numpy()
        for k in range(self._n_rigid):
            minv = minvs[k]
            scale = max(np.abs(minv).max(), 1e-30)
            if not np.all(np.isfinite(minv)) or not np.allclose(minv, minv.T, rtol=1e-5, atol=1e-6 * scale):
                raise ValueError(f"rigid_minv[{k}] must be a finite symmetric 6x6 matrix (the body's inverse mass matrix)")
            self._minv[k] = 0.5 * (minv + minv.T)
            if np.linalg.eigvalsh(self._minv[k]).min() < -1e-6 * scale:
                raise ValueError(f"rigid_minv[{k}] is not positive semi-definite: pass the inverse of the body's mass matrix")
            if not np.all(np.isfinite(jays[k])):
                raise ValueError(f"rigid_J[{k}] has non-finite entries")

    @staticmethod
    def _check_counts(counts) -> None:
        problems = []
        if counts[2]:
            problems.append(f"{counts[2]} face coefficients are negative or non-finite (coef_x/y/z must be >= 0: 0 = wall)")
        if counts[3]:
            problems.append(f"{counts[3]} unknown cells have a non-finite rhs")
        if counts[4]:
            problems.append(f"{counts[4]} mask values are not 0 or 1 (1 = unknown cell, 0 = air or solid)")
        if problems:
            raise ValueError("PressureSolver inputs: " + "; ".join(problems))

    # ------------------------------------------------------------------ kernels

    @ti.func
    def _nb(self, cx: ti.template(), cy: ti.template(), cz: ti.template(), v: ti.template(), i, j, k):
        """sum over the 6 faces of coupling * v(neighbour)."""
        return (
            cx[i, j, k] * v[i - 1, j, k] + cx[i + 1, j, k] * v[i + 1, j, k]
            + cy[i, j, k] * v[i, j - 1, k] + cy[i, j + 1, k] * v[i, j + 1, k]
            + cz[i, j, k] * v[i, j, k - 1] + cz[i, j, k + 1] * v[i, j, k + 1]
        )

    @ti.func
    def _diag(self, l: ti.template(), i, j, k):
        cx, cy, cz = ti.static(self.cx[l], self.cy[l], self.cz[l])
        return (
            self.dw[l][i, j, k] + cx[i, j, k] + cx[i + 1, j, k] + cy[i, j, k] + cy[i, j + 1, k]
            + cz[i, j, k] + cz[i, j, k + 1]
        )

    @ti.func
    def _apply(self, v: ti.template(), i, j, k):
        """(A v)_c at level 0 (0 on non-unknowns)."""
        return self._diag(0, i, j, k) * v[i, j, k] - self._nb(self.cx[0], self.cy[0], self.cz[0], v, i, j, k)

    @ti.func
    def _finish_sum(self):
        """Rows' partial sums -> slabs -> total, in a fixed order."""
        for i in range(self.pad[0][0]):
            s = ti.f64(0.0)
            for j in range(self.pad[0][1]):
                s += self._row_sum[i, j]
            self._slab_sum[i] = s
        ti.loop_config(serialize=True)
        for _ in range(1):
            s = ti.f64(0.0)
            for i in range(self.pad[0][0]):
                s += self._slab_sum[i]
            self._total[None] = s

    @ti.kernel
    def _setup(self, warm: ti.i32):
        nx, ny, nz = ti.static(self.shape)
        px, py, pz = ti.static(self.pad[0])
        for c in range(5):
            self._counts[c] = 0
        for I in ti.grouped(self.coef_x):
            v = self.coef_x[I]
            if not (v >= 0.0 and v < 3.0e38):
                ti.atomic_add(self._counts[2], 1)
        for I in ti.grouped(self.coef_y):
            v = self.coef_y[I]
            if not (v >= 0.0 and v < 3.0e38):
                ti.atomic_add(self._counts[2], 1)
        for I in ti.grouped(self.coef_z):
            v = self.coef_z[I]
            if not (v >= 0.0 and v < 3.0e38):
                ti.atomic_add(self._counts[2], 1)
        for I in ti.grouped(self.mask):
            m = self.mask[I]
            if m != 0 and m != 1:
                ti.atomic_add(self._counts[4], 1)
        # Couplings (face coef between two unknowns) and Dirichlet weights; a mask-1 cell whose faces
        # are all 0 is not an unknown (empty row), and no face couples to it.
        for i, j in ti.ndrange(px, py):
            for k in range(pz):
                cxv, cyv, czv, dw, invd, bv, xv = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
                if i < nx and j < ny and k < nz:
                    if self.mask[i, j, k] == 1:
                        lx, hx = self.coef_x[i, j, k], self.coef_x[i + 1, j, k]
                        ly, hy = self.coef_y[i, j, k], self.coef_y[i, j + 1, k]
                        lz, hz = self.coef_z[i, j, k], self.coef_z[i, j, k + 1]
                        diag = lx + hx + ly + hy + lz + hz
                        if diag > 0.0:
                            if i > 0 and self.mask[i - 1, j, k] == 1:
                                cxv = lx
                            if j > 0 and self.mask[i, j - 1, k] == 1:
                                cyv = ly
                            if k > 0 and self.mask[i, j, k - 1] == 1:
                                czv = lz
                            off = cxv + cyv + czv
                            if i + 1 < nx and self.mask[i + 1, j, k] == 1:
                                off += hx
                            if j + 1 < ny and self.mask[i, j + 1, k] == 1:
                                off += hy
                            if k + 1 < nz and self.mask[i, j, k + 1] == 1:
                                off += hz
                            dw = diag - off
                            invd = 1.0 / diag
                            bv = self.rhs[i, j, k]
                            if not (ti.abs(bv) < 3.0e38):
                                ti.atomic_add(self._counts[3], 1)
                                bv = 0.0
                            if warm:
                                xv = self.p[i, j, k]
                                if not (ti.abs(xv) < 3.0e38):
                                    xv = 0.0
                            ti.atomic_add(self._counts[0], 1)
                            if dw > 0.0:
                                ti.atomic_add(self._counts[1], 1)
                self.cx[0][i, j, k] = cxv
                self.cy[0][i, j, k] = cyv
                self.cz[0][i, j, k] = czv
                self.dw[0][i, j, k] = dw
                self.invd[0][i, j, k] = invd
                self.b[i, j, k] = bv
                self.x[i, j, k] = xv

    @ti.kernel
    def _pin_kernel(self, cells: ti.types.ndarray(), n: ti.i32):
        """Add a Dirichlet weight equal to its diagonal to each listed cell (closed pockets)."""
        for c in range(n):
            i, j, k = cells[c, 0], cells[c, 1], cells[c, 2]
            self.dw[0][i, j, k] += self._diag(0, i, j, k)
            self.invd[0][i, j, k] = 1.0 / self._diag(0, i, j, k)

    @ti.kernel
    def _coarsen(self, l: ti.template()):
        """Level l+1's couplings, Dirichlet weights and 1/diag from level l (half Galerkin)."""
        fx, fy, fz, fd = ti.static(self.cx[l], self.cy[l], self.cz[l], self.dw[l])
        nx, ny, nz = ti.static(self.logical[l + 1])
        s = ti.static(COARSE_SCALE)
        for I, J in ti.ndrange(nx, ny):
            for K in range(nz):
                i, j, k = 2 * I, 2 * J, 2 * K
                lx, hx, ly, hy, lz, hz, d = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
                for a, b in ti.static(ti.ndrange(2, 2)):
                    lx += fx[i, j + a, k + b]
                    hx += fx[i + 2, j + a, k + b]
                    ly += fy[i + a, j, k + b]
                    hy += fy[i + a, j + 2, k + b]
                    lz += fz[i + a, j + b, k]
                    hz += fz[i + a, j + b, k + 2]
                for a, b, c in ti.static(ti.ndrange(2, 2, 2)):
                    d += fd[i + a, j + b, k + c]
                diag = s * (lx + hx + ly + hy + lz + hz + d)
                self.cx[l + 1][I, J, K] = s * lx
                self.cy[l + 1][I, J, K] = s * ly
                self.cz[l + 1][I, J, K] = s * lz
                self.dw[l + 1][I, J, K] = s * d
                self.invd[l + 1][I, J, K] = 1.0 / diag if diag > 0.0 else 0.0

    @ti.kernel
    def _down_black(self, l: ti.template()):
        """Pre-smoothing from z = 0: red z = r / diag (not stored), then the black update."""
        cx, cy, cz, r, invd, z = ti.static(self.cx[l], self.cy[l], self.cz[l], self.r[l], self.invd[l], self.z[l])
        px, py, pz = ti.static(self.pad[l])
        for i, j in ti.ndrange(px, py):
            k0 = (i + j + 1) & 1
            for h in range(pz // 2):
                k = k0 + 2 * h
                s = (
                    cx[i, j, k] * r[i - 1, j, k] * invd[i - 1, j, k] + cx[i + 1, j, k] * r[i + 1, j, k] * invd[i + 1, j, k]
                    + cy[i, j, k] * r[i, j - 1, k] * invd[i, j - 1, k] + cy[i, j + 1, k] * r[i, j + 1, k] * invd[i, j + 1, k]
                    + cz[i, j, k] * r[i, j, k - 1] * invd[i, j, k - 1] + cz[i, j, k + 1] * r[i, j, k + 1] * invd[i, j, k + 1]
                )
                z[i, j, k] = (r[i, j, k] + s) * invd[i, j, k]

    @ti.kernel
    def _restrict(self, l: ti.template()):
        """Coarse rhs = sum of the children's residuals; after the pre-smoothing only red cells have one."""
        cx, cy, cz, z = ti.static(self.cx[l], self.cy[l], self.cz[l], self.z[l])
        nx, ny, nz = ti.static(self.logical[l + 1])
        for I, J in ti.ndrange(nx, ny):
            for K in range(nz):
                s = 0.0
                for a, b, c in ti.static(ti.ndrange(2, 2, 2)):
                    if ti.static((a + b + c) % 2 == 0):
                        s += self._nb(cx, cy, cz, z, 2 * I + a, 2 * J + b, 2 * K + c)
                self.r[l + 1][I, J, K] = s

    @ti.kernel
    def _bottom(self, l: ti.template()):
        """Coarsest level: BOTTOM_SWEEPS red-black Gauss-Seidel sweeps from 0, then as many black-red."""
        cx, cy, cz, r, invd, z = ti.static(self.cx[l], self.cy[l], self.cz[l], self.r[l], self.invd[l], self.z[l])
        px, py, pz = ti.static(self.pad[l])
        for I in ti.grouped(ti.ndrange(px, py, pz)):
            z[I] = 0.0
        ti.loop_config(serialize=True)
        for sweep in range(4 * BOTTOM_SWEEPS):
            colour = sweep & 1
            if sweep >= 2 * BOTTOM_SWEEPS:
                colour = 1 - colour
            for i, j in ti.ndrange(px, py):
                k0 = (i + j + colour) & 1
                for h in range(pz // 2):
                    k = k0 + 2 * h
                    z[i, j, k] = (r[i, j, k] + self._nb(cx, cy, cz, z, i, j, k)) * invd[i, j, k]

    @ti.kernel
    def _smooth(self, l: ti.template(), colour: ti.template()):
        """One Gauss-Seidel pass over the cells of one colour (0 = red: i + j + k even)."""
        cx, cy, cz, r, invd, z = ti.static(self.cx[l], self.cy[l], self.cz[l], self.r[l], self.invd[l], self.z[l])
        px, py, pz = ti.static(self.pad[l])
        for i, j in ti.ndrange(px, py):
            k0 = (i + j + colour) & 1
            for h in range(pz // 2):
                k = k0 + 2 * h
                z[i, j, k] = (r[i, j, k] + self._nb(cx, cy, cz, z, i, j, k)) * invd[i, j, k]

    @ti.kernel
    def _restrict_full(self, l: ti.template()):
        """Coarse rhs = sum of the 8 children's residuals r - A z."""
        cx, cy, cz, z, r, dw = ti.static(self.cx[l], self.cy[l], self.cz[l], self.z[l], self.r[l], self.dw[l])
        nx, ny, nz = ti.static(self.logical[l + 1])
        for I, J in ti.ndrange(nx, ny):
            for K in range(nz):
                s = 0.0
                for a, b, c in ti.static(ti.ndrange(2, 2, 2)):
                    i, j, k = 2 * I + a, 2 * J + b, 2 * K + c
                    s += r[i, j, k] - self._diag(l, i, j, k) * z[i, j, k] + self._nb(cx, cy, cz, z, i, j, k)
                self.r[l + 1][I, J, K] = s

    @ti.kernel
    def _prolong(self, l: ti.template()):
        """z += P z_coarse (piecewise constant)."""
        z, zc = ti.static(self.z[l], self.z[l + 1])
        px, py, pz = ti.static(self.pad[l])
        for i, j in ti.ndrange(px, py):
            for k in range(pz):
                z[i, j, k] += zc[i >> 1, j >> 1, k >> 1]

    @ti.kernel
    def _up_black(self, l: ti.template()):
        """Post-smoothing, black pass, on z + P z_coarse (the prolongation folded in: red z = r/diag + z_c)."""
        cx, cy, cz, r, invd, z = ti.static(self.cx[l], self.cy[l], self.cz[l], self.r[l], self.invd[l], self.z[l])
        zc = ti.static(self.z[l + 1])
        px, py, pz = ti.static(self.pad[l])
        for i, j in ti.ndrange(px, py):
            k0 = (i + j + 1) & 1
            for h in range(pz // 2):
                k = k0 + 2 * h
                s = (
                    cx[i, j, k] * (r[i - 1, j, k] * invd[i - 1, j, k] + zc[(i - 1) >> 1, j >> 1, k >> 1])
                    + cx[i + 1, j, k] * (r[i + 1, j, k] * invd[i + 1, j, k] + zc[(i + 1) >> 1, j >> 1, k >> 1])
                    + cy[i, j, k] * (r[i, j - 1, k] * invd[i, j - 1, k] + zc[i >> 1, (j - 1) >> 1, k >> 1])
                    + cy[i, j + 1, k] * (r[i, j + 1, k] * invd[i, j + 1, k] + zc[i >> 1, (j + 1) >> 1, k >> 1])
                    + cz[i, j, k] * (r[i, j, k - 1] * invd[i, j, k - 1] + zc[i >> 1, j >> 1, (k - 1) >> 1])
                    + cz[i, j, k + 1] * (r[i, j, k + 1] * invd[i, j, k + 1] + zc[i >> 1, j >> 1, (k + 1) >> 1])
                )
                z[i, j, k] = (r[i, j, k] + s) * invd[i, j, k]

    @ti.kernel
    def _up_red(self, l: ti.template()):
        """Post-smoothing, red pass (the last update of level l's correction)."""
        cx, cy, cz, r, invd, z = ti.static(self.cx[l], self.cy[l], self.cz[l], self.r[l], self.invd[l], self.z[l])
        px, py, pz = ti.static(self.pad[l])
        for i, j in ti.ndrange(px, py):
            k0 = (i + j) & 1
            for h in range(pz // 2):
                k = k0 + 2 * h
                z[i, j, k] = (r[i, j, k] + self._nb(cx, cy, cz, z, i, j, k)) * invd[i, j, k]

    @ti.kernel
    def _direction(self, beta: ti.f64, first: ti.i32) -> ti.f64:
        """d = z + beta d, q = A z + beta q (= A d without the rigid term); returns d . q."""
        px, py, pz = ti.static(self.pad[0])
        z, d, q = ti.static(self.z[0], self.d, self.q)
        bf = ti.cast(beta, ti.f32)
        for i, j in ti.ndrange(px, py):
            s = ti.f64(0.0)
            for k in range(pz):
                az = self._apply(z, i, j, k)
                dv, qv = z[i, j, k], az
                if not first:
                    dv += bf * d[i, j, k]
                    qv += bf * q[i, j, k]
                d[i, j, k] = dv
                q[i, j, k] = qv
                s += ti.cast(dv, ti.f64) * ti.cast(qv, ti.f64)
            self._row_sum[i, j] = s
        self._finish_sum()
        return self._total[None]

    @ti.kernel
    def _update(self, alpha: ti.f64) -> ti.f64:
        """x += alpha d, r -= alpha q; returns ||r||^2."""
        px, py, pz = ti.static(self.pad[0])
        r, x, d, q = ti.static(self.r[0], self.x, self.d, self.q)
        af = ti.cast(alpha, ti.f32)
        for i, j in ti.ndrange(px, py):
            s = ti.f64(0.0)
            for k in range(pz):
                x[i, j, k] += alpha * ti.cast(d[i, j, k], ti.f64)
                rv = r[i, j, k] - af * q[i, j, k]
                r[i, j, k] = rv
                s += ti.cast(rv, ti.f64) * ti.cast(rv, ti.f64)
            self._row_sum[i, j] = s
        self._finish_sum()
        return self._total[None]

    @ti.kernel
    def _residual_kernel(self):
        px, py, pz = ti.static(self.pad[0])
        for i, j in ti.ndrange(px, py):
            for k in range(pz):
                self.r[0][i, j, k] = ti.cast(self.b[i, j, k] - self._apply(self.x, i, j, k), ti.f32)  # f64 arithmetic

    @ti.kernel
    def _dot_kernel(self, a: ti.template(), b: ti.template()):
        px, py, pz = ti.static(self.pad[0])
        for i, j in ti.ndrange(px, py):
            s = ti.f64(0.0)
            for k in range(pz):
                s += ti.cast(a[i, j, k], ti.f64) * ti.cast(b[i, j, k], ti.f64)
            self._row_sum[i, j] = s
        self._finish_sum()

    @ti.kernel
    def _sum_unknown(self, a: ti.template()):
        px, py, pz = ti.static(self.pad[0])
        for i, j in ti.ndrange(px, py):
            s = ti.f64(0.0)
            for k in range(pz):
                if self.invd[0][i, j, k] > 0.0:
                    s += ti.cast(a[i, j, k], ti.f64)
            self._row_sum[i, j] = s
        self._finish_sum()

    @ti.kernel
    def _shift_unknown(self, a: ti.template(), mean: ti.f64, dtype: ti.template()):
        px, py, pz = ti.static(self.pad[0])
        for i, j in ti.ndrange(px, py):
            for k in range(pz):
                if self.invd[0][i, j, k] > 0.0:
                    a[i, j, k] = ti.cast(a[i, j, k] - mean, dtype)

    @ti.kernel
    def _copy_out(self):
        for I in ti.grouped(self.p):
            self.p[I] = ti.cast(self.x[I], ti.f32)

    @ti.kernel
    def _box_jt(self, kb: ti.i32, src: ti.template()):
        """J_k^T src over the box cells inside the grid that are unknowns (fixed summation order)."""
        nx, ny, nz = ti.static(self.shape)
        bb = ti.static(self.rigid_box)
        o = self.rigid_origin[kb]
        for a in range(bb):
            s = ti.Vector.zero(ti.f64, 6)
            for b, c in ti.ndrange(bb, bb):
                i, j, k = o[0] + a, o[1] + b, o[2] + c
                if 0 <= i < nx and 0 <= j < ny and 0 <= k < nz:
                    if self.invd[0][i, j, k] > 0.0:
                        s += ti.cast(self.rigid_J[kb, a, b, c], ti.f64) * ti.cast(src[i, j, k], ti.f64)
            self._box_part[a] = s
        ti.loop_config(serialize=True)
        for _ in range(1):
            s = ti.Vector.zero(ti.f64, 6)
            for a in range(bb):
                s += self._box_part[a]
            self._box_total[None] = s

    @ti.kernel
    def _box_add_kernel(self, kb: ti.i32, w: ti.types.vector(6, ti.f32), dst: ti.template()):
        """dst += J_k w on the box's unknown cells inside the grid."""
        nx, ny, nz = ti.static(self.shape)
        bb = ti.static(self.rigid_box)
        o = self.rigid_origin[kb]
        for a, b in ti.ndrange(bb, bb):
            for c in range(bb):
                i, j, k = o[0] + a, o[1] + b, o[2] + c
                if 0 <= i < nx and 0 <= j < ny and 0 <= k < nz:
                    if self.invd[0][i, j, k] > 0.0:
                        dst[i, j, k] += self.rigid_J[kb, a, b, c].dot(w)
