"""The shared MGPCG pressure solver against numpy references (operator, rigid term, singular box, determinism)."""

from __future__ import annotations

import json
import textwrap

import numpy as np
import pytest
import scipy.sparse.linalg as spla
from conftest import run_pythons

from physgaia_env.solvers.pressure import PressureSolver


def apply_reference(mask, cx, cy, cz, p):
    """(A p)_c = sum over faces of coef (p_c - p_nb), p_nb = 0 unless the neighbour is an unknown (float64)."""
    unknown = mask == 1
    padded = np.pad(np.where(unknown, p, 0.0).astype(np.float64), 1)
    c = padded[1:-1, 1:-1, 1:-1]
    out = (
        cx[:-1] * (c - padded[:-2, 1:-1, 1:-1]) + cx[1:] * (c - padded[2:, 1:-1, 1:-1])
        + cy[:, :-1] * (c - padded[1:-1, :-2, 1:-1]) + cy[:, 1:] * (c - padded[1:-1, 2:, 1:-1])
        + cz[:, :, :-1] * (c - padded[1:-1, 1:-1, :-2]) + cz[:, :, 1:] * (c - padded[1:-1, 1:-1, 2:])
    )
    return np.where(unknown, out, 0.0)


def unit_coefs(shape, *, walls=(), dirichlet=True):
    """Unit face coefficients; the domain faces named in `walls` ("x-", "y+", ...) get 0, the others
    1 (Dirichlet outside) if `dirichlet`, else 0."""
    nx, ny, nz = shape
    coefs = [np.ones((nx + 1, ny, nz), np.float32), np.ones((nx, ny + 1, nz), np.float32), np.ones((nx, ny, nz + 1), np.float32)]
    for axis, c in enumerate(coefs):
        for side, index in (("-", 0), ("+", -1)):
            sl = [slice(None)] * 3
            sl[axis] = index
            if f"{'xyz'[axis]}{side}" in walls or not dirichlet:
                c[tuple(sl)] = 0.0
    return coefs


def load(solver, mask, coefs, rhs):
    solver.mask.from_numpy(mask.astype(np.int8))
    for field, c in zip((solver.coef_x, solver.coef_y, solver.coef_z), coefs):
        field.from_numpy(c.astype(np.float32))
    solver.rhs.from_numpy(rhs.astype(np.float32))


def pool(n):
    """Lower half liquid, upper half air; walls (coef 0) at the sides and the bottom (y is up)."""
    mask = np.zeros((n, n, n), np.int8)
    mask[:, : n // 2, :] = 1
    coefs = unit_coefs((n, n, n), walls=("x-", "x+", "y-", "z-", "z+"))
    rhs = np.random.default_rng(n).standard_normal((n, n, n)).astype(np.float32)
    return mask, coefs, rhs


@pytest.mark.parametrize("shape", [(8, 7, 9), (21, 13, 34)])
def test_operator_matches_numpy_reference_on_random_coefficients_and_mask(shape):
    """Random coefs (some 0 = walls), a random mask and odd shapes (odd extents on several levels): the
    solver's residual, recomputed with the numpy operator, is what it reports; so its operator is the stated one."""
    rng = np.random.default_rng(1)
    nx, ny, nz = shape
    mask = (rng.random(shape) < 0.7).astype(np.int8)
    face_shapes = ((nx + 1, ny, nz), (nx, ny + 1, nz), (nx, ny, nz + 1))
    coefs = [rng.random(s).astype(np.float32) * (rng.random(s) < 0.85) for s in face_shapes]
    rhs = rng.standard_normal(shape).astype(np.float32)
    solver = PressureSolver(shape)
    load(solver, mask, coefs, rhs)
    stats = solver.solve(tolerance=1e-6, max_iterations=200, warm_start=False)
    p = solver.p.to_numpy()
    cx, cy, cz = coefs
    diagonal = cx[:-1] + cx[1:] + cy[:, :-1] + cy[:, 1:] + cz[:, :, :-1] + cz[:, :, 1:]
    active = (mask == 1) & (diagonal > 0)  # a mask-1 cell with six zero faces has an empty row
    b = np.where(active, rhs, 0.0)
    numpy_rel = np.linalg.norm(b - apply_reference(mask, *coefs, p)) / np.linalg.norm(b)
    assert stats.converged and stats.relative_residual < 1e-6 and stats.iterations < 30
    assert numpy_rel < 1.5e-6
    assert numpy_rel == pytest.approx(stats.relative_residual, rel=0.05, abs=2e-7)
    assert np.all(p[mask == 0] == 0.0)


def test_manufactured_solution_in_a_dirichlet_box():
    n = 16
    shape = (n, n, n)
    coefs = unit_coefs(shape)
    mask = np.ones(shape, np.int8)
    x = (np.arange(n) + 0.5) / n
    exact = np.sin(np.pi * x)[:, None, None] * np.sin(2 * np.pi * x)[None, :, None] * np.cos(np.pi * x)[None, None, :] + 0.3
    rhs = apply_reference(mask, *coefs, exact)
    solver = PressureSolver(shape)
    load(solver, mask, coefs, rhs)
    stats = solver.solve(tolerance=1e-6, max_iterations=100, warm_start=False)
    assert stats.converged and stats.relative_residual < 1e-6 and stats.initial_residual == pytest.approx(1.0)
    error = np.abs(solver.p.to_numpy() - exact).max() / np.abs(exact).max()
    assert error < 2e-4


def test_multigrid_iterations_grow_slowly_and_beat_plain_cg():
    iterations = {}
    for n in (32, 64):
        mask, coefs, rhs = pool(n)
        solver = PressureSolver((n, n, n))
        load(solver, mask, coefs, rhs)
        stats = solver.solve(tolerance=1e-5, max_iterations=100, warm_start=False)
        assert stats.converged and stats.relative_residual < 1e-5
        iterations[n] = stats.iterations
    assert iterations[32] < 30 and iterations[64] < 30
    assert iterations[64] <= 1.5 * iterations[32]

    mask, coefs, rhs = pool(32)
    unknown = mask == 1
    op = spla.LinearOperator(
        (unknown.sum(),) * 2,
        matvec=lambda v: apply_reference(mask, *coefs, _scatter(unknown, v))[unknown],
    )
    count = []
    _, info = spla.cg(op, rhs[unknown].astype(np.float64), rtol=1e-5, maxiter=2000, callback=lambda _: count.append(1))
    assert info == 0
    assert 3 * iterations[32] < len(count), (iterations, len(count))


def _scatter(unknown, values):
    out = np.zeros(unknown.shape)
    out[unknown] = values
    return out


def _rigid_problem(n_bodies):
    """A small pool with `n_bodies` random (cells x 6) J boxes and random SPD inverse mass matrices."""
    n, box = 8, 4
    mask = np.zeros((n, n, n), np.int8)
    mask[:, :6, :] = 1
    coefs = unit_coefs((n, n, n), walls=("x-", "x+", "y-", "z-", "z+"))
    rng = np.random.default_rng(7)
    rhs = rng.standard_normal((n, n, n)).astype(np.float32)
    origins = [(1, 2, 3), (5, 4, -1)][:n_bodies]  # the second box sticks out of the grid and into the air
    jays = rng.standard_normal((n_bodies, box, box, box, 6)).astype(np.float32) * 0.3
    minvs = []
    for _ in range(n_bodies):
        m = rng.standard_normal((6, 6))
        minvs.append((m @ m.T / 6 + 0.1 * np.eye(6)).astype(np.float32))
    return mask, coefs, rhs, origins, jays, np.array(minvs), box


@pytest.fixture(scope="module")
def rigid_solver():
    return PressureSolver((8, 8, 8), max_rigid_bodies=2, rigid_box=4)


@pytest.fixture(scope="module")
def pool16_solver():
    return PressureSolver((16, 16, 16))


@pytest.mark.parametrize("n_bodies", [1, 2])
def test_low_rank_rigid_term_matches_dense_solve(n_bodies, rigid_solver):
    mask, coefs, rhs, origins, jays, minvs, box = _rigid_problem(n_bodies)
    n = mask.shape[0]
    solver = rigid_solver
    load(solver, mask, coefs, rhs)
    jfield = np.zeros((2, box, box, box, 6), np.float32)
    jfield[:n_bodies] = jays
    solver.rigid_J.from_numpy(jfield)
    solver.rigid_origin.from_numpy(np.array(origins + [(0, 0, 0)] * (2 - n_bodies), np.int32))
    solver.rigid_minv.from_numpy(np.concatenate([minvs, np.zeros((2 - n_bodies, 6, 6), np.float32)]))
    stats = solver.solve(tolerance=1e-6, max_iterations=200, warm_start=False, n_rigid=n_bodies)
    assert stats.converged

    unknown = mask == 1
    index = np.flatnonzero(unknown.ravel())
    dense = np.stack([apply_reference(mask, *coefs, _scatter(unknown, e))[unknown] for e in np.eye(len(index))], 1)
    jdense = []
    for (ox, oy, oz), jay in zip(origins, jays):
        full = np.zeros((n, n, n, 6))
        for a, b, c in np.ndindex(box, box, box):
            i, j, k = ox + a, oy + b, oz + c
            if 0 <= i < n and 0 <= j < n and 0 <= k < n:
                full[i, j, k] = jay[a, b, c]
        jdense.append(full[unknown])
    total = dense + sum(jk @ mk.astype(np.float64) @ jk.T for jk, mk in zip(jdense, minvs))
    expected = np.linalg.solve(total, rhs[unknown].astype(np.float64))
    p = solver.p.to_numpy()
    assert np.abs(p[unknown] - expected).max() < 1e-4 * np.abs(expected).max()
    for k, jk in enumerate(jdense):
        np.testing.assert_allclose(solver.rigid_impulse(k), jk.T @ p[unknown], rtol=1e-5, atol=1e-5)
    # the low-rank term matters: without it the answer is different
    assert np.abs(np.linalg.solve(dense, rhs[unknown]) - expected).max() > 1e-2 * np.abs(expected).max()


def test_singular_closed_box_converges_with_zero_mean():
    n = 16
    shape = (n, n, n)
    mask = np.ones(shape, np.int8)
    coefs = unit_coefs(shape, dirichlet=False)
    rhs = np.random.default_rng(3).standard_normal(shape).astype(np.float32) + 0.5  # not compatible as given
    solver = PressureSolver(shape)
    load(solver, mask, coefs, rhs)
    stats = solver.solve(tolerance=1e-5, max_iterations=100, warm_start=False)
    p = solver.p.to_numpy().astype(np.float64)
    b = rhs - rhs.mean(dtype=np.float64)
    assert stats.converged and stats.iterations < 30
    assert abs(p.mean()) < 1e-6 * np.abs(p).max()
    assert np.linalg.norm(b - apply_reference(mask, *coefs, p)) / np.linalg.norm(b) < 1.5e-5


def test_a_closed_two_cell_pocket_is_pinned_and_the_open_liquid_is_solved_as_without_it():
    """Two liquid cells walled in except towards each other, beside an open pool: a singular 2x2 block
    that the global projection does not reach. Its rhs (1, 0) has no solution, so the first attempt
    diverges; the retry pins the pocket and the open pool's pressure is the pocket-free solve's."""
    n = 12
    mask, coefs, rhs = pool(n)
    cx, cy, cz = coefs
    pocket = [(5, 2, 5), (6, 2, 5)]
    for i, j, k in pocket:  # wall off both cells: every face but the one between them
        cx[i, j, k] = cx[i + 1, j, k] = cy[i, j, k] = cy[i, j + 1, k] = cz[i, j, k] = cz[i, j, k + 1] = 0.0
    cx[6, 2, 5] = 1.0
    rhs[pocket[0]], rhs[pocket[1]] = 1.0, 0.0
    solver = PressureSolver(mask.shape)
    load(solver, mask, coefs, rhs)
    stats = solver.solve(tolerance=1e-5, max_iterations=200, warm_start=False)
    assert stats.converged and stats.pockets == 1 and stats.relative_residual < 1e-5
    p = solver.p.to_numpy().astype(np.float64)
    assert np.all(np.isfinite(p))
    # the pinned (lowest-index) cell holds p = 0 towards its Dirichlet face: pocket rows are A p = b with
    # the pin's diagonal doubled, i.e. 2 p0 - p1 = 1 and p1 - p0 = 0
    np.testing.assert_allclose(p[pocket[0]], 1.0, rtol=1e-4)
    np.testing.assert_allclose(p[pocket[1]], 1.0, rtol=1e-4)
    open_mask = mask.copy()
    for cell in pocket:
        open_mask[cell] = 0
    reference = PressureSolver(mask.shape)
    load(reference, open_mask, coefs, rhs)
    plain = reference.solve(tolerance=1e-7, max_iterations=200, warm_start=False)
    assert plain.converged and plain.pockets == 0
    open_cells = open_mask == 1
    expected = reference.p.to_numpy().astype(np.float64)[open_cells]
    assert np.abs(p[open_cells] - expected).max() < 1e-4 * np.abs(expected).max()


def test_non_convergence_is_reported_with_a_finite_result(pool16_solver):
    mask, coefs, rhs = pool(16)
    solver = pool16_solver
    load(solver, mask, coefs, rhs)
    stats = solver.solve(tolerance=1e-12, max_iterations=1, warm_start=False)
    assert not stats.converged and stats.iterations == 1 and stats.breakdown == ""
    assert 0 < stats.relative_residual < 1 and np.all(np.isfinite(solver.p.to_numpy()))


def test_zero_rhs_returns_zero_pressure_and_warm_start_takes_fewer_iterations(pool16_solver):
    mask, coefs, rhs = pool(16)
    solver = pool16_solver
    load(solver, mask, coefs, np.zeros_like(rhs))
    solver.p.from_numpy(np.ones(mask.shape, np.float32))
    stats = solver.solve(tolerance=1e-5, max_iterations=10)
    assert stats.converged and stats.iterations == 0 and not solver.p.to_numpy().any()
    load(solver, mask, coefs, rhs)
    cold = solver.solve(tolerance=1e-6, max_iterations=50, warm_start=False)
    warm = solver.solve(tolerance=1e-6, max_iterations=50, warm_start=True)
    assert cold.converged and warm.iterations < cold.iterations


def test_bad_input_is_named():
    mask, coefs, rhs = pool(8)
    solver = PressureSolver(mask.shape)
    coefs[1][2, 3, 4] = -1.0
    load(solver, mask, coefs, rhs)
    with pytest.raises(ValueError, match="negative or non-finite"):
        solver.solve(tolerance=1e-5, max_iterations=10)
    with pytest.raises(ValueError, match="max_rigid_bodies"):
        solver.solve(tolerance=1e-5, max_iterations=10, n_rigid=1)
    with pytest.raises(ValueError, match="tolerance"):
        solver.solve(tolerance=0.0, max_iterations=10)
    with pytest.raises(ValueError, match="rigid_box"):
        PressureSolver((8, 8, 8), max_rigid_bodies=1)


DETERMINISM_SCRIPT = textwrap.dedent(
    """
    import hashlib, json, sys
    import numpy as np
    import taichi as ti
    ti.init(arch=ti.cpu, cpu_max_num_threads=int(sys.argv[1]), default_fp=ti.f32, offline_cache=True, log_level=ti.ERROR)
    sys.path.insert(0, sys.argv[2])
    from test_pressure import load, pool
    from physgaia_env.solvers.pressure import PressureSolver
    mask, coefs, rhs = pool(24)
    solver = PressureSolver(mask.shape, max_rigid_bodies=1, rigid_box=6)
    load(solver, mask, coefs, rhs)
    rng = np.random.default_rng(5)
    solver.rigid_J.from_numpy(rng.standard_normal((1, 6, 6, 6, 6)).astype(np.float32))
    solver.rigid_origin.from_numpy(np.array([[9, 6, 9]], np.int32))
    m = rng.standard_normal((6, 6))
    solver.rigid_minv.from_numpy((m @ m.T / 6).astype(np.float32)[None])
    stats = solver.solve(tolerance=1e-6, max_iterations=100, warm_start=False, n_rigid=1)
    digest = hashlib.sha256(solver.p.to_numpy().tobytes() + solver.rigid_impulse(0).tobytes()).hexdigest()
    print(json.dumps({"digest": digest, "iterations": stats.iterations, "residual": stats.relative_residual}))
    """
)


def test_bits_do_not_depend_on_the_thread_count():
    folder = str(__import__("pathlib").Path(__file__).parent)
    results = []
    for done in run_pythons(*(["-c", DETERMINISM_SCRIPT, str(threads), folder] for threads in (1, 2))):
        assert done.returncode == 0, done.stderr[-2000:]
        results.append(json.loads(done.stdout.strip().splitlines()[-1]))
    assert results[0]["iterations"] > 3
    assert results[0] == results[1]
