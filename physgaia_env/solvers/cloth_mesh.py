"""Cloth meshes and their constraint topology for the XPBD solver (pure numpy / scipy).

* ``grid_cloth`` / ``tube_cloth``: a rectangular sheet and the open tube of the 'tube flag',
  consistently wound triangles.
* ``mesh_edges``, ``bending_stencils`` (with rest dihedral angles), ``vertex_masses`` (lumped from
  the areal density), ``geodesic_distances`` (rest path length to the nearest pin, for long-range
  attachments) and ``greedy_colors`` (constraint colouring: constraints of one colour share no
  vertex, so a colour is projected in parallel with no race and no atomics).

Every function is deterministic: the same mesh gives the same arrays and colours on any machine.
"""

from __future__ import annotations

import numpy as np


class ClothMeshError(ValueError):
    """A cloth mesh is not usable (bad shape, degenerate or inconsistently wound triangles)."""


def _rect_triangles(n_u: int, n_v: int, wrap_u: bool) -> np.ndarray:
    """Triangles of an n_u x n_v vertex lattice (vertex (i, j) at i * n_v + j), alternating diagonals.

    With ``wrap_u`` the last row connects back to the first (a tube). Winding: (i, j) -> (i+1, j) ->
    (i+1, j+1) is counter-clockwise seen from +u x +v.
    """
    rows = n_u if wrap_u else n_u - 1
    i, j = np.meshgrid(np.arange(rows), np.arange(n_v - 1), indexing="ij")
    i, j = i.ravel(), j.ravel()
    i1 = (i + 1) % n_u
    a, b, c, d = i * n_v + j, i1 * n_v + j, i1 * n_v + j + 1, i * n_v + j + 1
    flip = (i + j) % 2 == 1  # alternate the diagonal: no preferred shear direction
    t1 = np.where(flip[:, None], np.stack([a, b, d], 1), np.stack([a, b, c], 1))
    t2 = np.where(flip[:, None], np.stack([b, c, d], 1), np.stack([a, c, d], 1))
    return np.concatenate([t1, t2]).astype(np.int32)


def grid_cloth(n_u: int, n_v: int, size_u_m: float, size_v_m: float, origin=(0.0, 0.0, 0.0),
               axis_u=(1.0, 0.0, 0.0), axis_v=(0.0, 0.0, 1.0)) -> tuple[np.ndarray, np.ndarray]:
    """A flat rectangular sheet of n_u x n_v vertices spanning size_u x size_v metres.

    Vertex (i, j) (index i * n_v + j) sits at origin + (i / (n_u-1)) size_u axis_u + (j / (n_v-1))
    size_v axis_v. Returns (vertices (V, 3) float32, triangles (T, 3) int32).
    """
    if n_u < 2 or n_v < 2:
        raise ClothMeshError(f"grid_cloth needs at least 2 x 2 vertices, got {n_u} x {n_v}")
    if not (size_u_m > 0 and size_v_m > 0):
        raise ClothMeshError(f"grid_cloth sizes must be > 0 metres, got {size_u_m} x {size_v_m}")
    au, av = np.asarray(axis_u, float), np.asarray(axis_v, float)
    u = np.linspace(0.0, size_u_m, n_u)
    v = np.linspace(0.0, size_v_m, n_v)
    pts = np.asarray(origin, float) + u[:, None, None] * au + v[None, :, None] * av
    return pts.reshape(-1, 3).astype(np.float32), _rect_triangles(n_u, n_v, wrap_u=False)


def tube_cloth(n_around: int, n_along: int, radius_m: float, length_m: float, centre=(0.0, 0.0, 0.0),
               axis: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """An open tube (the 'tube flag'): n_around x n_along vertices on a cylinder about world `axis`.

    Ring k (k = 0..n_along-1) lies at `centre` + (k / (n_along-1) - 1/2) length along the axis;
    vertex (i, k) has index i * n_along + k. Returns (vertices float32, triangles int32), wound so
    that normals point outwards.
    """
    if n_around < 3 or n_along < 2:
        raise ClothMeshError(f"tube_cloth needs >= 3 vertices around and >= 2 along, got {n_around} x {n_along}")
    if not (radius_m > 0 and length_m > 0):
        raise ClothMeshError(f"tube_cloth radius and length must be > 0 metres, got {radius_m}, {length_m}")
    if axis not in (0, 1, 2):
        raise ClothMeshError(f"tube_cloth axis must be 0, 1 or 2 (x, y, z), got {axis!r}")
    e1, e2 = (axis + 1) % 3, (axis + 2) % 3
    phi = 2.0 * np.pi * np.arange(n_around) / n_around
    s = (np.linspace(0.0, 1.0, n_along) - 0.5) * length_m
    pts = np.zeros((n_around, n_along, 3))
    pts[..., axis] = s[None, :]
    pts[..., e1] = radius_m * np.cos(phi)[:, None]
    pts[..., e2] = radius_m * np.sin(phi)[:, None]
    pts = pts.reshape(-1, 3) + np.asarray(centre, float)
    # (around) x (along) = e_phi x e_axis = e_radial: the lattice winding already faces outwards.
    return pts.astype(np.float32), _rect_triangles(n_around, n_along, wrap_u=True)


def check_mesh(vertices: np.ndarray, triangles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Validated copies: vertices (V, 3) finite float32, triangles (T, 3) int32 in range, non-degenerate."""
    x = np.asarray(vertices, dtype=np.float64)
    t = np.asarray(triangles)
    if x.ndim != 2 or x.shape[1] != 3 or len(x) < 3 or not np.isfinite(x).all():
        raise ClothMeshError(f"cloth vertices must be a finite (V >= 3, 3) array, got shape {x.shape}")
    if t.ndim != 2 or t.shape[1] != 3 or len(t) == 0 or not np.issubdtype(t.dtype, np.integer):
        raise ClothMeshError(f"cloth triangles must be a (T >= 1, 3) integer array, got {t.shape} {t.dtype}")
    if t.min() < 0 or t.max() >= len(x):
        raise ClothMeshError(f"cloth triangle indices must be in [0, {len(x) - 1}], got [{t.min()}, {t.max()}]")
    area = triangle_areas(x, t)
    if np.any(area <= 1e-12 * max(1.0, float(np.ptp(x, axis=0).max()) ** 2)):
        raise ClothMeshError(f"{int(np.sum(area <= 0))} cloth triangles have zero area: remove or fix them")
    return x.astype(np.float32), t.astype(np.int32)


def triangle_areas(x: np.ndarray, tris: np.ndarray) -> np.ndarray:
    x = np.asarray(x, np.float64)
    return 0.5 * np.linalg.norm(np.cross(x[tris[:, 1]] - x[tris[:, 0]], x[tris[:, 2]] - x[tris[:, 0]]), axis=1)


def vertex_masses(x: np.ndarray, tris: np.ndarray, areal_density_kg_m2: float) -> np.ndarray:
    """Lumped masses (V,) float64: each triangle gives a third of its mass to each of its vertices."""
    m = np.zeros(len(x))
    np.add.at(m, tris.ravel(), np.repeat(triangle_areas(x, tris) * areal_density_kg_m2 / 3.0, 3))
    return m


def mesh_edges(tris: np.ndarray) -> np.ndarray:
    """Unique undirected edges (E, 2) int32, each as (low, high), sorted."""
    e = np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]])
    return np.unique(np.sort(e, axis=1), axis=0).astype(np.int32)


def bending_stencils(x: np.ndarray, tris: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Interior-edge stencils (B, 4) int32 (o1, o2, e0, e1) and rest dihedral angles (B,) float32.

    o1 and o2 are the vertices opposite the shared edge (e0, e1) in the two triangles; the triangle
    of o1 runs e0 -> e1, that of o2 e1 -> e0 (the orientation `dihedral_angle` expects). Raises for
    inconsistently wound or non-manifold meshes, whose bending would be ill defined.
    """
    half = np.concatenate([tris[:, [0, 1, 2]], tris[:, [1, 2, 0]], tris[:, [2, 0, 1]]])  # (u, v, opposite)
    key_dir = half[:, 0].astype(np.int64) * len(x) + half[:, 1]
    if len(np.unique(key_dir)) != len(key_dir):
        raise ClothMeshError("cloth triangles are not consistently wound (a directed edge appears twice) "
                             "or the mesh is non-manifold: orient all triangles the same way")
    forward = half[half[:, 0] < half[:, 1]]
    backward = half[half[:, 0] > half[:, 1]]
    fkey = forward[:, 0].astype(np.int64) * len(x) + forward[:, 1]
    bkey = backward[:, 1].astype(np.int64) * len(x) + backward[:, 0]
    common, fi, bi = np.intersect1d(fkey, bkey, assume_unique=True, return_indices=True)
    f, b = forward[fi], backward[bi]
    stencils = np.stack([f[:, 2], b[:, 2], f[:, 0], f[:, 1]], axis=1).astype(np.int32)
    return stencils, dihedral_angle(np.asarray(x, np.float64), stencils).astype(np.float32)


def dihedral_angle(x: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Signed dihedral angle (rad, 0 when flat) of stencils (o1, o2, e0, e1), as the solver computes it."""
    x1, x2, x3, x4 = x[s[:, 0]], x[s[:, 1]], x[s[:, 2]], x[s[:, 3]]
    n1 = np.cross(x3 - x1, x4 - x1)
    n2 = np.cross(x4 - x2, x3 - x2)
    e = x4 - x3
    e_hat = e / np.linalg.norm(e, axis=1, keepdims=True)
    return np.arctan2(np.einsum("ij,ij->i", np.cross(n2, n1), e_hat), np.einsum("ij,ij->i", n1, n2))


def geodesic_distances(x: np.ndarray, edges: np.ndarray, sources: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rest path length along mesh edges from each vertex to its nearest source, and that source.

    Returns (distance (V,) float64, inf where unreachable; nearest source vertex (V,) int32, -1 there).
    """
    from scipy.sparse import coo_matrix  # here: `physgaia_env.scene` imports this module, and scipy.sparse takes 0.2 s
    from scipy.sparse.csgraph import dijkstra

    n = len(x)
    length = np.linalg.norm(x[edges[:, 0]] - x[edges[:, 1]], axis=1)
    graph = coo_matrix((np.concatenate([length, length]),
                        (np.concatenate([edges[:, 0], edges[:, 1]]), np.concatenate([edges[:, 1], edges[:, 0]]))),
                       shape=(n, n)).tocsr()
    dist, _, src = dijkstra(graph, directed=False, indices=np.asarray(sources), min_only=True,
                            return_predecessors=True)
    src = np.where(np.isfinite(dist), src, -1).astype(np.int32)
    return dist, src


def greedy_colors(constraints: np.ndarray, n_vertices: int) -> np.ndarray:
    """Colour (C,) int32 per constraint such that constraints of one colour share no vertex.

    Greedy in constraint order with per-vertex bitmasks of used colours (deterministic).
    """
    used = [0] * n_vertices
    colors = np.empty(len(constraints), np.int32)
    for k, verts in enumerate(constraints.tolist()):
        mask = 0
        for v in verts:
            mask |= used[v]
        c = (~mask & (mask + 1)).bit_length() - 1  # lowest free colour
        colors[k] = c
        bit = 1 << c
        for v in verts:
            used[v] |= bit
    return colors


def isometric_bending_coefficients(x: np.ndarray, stencils: np.ndarray) -> np.ndarray:
    """Quadratic (isometric) bending weights K (B, 4) of flat stencils (o1, o2, e0, e1).

    K spans the null space of [1; u; v] over the stencil's four rest vertices (u, v their
    coordinates in the rest plane), the direction of Bergou et al.'s (2006) cotangent weights, so
    C = sum_i K_i x_i vanishes for any flat (rigid or in-plane affine) placement; it is scaled so
    that turning one wing about the hinge by a small angle theta gives |C| = theta. Under
    isometric bending |C| = theta to first order (2 sin(theta / 2) for one wing turned alone).
    """
    p = np.asarray(x, np.float64)[stencils]  # (B, 4, 3)
    e = p[:, 3] - p[:, 2]
    e_hat = e / np.linalg.norm(e, axis=1, keepdims=True)
    n = np.cross(e, p[:, 0] - p[:, 2])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    b = np.cross(n, e_hat)
    rel = p - p[:, 2:3]
    a = np.stack([np.ones(p.shape[:2]), np.einsum("bij,bj->bi", rel, e_hat), np.einsum("bij,bj->bi", rel, b)], axis=1)
    k = np.linalg.svd(a)[2][:, -1, :]  # (B, 4) unit null vectors
    arm = np.abs(np.einsum("bj,bj->b", rel[:, 1], b))  # o2's distance from the hinge
    k = k / (np.abs(k[:, 1]) * arm)[:, None]
    # A weight is exactly 0 where the other three vertices are collinear (alternating diagonals);
    # clear the SVD's round-off there, or a stencil whose only free vertex it is would see a
    # gradient of ~1e-16 and an unbounded damping term.
    k[np.abs(k) < 1e-6 * np.abs(k).max(axis=1, keepdims=True)] = 0.0
    return k.astype(np.float32)
