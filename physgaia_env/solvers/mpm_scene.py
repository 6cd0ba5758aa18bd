"""Turn the MPM part of a `Scene` into an `MPMModel`: grid, particles, materials, colliders.

Particles fill each body on a lattice of spacing dx / particles_per_cell_axis. Which lattice
points belong to a body is decided before jitter, so the particle count depends only on the
scene and the quality preset; the seed then jitters every point by up to a quarter spacing per
axis. Two seeds give two independent particle samplings of the same bodies (the oracle of the
forecasting metrics) with identical array shapes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..geometry import HalfSpace, sample_volume
from ..materials import ChunkyMaterial, ElasticMaterial, Material, ViscousMaterial
from ..quality import QualityPreset
from ..scene import Muscle, Scene
from . import layout_cache
from .mpm import KIND_CHUNKY, KIND_ELASTIC, KIND_VISCOUS, NU_CAP, MPMMaterialTable, MPMModel

_KINDS = {ElasticMaterial: KIND_ELASTIC, ViscousMaterial: KIND_VISCOUS, ChunkyMaterial: KIND_CHUNKY}
#: Grid margin (cells) around the scene's domain, so a particle at the domain edge keeps its stencil.
GRID_MARGIN_CELLS = 3
JITTER_FRACTION = 0.5  # of the spacing, peak to peak


@dataclass(frozen=True)
class ParticleLayout:
    """Seed-independent facts about the particles: counts, ids, colours, rest lattice."""

    lattice_m: np.ndarray  # (N, 3) un-jittered rest positions
    body_id: np.ndarray  # (N,) int32
    material_id: np.ndarray  # (N,) int32
    actuator_id: np.ndarray  # (N,) int32, -1 passive
    colors: np.ndarray  # (N, 3) float32
    spacing_m: float
    body_slices: tuple[slice, ...]


def material_table(scene: Scene) -> tuple[list[str], MPMMaterialTable]:
    """Material names (index = material id) and their MPM constants."""
    names = sorted(scene.materials)
    mats: list[Material] = [scene.materials[n] for n in names]

    def col(fn) -> np.ndarray:
        return np.array([fn(m) for m in mats], dtype=np.float64)

    table = MPMMaterialTable(
        kind=np.array([_KINDS[type(m)] for m in mats], dtype=np.int32),
        mu_pa=col(lambda m: 0.0 if isinstance(m, ViscousMaterial) else m.shear_modulus_pa),
        lambda_pa=col(lambda m: _bulk_lambda(m)),
        shear_viscosity_pa_s=col(lambda m: getattr(m, "shear_viscosity_pa_s", 0.0)),
        bulk_viscosity_pa_s=col(lambda m: getattr(m, "bulk_viscosity_pa_s", 0.0)),
        density_kg_m3=col(lambda m: m.density_kg_m3),
        critical_compression=col(lambda m: getattr(m, "critical_compression", 0.0)),
        critical_stretch=col(lambda m: getattr(m, "critical_stretch", 0.0)),
    )
    return names, table


def _bulk_lambda(material: Material) -> float:
    """lambda for solids; for the viscous fluid, its bulk modulus K (the solver uses lambda + 2 mu / 3, mu = 0)."""
    if isinstance(material, ViscousMaterial):
        nu = min(material.poissons_ratio, NU_CAP)
        return material.youngs_modulus_pa / (3.0 * (1.0 - 2.0 * nu))
    return material.lame_lambda_pa(NU_CAP)


def grid_geometry(scene: Scene, preset: QualityPreset) -> tuple[np.ndarray, float, tuple[int, int, int]]:
    """Grid origin, dx and node counts covering the scene's domain plus a margin."""
    lo = np.asarray(scene.domain_lo_m)
    hi = np.asarray(scene.domain_hi_m)
    dx = float((hi - lo).max() / preset.grid_cells)
    cells = np.ceil((hi - lo) / dx - 1e-9).astype(int) + 2 * GRID_MARGIN_CELLS
    origin = lo - GRID_MARGIN_CELLS * dx
    return origin, dx, tuple(int(c) + 1 for c in cells)


def particle_layout(scene: Scene, preset: QualityPreset) -> ParticleLayout:
    """Sample every body on the rest lattice and label particles (once per env; cached on disk).

    The disk cache (`layout_cache`) returns exactly the arrays sampling would give; a missing,
    unreadable or malformed entry is sampled again and rewritten.
    """
    _, dx, _ = grid_geometry(scene, preset)
    spacing = dx / preset.particles_per_cell_axis
    names = sorted(scene.materials)
    muscles = [a for a in scene.actuators if isinstance(a, Muscle)]
    inputs = (
        "particle_layout",
        spacing,
        names,
        [(b.name, b.shape, b.material, b.color, b.color_fn, b.part_fn, b.part_names) for b in scene.bodies],
        [(m.body, m.parts) for m in muscles],
    )
    return layout_cache.cached(
        inputs,
        lambda: _sample_layout(scene, spacing, names, muscles),
        lambda arrays: _layout_from_arrays(arrays, spacing, len(scene.bodies)),
    )


def _sample_layout(scene: Scene, spacing: float, names: list[str], muscles: list[Muscle]) -> dict[str, np.ndarray]:
    """The layout's arrays (see `_layout_from_arrays`), sampled body by body."""
    actuated: dict[str, list[tuple[int, Muscle]]] = {}
    for index, muscle in enumerate(muscles):
        actuated.setdefault(muscle.body, []).append((index, muscle))
    pieces, bodies, mats, acts, colors = [], [], [], [], []
    for body_index, body in enumerate(scene.bodies):
        points = sample_volume(body.shape, spacing, np.random.default_rng(0), jitter=0.0).astype(np.float64)
        n = len(points)
        act = np.full(n, -1, np.int32)
        if body.name in actuated:
            labels = np.asarray(body.part_fn(points))
            for index, muscle in actuated[body.name]:
                wanted = [body.part_names.index(p) for p in muscle.parts]
                act[np.isin(labels, wanted)] = index
        rgb = np.broadcast_to(np.asarray(body.color, np.float32), (n, 3))
        if body.color_fn is not None:
            rgb = np.asarray(body.color_fn(points), np.float32)
        pieces.append(points)
        bodies.append(np.full(n, body_index, np.int32))
        mats.append(np.full(n, names.index(body.material), np.int32))
        acts.append(act)
        colors.append(rgb)
    return {
        "lattice_m": np.concatenate(pieces),
        "body_id": np.concatenate(bodies),
        "material_id": np.concatenate(mats),
        "actuator_id": np.concatenate(acts),
        "colors": np.ascontiguousarray(np.concatenate(colors), np.float32),
        "body_counts": np.array([len(p) for p in pieces], np.int64),
    }


def _layout_from_arrays(arrays: dict[str, np.ndarray], spacing: float, n_bodies: int) -> ParticleLayout | None:
    """A read-only `ParticleLayout` from its arrays; None if they are missing or inconsistent."""
    expected = {
        "lattice_m": (np.float64, 2),
        "body_id": (np.int32, 1),
        "material_id": (np.int32, 1),
        "actuator_id": (np.int32, 1),
        "colors": (np.float32, 2),
        "body_counts": (np.int64, 1),
    }
    if set(arrays) != set(expected) or any(
        arrays[name].dtype != dtype or arrays[name].ndim != ndim for name, (dtype, ndim) in expected.items()
    ):
        return None
    n = len(arrays["lattice_m"])
    counts = arrays["body_counts"]
    if (
        len(counts) != n_bodies
        or counts.min(initial=0) < 0
        or int(counts.sum()) != n
        or arrays["lattice_m"].shape != (n, 3)
        or arrays["colors"].shape != (n, 3)
        or any(len(arrays[name]) != n for name in ("body_id", "material_id", "actuator_id"))
    ):
        return None
    starts = np.concatenate([[0], np.cumsum(counts)]).tolist()
    layout = ParticleLayout(
        lattice_m=arrays["lattice_m"],
        body_id=arrays["body_id"],
        material_id=arrays["material_id"],
        actuator_id=arrays["actuator_id"],
        colors=arrays["colors"],
        spacing_m=spacing,
        body_slices=tuple(slice(a, b) for a, b in zip(starts[:-1], starts[1:])),
    )
    for array in (layout.lattice_m, layout.body_id, layout.material_id, layout.actuator_id, layout.colors):
        array.setflags(write=False)  # shared with every info dict: read-only
    return layout


def initial_state(scene: Scene, layout: ParticleLayout, seed: int | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Jittered rest positions, initial velocities and APIC affine matrices for a seed.

    Each body moves rigidly: v = v0 + omega x (x - centroid), whose velocity gradient is the
    skew matrix [omega]_x. APIC's C_p approximates grad v, so it starts at [omega]_x: with C = 0
    the first transfer would see a spinning body as locally translating particles and lose
    part of its rotational energy.
    """
    rng = np.random.default_rng(seed)
    jitter = (rng.random(layout.lattice_m.shape) - 0.5) * (JITTER_FRACTION * layout.spacing_m)
    x = layout.lattice_m + jitter
    v = np.zeros_like(x)
    C = np.zeros((len(x), 3, 3))
    for body, part in zip(scene.bodies, layout.body_slices):
        omega = np.asarray(body.initial_angular_velocity_rad_s, np.float64)
        centroid = layout.lattice_m[part].mean(axis=0)
        v[part] = np.asarray(body.initial_velocity_m_s) + np.cross(omega, x[part] - centroid)
        C[part] = skew(omega)
    return x.astype(np.float32), v.astype(np.float32), C.astype(np.float32)


def skew(omega: np.ndarray) -> np.ndarray:
    """The matrix [omega]_x with [omega]_x r = omega x r."""
    wx, wy, wz = omega
    return np.array([[0.0, -wz, wy], [wz, 0.0, -wx], [-wy, wx, 0.0]])


def collider_fields(scene: Scene, origin: np.ndarray, dx: float, shape: tuple[int, int, int]):
    """Nearest-collider signed distance, normal and friction on the grid nodes (None without colliders).

    Cached on disk like the particle layout (`layout_cache.collider_fields`).
    """
    return layout_cache.collider_fields(scene.colliders, origin, dx, shape)


def ground_planes(scene: Scene) -> tuple:
    """The scene's unbounded planar colliders as ((normal xyz), offset, friction): they act outside the grid too."""
    return tuple(
        (tuple(float(v) for v in c.shape.normal), float(c.shape.offset), float(c.friction))
        for c in scene.colliders
        if isinstance(c.shape, HalfSpace)
    )


def build_mpm_model(scene: Scene, preset: QualityPreset, layout: ParticleLayout, seed: int | None) -> MPMModel:
    """The static MPM model of `scene` at `preset`, with initial particles jittered by `seed`."""
    origin, dx, shape = grid_geometry(scene, preset)
    _, table = material_table(scene)
    sdf, normal, friction = collider_fields(scene, origin, dx, shape)
    muscles = [a for a in scene.actuators if isinstance(a, Muscle)]
    x, v, C = initial_state(scene, layout, seed)
    return MPMModel(
        grid_origin_m=origin,
        dx_m=dx,
        grid_shape=shape,
        particle_volume_m3=layout.spacing_m**3,
        positions_m=x,
        velocities_m_s=v,
        affine_velocity_1_s=C,
        material_id=layout.material_id,
        body_id=layout.body_id,
        actuator_id=layout.actuator_id,
        materials=table,
        n_bodies=len(scene.bodies),
        actuator_fibre=np.array([m.fibre_direction for m in muscles], np.float64).reshape(-1, 3),
        actuator_max_stress_pa=np.array([m.max_stress_pa for m in muscles], np.float64),
        collider_sdf_m=sdf,
        collider_normal=normal,
        collider_friction=friction,
        ground_planes=ground_planes(scene),
        gravity_m_s2=np.asarray(scene.gravity_m_s2, np.float64),
    )
