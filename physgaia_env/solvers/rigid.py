"""MuJoCo rigid bodies: MJCF generated from the scene's `RigidBody`s and static `Collider`s.

`make_rigid_model` turns a scene's rigid bodies (each a geometry `Shape` with a `RigidMaterial`)
and its static colliders into one MJCF model, plus everything the other solvers and the ground
truth need from the bodies (mass, rest mesh, a fixed surface sample, a body-frame signed-distance
grid for the cloth). `RigidSolver` steps it with MuJoCo, one `mj_step` per substep.

Frames
------
Each body is a MuJoCo body with a free joint whose frame origin is the body's centre of mass at
rest and whose axes are the world axes at rest. Its pose (p, q) (position, unit quaternion w x y
z) maps a rest-body-frame point x_b = x_rest_world - com_rest to the world point R(q) x_b + p.
Velocities are world-frame: v the COM velocity, w the angular velocity (MuJoCo's free joint keeps
w in the body frame; `velocities` rotates it).

Equations
---------
Newton-Euler for each body, integrated by MuJoCo (semi-implicit Euler, `integrator="Euler"`):
  M dv/dt = M g + F + F_c,  I dw/dt + w x I w = T + T_c,
F, T the applied wrench (`step(dt, wrench_world)`: force in N and torque in N m about the COM,
through `xfrc_applied`), F_c, T_c MuJoCo's contact forces against the static colliders and the
other bodies. Contacts are MuJoCo's soft constraints (elliptic friction cones, Coulomb friction
mu = the larger of the two geoms' coefficients, MuJoCo's rule): a contact of penetration r and
approach speed r' is driven towards the reference acceleration a_ref = -b r' - k r with
k = 1 / (d_max tau zeta)^2, b = 2 / (d_max tau), tau = `contact_time_constant_s`, zeta = 1
(critically damped), and mixed with the unconstrained motion by the impedance d in [0.9, 0.95]
(MuJoCo's default solimp).

Geometry
--------
Box (unrounded), Sphere, Ellipsoid, Capsule and Cylinder (unrounded), placed by any nesting of
`Transformed` and grouped by `Union` (one geom per child; a smooth union's fillets are not
represented, and overlapping children count their overlap twice in the mass), become the matching
MuJoCo primitives; a HalfSpace collider becomes a plane. A Torus collides as a ring of capsules of
its tube radius (`torus_capsule_count`: 13 for a cereal loop, chord error 5 % of the tube radius),
so its hole stays open, and weighs exactly as the solid torus through a non-colliding box of the
same mass and inertia. (MuJoCo's bundled `mujoco.sdf.torus` plugin was measured against this ring
on 12 tori dropped onto a peg, mujoco 4.0.1: 1.9 ms against 0.33 ms per step, and a mass 45 %
off, from its coarse marching-cubes mesh.) A BowlShell or a Lathe (solids of revolution, often
hollow: a bowl, a basin) becomes convex tiles, each a piece of its profile (spherical bands of the
bowl; the Lathe's polygon cut into convex parts) turned through one of `REVOLVED_SECTORS` sectors,
so it keeps its hollow (a tile bulges past a concave surface by under 0.9 % of its radius). Any
other shape (rounded boxes and cylinders, an Intersection such as a ship's hull, a statue) becomes
a mesh geom from `shape.mesh()`, which MuJoCo collides as its convex hull and, here, weighs as its
convex hull (`inertia="convex"`): a concave one (a Difference, a house) acts as its filled hull for
rigid bodies. Mass = density x volume of the geoms.

Time-step rule
--------------
`substeps_for_frame(frame_dt)`: substeps = ceil(frame_dt / dt_max) with dt_max the smallest of
- `timestep_s` ("timestep": the model's largest step);
- tau / 2 ("contact": MuJoCo needs a contact's time constant to span at least two steps, else it
  silently softens the contact to 2 dt);
- cfl h_min / s_max ("motion": no body point moves more than `cfl` times the body's thinnest
  half-extent h_min per step, s_max = |v| + |w| r the fastest surface point, so discrete
  collision detection sees each contact before the bodies cross).

Limits
------
- Soft contacts penetrate: a body resting under gravity sinks about
  (1 - d) g / (d k) (0.2 mm at tau = 0.02 s), and an impact penetrates of order v tau / 10.
- Collision is discrete, at the substep: bodies thinner than their motion per substep can pass
  through each other (the "motion" term keeps that from happening at the rule's step).
- Mesh geoms are convex hulls; see Geometry.
- Determinism: MuJoCo on one thread is bitwise reproducible; `get_state` / `set_state` carry the
  full integration state (qpos, qvel, act, warm start, applied forces, time), so a continued run
  is bitwise identical.
- Divergence (non-finite state, MuJoCo's bad-acceleration warning, a body faster than
  `max_speed_m_s`) raises `DivergenceError` naming the body and the fix (MuJoCo itself also
  prints its warning and appends it to MUJOCO_LOG.TXT in the working directory).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping, Sequence

import mujoco
import numpy as np

from ..geometry import (
    BowlShell,
    Box,
    Capsule,
    Cylinder,
    Ellipsoid,
    HalfSpace,
    Lathe,
    Shape,
    Sphere,
    Torus,
    Transformed,
    Union,
)
from ..geometry.rotation import quaternion_matrices
from .common import DivergenceError, SubstepLimitError
from .layout_cache import shape_fields

__all__ = ["RigidFrameStats", "RigidModel", "RigidSolver", "make_rigid_model", "quaternion_matrices",
           "torus_capsule_count"]

#: MuJoCo's default contact time constant (s): critically damped soft contacts.
DEFAULT_CONTACT_TIME_CONSTANT_S = 0.02
#: Rolling and torsional friction of every geom (MuJoCo's defaults).
TORSIONAL_FRICTION = 0.005
ROLLING_FRICTION = 0.0001
#: Largest body-frame signed-distance grid (nodes) per body.
MAX_SDF_NODES = 8_000_000
#: A torus collides as a ring of capsules whose centre line strays at most this fraction of the tube radius
#: from the centre circle (the chord error; see `torus_capsule_count`).
TORUS_CHORD_FRACTION = 0.05
#: Solids of revolution (BowlShell, Lathe) collide as convex tiles: this many sectors around the axis, and
#: spherical bands no wider than this angle (rad); each tile's hull bulges past a concave surface by at most
#: 1 - cos(pi / 24) = 0.86 % of its radius.
REVOLVED_SECTORS = 24
BOWL_BAND_RAD = 2.0 * math.acos(0.99)
# cylinder: MuJoCo's axis is local z, ours local y: rotation by -90 degrees about x maps z to y
_Z_TO_Y = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


def _fmt(values) -> str:
    return " ".join(f"{float(v):.17g}" for v in np.ravel(values))


def _quat(rotation: np.ndarray) -> np.ndarray:
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(rotation, dtype=np.float64).ravel())
    return q


@dataclass(frozen=True)
class _Geom:
    """One MuJoCo geom in world rest coordinates (before the body's COM is subtracted)."""

    kind: str  # box, sphere, ellipsoid, capsule, cylinder, plane, mesh
    size: tuple
    pos: np.ndarray
    rotation: np.ndarray
    mesh_vertices: np.ndarray | None = None
    mesh_faces: np.ndarray | None = None
    fromto: np.ndarray | None = None  # capsule end points
    # solid: collides and weighs density x its volume; contact: collides, weighs nothing;
    # mass: weighs density x `volume` with its own inertia, never collides (see `_torus_geoms`)
    role: str = "solid"
    volume: float | None = None


def torus_capsule_count(major_radius: float, minor_radius: float) -> int:
    """Capsules in a torus's collision ring: the fewest N (at least 8) whose chord error is at most
    `TORUS_CHORD_FRACTION` of the tube radius.

    The capsules' end points are the vertices of a regular N-gon of circumradius
    R' = 2 R / (1 + cos(pi / N)), so the capsules' centre line lies between R' cos(pi / N) and R'
    from the axis, R' - R = R (1 - c) / (1 + c) (c = cos(pi / N)) on either side of the centre circle.
    For a cereal loop (R = 3.5 cm, r = 1.2 cm): N = 13, error 0.52 mm.
    """
    k = TORUS_CHORD_FRACTION * minor_radius / major_radius
    return max(8, math.ceil(math.pi / math.acos((1.0 - k) / (1.0 + k)) - 1e-9))


def _torus_geoms(torus: Torus, rotation: np.ndarray, translation: np.ndarray) -> list[_Geom]:
    """A ring of `torus_capsule_count` capsules of the tube radius for contact (MuJoCo collides a mesh
    as its convex hull, which would fill the hole), plus one non-colliding box carrying the solid
    torus's exact mass and inertia (the overlapping capsules would weigh about 10 % too much).

    The box of half-extents (a, b, a), a^2 = 3/2 (R^2 + 3/4 r^2), b^2 = 3/4 r^2, with the torus's mass
    m has the torus's inertia: m (R^2 + 3/4 r^2) about its axis and m (R^2 / 2 + 5/8 r^2) across it.
    """
    big_r, r = torus.major_radius, torus.minor_radius
    n = torus_capsule_count(big_r, r)
    polygon = 2.0 * big_r / (1.0 + math.cos(math.pi / n))
    angles = 2.0 * math.pi * np.arange(n + 1) / n
    corners = np.stack([polygon * np.cos(angles), np.zeros(n + 1), polygon * np.sin(angles)], axis=1)
    corners = corners @ rotation.T + translation
    geoms = [_Geom("capsule", (r,), 0.5 * (a + b), rotation, fromto=np.concatenate([a, b]), role="contact")
             for a, b in zip(corners[:-1], corners[1:])]
    half = (math.sqrt(1.5 * (big_r**2 + 0.75 * r**2)), math.sqrt(0.75) * r)
    geoms.append(_Geom("box", (half[0], half[1], half[0]), translation, rotation, role="mass", volume=torus.volume))
    return geoms


def _revolved_geoms(pieces: list[np.ndarray], rotation: np.ndarray, translation: np.ndarray) -> list[_Geom]:
    """Convex mesh geoms (vertices only: MuJoCo takes their hull) for a solid of revolution about the
    local y axis whose (r, y) profile is the union of the convex polygons `pieces`: each piece turned
    through each of `REVOLVED_SECTORS` sectors. A concave collider (a bowl, a basin) so keeps its hollow,
    where one convex hull would fill it."""
    edges = np.linspace(0.0, 2.0 * np.pi, REVOLVED_SECTORS + 1)
    geoms = []
    for piece in pieces:
        on_axis = piece[:, 0] <= 1e-12 * max(1.0, float(np.abs(piece).max()))
        for start, stop in zip(edges[:-1], edges[1:]):
            r, y = piece[~on_axis, 0], piece[~on_axis, 1]
            ring = [np.stack([r * math.cos(a), y, r * math.sin(a)], 1) for a in (start, stop)]
            axis = np.stack([np.zeros(int(on_axis.sum())), piece[on_axis, 1], np.zeros(int(on_axis.sum()))], 1)
            local = np.concatenate(ring + [axis])
            geoms.append(_Geom("mesh", (), np.zeros(3), np.eye(3), mesh_vertices=local @ rotation.T + translation))
    return geoms


def _bowl_pieces(bowl: BowlShell) -> list[np.ndarray]:
    """Convex (r, y) pieces of a BowlShell's wall: spherical bands at most `BOWL_BAND_RAD` wide, and the rim."""
    rim_angle = math.atan2(bowl.opening_height, bowl.rim_radius)
    bands = max(1, math.ceil((rim_angle + 0.5 * np.pi) / BOWL_BAND_RAD))
    theta = np.linspace(-0.5 * np.pi, rim_angle, bands + 1)
    inner, outer = bowl.radius - bowl.thickness, bowl.radius
    arc = np.stack([np.cos(theta), np.sin(theta)], 1)
    pieces = [np.concatenate([inner * arc[j : j + 2], outer * arc[j : j + 2][::-1]]) for j in range(bands)]
    half = 0.5 * bowl.thickness
    cap = np.linspace(rim_angle, rim_angle + np.pi, 7)
    pieces.append(np.stack([bowl.rim_radius + half * np.cos(cap), bowl.opening_height + half * np.sin(cap)], 1))
    for piece in pieces:
        piece[:, 0] = np.maximum(piece[:, 0], 0.0)  # cos(-pi/2) is 6e-17, not 0
    return pieces


def _convex_pieces(polygon: np.ndarray) -> list[np.ndarray]:
    """Convex polygons covering the simple counter-clockwise `polygon` (k, 2): ear-clipping triangles, then
    greedily merged across their shared diagonals while the merge stays convex (Hertel-Mehlhorn)."""
    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    index = [i for i in range(len(polygon))
             if abs(cross(polygon[i - 1], polygon[i], polygon[(i + 1) % len(polygon)])) > 1e-15]
    triangles = []
    while len(index) > 3:
        for k in range(len(index)):
            a, b, c = index[k - 1], index[k], index[(k + 1) % len(index)]
            if cross(polygon[a], polygon[b], polygon[c]) <= 0.0:
                continue  # reflex corner
            others = [i for i in index if i not in (a, b, c)]
            if any(cross(polygon[a], polygon[b], polygon[i]) >= 0 and cross(polygon[b], polygon[c], polygon[i]) >= 0
                   and cross(polygon[c], polygon[a], polygon[i]) >= 0 for i in others):
                continue  # another vertex inside: not an ear
            triangles.append([a, b, c])
            index.pop(k)
            break
        else:
            raise ValueError("could not split the profile into convex pieces: is it a simple polygon?")
    triangles.append(index)
    pieces = [list(t) for t in triangles]
    merged = True
    while merged:
        merged = False
        for i in range(len(pieces)):
            for j in range(i + 1, len(pieces)):
                joined = _join(pieces[i], pieces[j])
                if joined is not None and all(cross(polygon[joined[k - 1]], polygon[joined[k]],
                                                    polygon[joined[(k + 1) % len(joined)]]) > -1e-15
                                              for k in range(len(joined))):
                    pieces[i] = joined
                    pieces.pop(j)
                    merged = True
                    break
            if merged:
                break
    return [polygon[p] for p in pieces]


def _join(p: list[int], q: list[int]) -> list[int] | None:
    """The polygon p + q across an edge they share in opposite directions (counter-clockwise both), or None."""
    for k in range(len(p)):
        a, b = p[k], p[(k + 1) % len(p)]
        for m in range(len(q)):
            if q[m] == b and q[(m + 1) % len(q)] == a:
                return p[: k + 1] + [q[(m + 2 + i) % len(q)] for i in range(len(q) - 2)] + p[k + 1 :]
    return None


def _geoms(shape: Shape, rotation: np.ndarray, translation: np.ndarray, mesh_resolution: int) -> list[_Geom]:
    """MuJoCo geoms for `shape` placed by world = rotation @ local + translation."""
    if isinstance(shape, Transformed):
        return _geoms(shape.shape, rotation @ shape.matrix, rotation @ np.asarray(shape.translation) + translation,
                      mesh_resolution)
    if isinstance(shape, Union):
        return [g for child in shape.shapes for g in _geoms(child, rotation, translation, mesh_resolution)]
    if isinstance(shape, Sphere):
        return [_Geom("sphere", (shape.radius,), translation, rotation)]
    if isinstance(shape, Box) and shape.rounding == 0.0:
        return [_Geom("box", shape.half_extents, translation, rotation)]
    if isinstance(shape, Ellipsoid):
        return [_Geom("ellipsoid", shape.radii, translation, rotation)]
    if isinstance(shape, Cylinder) and shape.rounding == 0.0:
        return [_Geom("cylinder", (shape.radius, shape.half_height), translation, rotation @ _Z_TO_Y)]
    if isinstance(shape, Capsule):
        a = rotation @ np.asarray(shape.a) + translation
        b = rotation @ np.asarray(shape.b) + translation
        if np.linalg.norm(b - a) < 1e-9:
            return [_Geom("sphere", (shape.radius,), 0.5 * (a + b), rotation)]
        return [_Geom("capsule", (shape.radius,), 0.5 * (a + b), rotation, fromto=np.concatenate([a, b]))]
    if isinstance(shape, Torus):
        return _torus_geoms(shape, rotation, translation)
    if isinstance(shape, BowlShell):
        return _revolved_geoms(_bowl_pieces(shape), rotation, translation)
    if isinstance(shape, Lathe):
        return _revolved_geoms(_convex_pieces(np.asarray(shape.profile)), rotation, translation)
    if isinstance(shape, HalfSpace):
        normal = rotation @ np.asarray(shape.normal)
        frame = np.eye(3)
        frame[:, 2] = normal  # MuJoCo's plane normal is its local z
        helper = np.eye(3)[int(np.argmin(np.abs(normal)))]
        frame[:, 0] = np.cross(helper, normal) / np.linalg.norm(np.cross(helper, normal))
        frame[:, 1] = np.cross(normal, frame[:, 0])
        return [_Geom("plane", (0.0, 0.0, 1.0), rotation @ (shape.offset * np.asarray(shape.normal)) + translation,
                      frame)]
    vertices, faces = shape.mesh(mesh_resolution)
    world = vertices.astype(np.float64) @ rotation.T + translation
    return [_Geom("mesh", (), np.zeros(3), np.eye(3), mesh_vertices=world, mesh_faces=faces.astype(np.int64))]


def _geom_xml(g: _Geom, name: str, offset: np.ndarray, attributes: str) -> tuple[str, str]:
    """(asset xml, geom xml) of one geom, its world rest position shifted by -offset."""
    if g.kind == "mesh":
        faces = "" if g.mesh_faces is None else f'face="{_fmt(g.mesh_faces)}" '  # no faces: MuJoCo's hull
        asset = f'<mesh name="{name}" vertex="{_fmt(g.mesh_vertices - offset)}" {faces}inertia="convex"/>'
        return asset, f'<geom name="{name}" type="mesh" mesh="{name}" {attributes}/>'
    if g.kind == "capsule":
        ends = g.fromto - np.concatenate([offset, offset])
        return "", f'<geom name="{name}" type="capsule" size="{_fmt(g.size)}" fromto="{_fmt(ends)}" {attributes}/>'
    return "", (f'<geom name="{name}" type="{g.kind}" size="{_fmt(g.size)}" pos="{_fmt(g.pos - offset)}" '
                f'quat="{_fmt(_quat(g.rotation))}" {attributes}/>')


def _mjcf(bodies, densities, frictions, coms, colliders, gravity, timestep_s, tau, mesh_resolution) -> str:
    assets, world = [], []
    for c in colliders:
        friction = f'friction="{_fmt([c.friction, TORSIONAL_FRICTION, ROLLING_FRICTION])}"'
        static = [g for g in _geoms(c.shape, np.eye(3), np.zeros(3), mesh_resolution) if g.role != "mass"]
        for k, g in enumerate(static):
            asset, geom = _geom_xml(g, f"collider_{c.name}_{k}", np.zeros(3), friction)
            assets.append(asset)
            world.append(geom)
    for body, rho, mu, com in zip(bodies, densities, frictions, coms):
        friction = f'friction="{_fmt([mu, TORSIONAL_FRICTION, ROLLING_FRICTION])}"'
        geoms = []
        for k, g in enumerate(_geoms(body.shape, np.eye(3), np.zeros(3), mesh_resolution)):
            if g.kind == "plane":
                raise ValueError(f"RigidBody {body.name!r}: a HalfSpace is unbounded and cannot be a rigid body; "
                                 "use a Box or another bounded shape")
            weight = {"solid": f'density="{rho:.17g}" {friction}', "contact": f'mass="0" {friction}',
                      "mass": f'mass="{rho * (g.volume or 0.0):.17g}" contype="0" conaffinity="0"'}[g.role]
            asset, geom = _geom_xml(g, f"body_{body.name}_{k}", com, weight)
            assets.append(asset)
            geoms.append(geom)
        world.append(f'<body name="body_{body.name}" pos="{_fmt(com)}"><freejoint name="joint_{body.name}"/>'
                     + "".join(geoms) + "</body>")
    return (
        '<mujoco model="physgaia_rigid">'
        '<compiler angle="radian"/>'
        f'<option timestep="{timestep_s:.17g}" gravity="{_fmt(gravity)}" integrator="Euler" cone="elliptic"/>'
        f'<default><geom solref="{tau:.17g} 1"/></default>'
        f'<asset>{"".join(a for a in assets if a)}</asset>'
        f'<worldbody>{"".join(world)}</worldbody>'
        "</mujoco>"
    )


def _surface_sample(vertices: np.ndarray, triangles: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """`n` points on the mesh, area-weighted (seeded: the same mesh and rng give the same points)."""
    a, b, c = (vertices[triangles[:, k]].astype(np.float64) for k in range(3))
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    tri = rng.choice(len(triangles), size=n, p=area / area.sum())
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    u, v = 1.0 - s, s * (1.0 - r2)
    return (u[:, None] * a[tri] + v[:, None] * b[tri] + (1.0 - u - v)[:, None] * c[tri]).astype(np.float32)


@dataclass(frozen=True, eq=False)
class RigidModel:
    """Everything a rigid run never changes (per body, in the order of `make_rigid_model`'s bodies).

    Body-frame arrays are in the rest body frame (origin at the rest COM, world axes at rest).
    """

    names: tuple[str, ...]
    mjcf: str
    timestep_s: float  # the largest step (time-step rule)
    contact_time_constant_s: float  # MuJoCo solref time constant of every geom
    gravity_m_s2: np.ndarray  # (3,)
    mass_kg: np.ndarray  # (R,) float64, from MuJoCo (density x geom volume)
    com_rest_m: np.ndarray  # (R, 3) float64 world rest centre of mass
    initial_velocity_m_s: np.ndarray  # (R, 3)
    initial_angular_velocity_rad_s: np.ndarray  # (R, 3) world frame, about the COM
    friction: np.ndarray  # (R,) the bodies' Coulomb coefficients (materials)
    mesh_vertices_body_m: tuple[np.ndarray, ...]  # per body (V_b, 3) float32 rest mesh, body frame
    mesh_triangles: tuple[np.ndarray, ...]  # per body (T_b, 3) int32, outward winding
    surface_points_body_m: np.ndarray  # (S, 3) float32 fixed surface sample, body frame
    surface_body_index: np.ndarray  # (S,) int32 body of each sample point
    sdf_origin_m: np.ndarray  # (R, 3) float32 body-frame position of grid node (0, 0, 0)
    sdf_dx_m: np.ndarray  # (R,) float32 grid spacing
    sdf_m: tuple[np.ndarray, ...]  # per body (nx, ny, nz) float32 signed distance, body frame
    sdf_normal: tuple[np.ndarray, ...]  # per body (nx, ny, nz, 3) float32 outward normal, body frame
    bound_radius_m: np.ndarray  # (R,) largest |x_b| of the rest mesh
    min_half_size_m: np.ndarray  # (R,) thinnest half-extent of the rest mesh's box (motion rule)

    @property
    def n_bodies(self) -> int:
        return len(self.names)


def make_rigid_model(bodies: Sequence, materials: Mapping, colliders: Sequence, gravity_m_s2, *,
                     timestep_s: float, contact_time_constant_s: float = DEFAULT_CONTACT_TIME_CONSTANT_S,
                     mesh_resolution: int = 16, surface_points_per_body: int = 256, sdf_dx_m: float | None = None,
                     sdf_margin_m: float = 0.02, seed: int = 0) -> RigidModel:
    """A `RigidModel` from `scene.RigidBody`s, their `RigidMaterial`s by name, and static
    `scene.Collider`s (any objects with `name`, `shape`, `friction`).

    `timestep_s` is the largest step (at most half the contact time constant);
    `mesh_resolution` is the rest meshes' `Shape.mesh` resolution (also used for mesh geoms);
    `surface_points_per_body` the size of each body's fixed surface sample (drawn with `seed`);
    `sdf_dx_m` the body-frame sdf grid spacing (default: the body's largest extent / 32) and
    `sdf_margin_m` how far beyond the body the grid reaches (at least the cloth's thickness).
    """
    bodies = tuple(bodies)
    if not bodies:
        raise ValueError("make_rigid_model needs at least one RigidBody")
    tau = float(contact_time_constant_s)
    if not (math.isfinite(tau) and tau > 0):
        raise ValueError(f"contact_time_constant_s must be a finite number > 0 s, got {contact_time_constant_s!r}")
    timestep_s = float(timestep_s)
    if not (math.isfinite(timestep_s) and 0 < timestep_s <= 0.5 * tau):
        raise ValueError(f"timestep_s = {timestep_s!r} must be in (0, contact_time_constant_s / 2 = {0.5 * tau:g}] s: "
                         "MuJoCo contacts need their time constant to span two steps; lower timestep_s or raise "
                         "contact_time_constant_s")
    if int(surface_points_per_body) < 1:
        raise ValueError(f"surface_points_per_body must be >= 1, got {surface_points_per_body}")
    if not (math.isfinite(sdf_margin_m) and sdf_margin_m >= 0):
        raise ValueError(f"sdf_margin_m must be a finite number >= 0 m, got {sdf_margin_m!r}")
    gravity = np.asarray(gravity_m_s2, np.float64)
    if gravity.shape != (3,) or not np.isfinite(gravity).all():
        raise ValueError(f"gravity_m_s2 must be 3 finite numbers, got {gravity_m_s2!r}")
    densities, frictions = [], []
    for body in bodies:
        material = materials.get(body.material)
        if material is None or getattr(material, "solver", None) != "rigid":
            raise ValueError(f"RigidBody {body.name!r} needs a RigidMaterial named {body.material!r} in materials "
                             f"(got {type(material).__name__}); add it to the scene's materials")
        densities.append(float(material.density_kg_m3))
        frictions.append(float(material.friction))
    colliders = tuple(colliders)
    zero = np.zeros((len(bodies), 3))

    def compile_(xml: str):
        try:
            return mujoco.MjModel.from_xml_string(xml)
        except ValueError as error:
            raise ValueError(f"MuJoCo could not compile the rigid bodies' model: {error}. Check the bodies' "
                             "shapes (a degenerate or flat mesh has no volume)") from None

    # pass 1: bodies at the world origin, geoms at their world rest places: MuJoCo finds each COM
    first = compile_(_mjcf(bodies, densities, frictions, zero, colliders, gravity, timestep_s, tau, mesh_resolution))
    ids = [mujoco.mj_name2id(first, mujoco.mjtObj.mjOBJ_BODY, f"body_{b.name}") for b in bodies]
    coms = first.body_ipos[ids].copy()
    # pass 2: each body's frame origin at its rest COM
    xml = _mjcf(bodies, densities, frictions, coms, colliders, gravity, timestep_s, tau, mesh_resolution)
    mj = compile_(xml)
    mass = mj.body_mass[ids].copy()

    rng = np.random.default_rng(seed)
    verts, tris, samples, owner, sdf_o, sdf_dx, sdfs, normals, radius, half = ([] for _ in range(10))
    for i, (body, com) in enumerate(zip(bodies, coms)):
        v, t = body.shape.mesh(mesh_resolution)
        vb = (v.astype(np.float64) - com).astype(np.float32)
        verts.append(vb)
        tris.append(t.astype(np.int32))
        samples.append(_surface_sample(vb, t, int(surface_points_per_body), rng))
        owner.append(np.full(int(surface_points_per_body), i, np.int32))
        lo, hi = vb.min(0).astype(np.float64), vb.max(0).astype(np.float64)
        dx = float(np.max(hi - lo)) / 32.0 if sdf_dx_m is None else float(sdf_dx_m)
        if not (math.isfinite(dx) and dx > 0):
            raise ValueError(f"sdf_dx_m must be a finite number > 0 m, got {sdf_dx_m!r}")
        margin = float(sdf_margin_m) + 2.0 * dx
        origin = lo - margin
        shape_n = tuple(int(n) for n in np.ceil((hi - lo + 2 * margin) / dx).astype(int) + 1)
        if int(np.prod(shape_n)) > MAX_SDF_NODES:
            raise ValueError(f"RigidBody {body.name!r}: its sdf grid {shape_n} at sdf_dx_m={dx:g} is too large; "
                             "raise sdf_dx_m")
        sdf, nrm = shape_fields(Transformed(body.shape, translation=tuple(-com)), origin, dx, shape_n)
        sdf_o.append(origin)
        sdf_dx.append(dx)
        sdfs.append(sdf)
        normals.append(nrm)
        radius.append(float(np.linalg.norm(vb, axis=1).max()))
        half.append(float(0.5 * np.min(hi - lo)))
    return RigidModel(
        names=tuple(b.name for b in bodies), mjcf=xml, timestep_s=timestep_s, contact_time_constant_s=tau,
        gravity_m_s2=gravity, mass_kg=mass, com_rest_m=coms,
        initial_velocity_m_s=np.array([b.initial_velocity_m_s for b in bodies], np.float64),
        initial_angular_velocity_rad_s=np.array([b.initial_angular_velocity_rad_s for b in bodies], np.float64),
        friction=np.array(frictions), mesh_vertices_body_m=tuple(verts), mesh_triangles=tuple(tris),
        surface_points_body_m=np.concatenate(samples), surface_body_index=np.concatenate(owner),
        sdf_origin_m=np.array(sdf_o, np.float32), sdf_dx_m=np.array(sdf_dx, np.float32), sdf_m=tuple(sdfs),
        sdf_normal=tuple(normals), bound_radius_m=np.array(radius), min_half_size_m=np.array(half),
    )


@dataclass(frozen=True)
class RigidFrameStats:
    """Telemetry of the rigid bodies after a step."""

    kinetic_energy_j: float
    momentum_kg_m_s: tuple[float, float, float]
    angular_momentum_kg_m2_s: tuple[float, float, float]  # about the world origin
    max_speed_m_s: float  # fastest COM
    contacts: int  # MuJoCo contacts (bodies against colliders and each other)


class RigidSolver:
    """MuJoCo state of a `RigidModel` and its stepping (see the module docstring).

    `step(dt, wrench_world)` advances one substep; `poses`, `velocities` and `surface_points` read
    the state; `get_state` / `set_state` copy it (a continued run is bitwise identical).
    """

    def __init__(self, model: RigidModel, *, cfl: float = 0.5, max_speed_m_s: float = 100.0,
                 max_substeps_per_frame: int = 2000):
        if not 0.0 < cfl <= 1.0:
            raise ValueError(f"cfl must be in (0, 1], got {cfl}")
        self.model = model
        self.cfl = float(cfl)
        self.max_speed_m_s = float(max_speed_m_s)
        self.max_substeps_per_frame = int(max_substeps_per_frame)
        self._mj = mujoco.MjModel.from_xml_string(model.mjcf)
        self._data = mujoco.MjData(self._mj)
        self._body = np.array([mujoco.mj_name2id(self._mj, mujoco.mjtObj.mjOBJ_BODY, f"body_{n}")
                               for n in model.names])
        joints = [mujoco.mj_name2id(self._mj, mujoco.mjtObj.mjOBJ_JOINT, f"joint_{n}") for n in model.names]
        self._qpos = np.array([self._mj.jnt_qposadr[j] for j in joints])
        self._dof = np.array([self._mj.jnt_dofadr[j] for j in joints])
        self._qpos_idx = self._qpos[:, None] + np.arange(7)
        self._dof_idx = self._dof[:, None] + np.arange(6)
        # body-frame inertia about the COM: principal moments rotated by the inertial frame
        frames = quaternion_matrices(self._mj.body_iquat[self._body])
        self._inertia_body = np.einsum("rij,rj,rkj->rik", frames, self._mj.body_inertia[self._body], frames)
        self._state_kind = mujoco.mjtState.mjSTATE_INTEGRATION
        self.surface_body_index = model.surface_body_index
        self.reset()

    @property
    def n_bodies(self) -> int:
        return self.model.n_bodies

    @property
    def inertia_body_kg_m2(self) -> np.ndarray:
        """(R, 3, 3) inertia tensors about each COM in the body frame (the pose's rotation turns them)."""
        return self._inertia_body

    def reset(self, velocities=None) -> None:
        """Rest poses, t = 0; velocities (R, 6) world linear (COM) + angular, default the bodies' own."""
        m = self.model
        if velocities is None:
            vel = np.concatenate([m.initial_velocity_m_s, m.initial_angular_velocity_rad_s], axis=1)
        else:
            vel = np.asarray(velocities, np.float64)
            if vel.shape != (m.n_bodies, 6) or not np.isfinite(vel).all():
                raise ValueError(f"RigidSolver.reset: velocities must be finite with shape ({m.n_bodies}, 6), "
                                 f"got {vel.shape}")
        mujoco.mj_resetData(self._mj, self._data)
        self._data.qpos[self._qpos_idx] = np.concatenate([m.com_rest_m, np.tile([1.0, 0.0, 0.0, 0.0],
                                                                                 (m.n_bodies, 1))], axis=1)
        self._data.qvel[self._dof_idx] = vel  # at rest the body frame is the world frame
        mujoco.mj_forward(self._mj, self._data)

    def _rotations(self) -> np.ndarray:
        return quaternion_matrices(self._data.qpos[self._qpos_idx][:, 3:])

    def poses(self) -> np.ndarray:
        """(R, 7) float64: COM position xyz and orientation quaternion w x y z."""
        pose = self._data.qpos[self._qpos_idx].copy()
        pose[:, 3:] /= np.linalg.norm(pose[:, 3:], axis=1, keepdims=True)
        return pose

    def velocities(self) -> np.ndarray:
        """(R, 6) float64 world-frame COM velocity and angular velocity."""
        qvel = self._data.qvel[self._dof_idx]
        omega = np.einsum("rij,rj->ri", self._rotations(), qvel[:, 3:])
        return np.concatenate([qvel[:, :3], omega], axis=1)

    def surface_points(self) -> np.ndarray:
        """(S, 3) float32 world positions of the fixed surface sample (rows of `surface_body_index`)."""
        return self.transform_body_points(self.model.surface_points_body_m, self.surface_body_index)

    def transform_body_points(self, points_body, body_index) -> np.ndarray:
        """World positions (N, 3) float32 of rest-body-frame points of the bodies `body_index` (N,)."""
        pose = self.poses()
        rot = quaternion_matrices(pose[:, 3:])[body_index]
        return (np.einsum("nij,nj->ni", rot, np.asarray(points_body, np.float64)) + pose[body_index, :3]) \
            .astype(np.float32)

    def mesh_vertices(self, index: int) -> np.ndarray:
        """(V, 3) float32 world vertices of body `index`'s rest mesh at its current pose."""
        vb = self.model.mesh_vertices_body_m[index]
        return self.transform_body_points(vb, np.full(len(vb), index))

    @property
    def time_s(self) -> float:
        return float(self._data.time)

    def step(self, dt: float, wrench_world=None) -> None:
        """One MuJoCo step of `dt` s with `wrench_world` (R, 6): force (N) and torque (N m, about the
        COM) on each body, world frame, held over the step; gravity and contacts as in the model."""
        dt = float(dt)
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"RigidSolver.step: dt must be a finite number > 0 s, got {dt!r}")
        if wrench_world is None:
            self._data.xfrc_applied[self._body] = 0.0
        else:
            wrench = np.asarray(wrench_world, np.float64)
            if wrench.shape != (self.n_bodies, 6) or not np.isfinite(wrench).all():
                raise ValueError(f"RigidSolver.step: wrench_world must be finite with shape ({self.n_bodies}, 6) "
                                 f"(force N, torque N m), got {wrench.shape}")
            self._data.xfrc_applied[self._body] = wrench
        self._mj.opt.timestep = dt
        bad_before = int(self._data.warning[mujoco.mjtWarning.mjWARN_BADQACC].number)
        mujoco.mj_step(self._mj, self._data)
        self._check(dt, bad_before)

    def _check(self, dt: float, bad_before: int) -> None:
        warning = self._data.warning[mujoco.mjtWarning.mjWARN_BADQACC]
        fix = ("lower the substep (more substeps per frame), the speeds or the applied forces, or raise "
               "contact_time_constant_s")
        if int(warning.number) > bad_before:
            dof = int(warning.lastinfo)
            body = int(self._mj.dof_bodyid[dof]) if 0 <= dof < self._mj.nv else -1
            name = self.model.names[list(self._body).index(body)] if body in self._body else "?"
            raise DivergenceError(f"MuJoCo reported a non-finite or huge acceleration of rigid body {name!r} "
                                  f"(dof {dof}, dt = {dt:.3g} s) and reset its state: {fix}")
        qpos, qvel = self._data.qpos[self._qpos_idx], self._data.qvel[self._dof_idx]
        bad = ~(np.isfinite(qpos).all(1) & np.isfinite(qvel).all(1))
        if bad.any():
            raise DivergenceError(f"rigid body {self.model.names[int(np.argmax(bad))]!r} became non-finite "
                                  f"(t = {self.time_s:.4g} s, dt = {dt:.3g} s): {fix}")
        speed = np.linalg.norm(qvel[:, :3], axis=1)
        if speed.max() > self.max_speed_m_s:
            raise DivergenceError(f"rigid body {self.model.names[int(np.argmax(speed))]!r} moves at "
                                  f"{speed.max():.3g} m/s > max_speed_m_s={self.max_speed_m_s} "
                                  f"(t = {self.time_s:.4g} s): it diverged; {fix}")

    def substeps_for_frame(self, frame_dt: float) -> tuple[int, str]:
        """(substeps, limiting term) of the time-step rule (module docstring) for the next frame."""
        if not (math.isfinite(frame_dt) and frame_dt > 0):
            raise ValueError(f"frame_dt must be a finite number > 0 seconds, got {frame_dt!r}")
        m = self.model
        vel = self.velocities()
        surface = np.linalg.norm(vel[:, :3], axis=1) + np.linalg.norm(vel[:, 3:], axis=1) * m.bound_radius_m
        motion_dt = np.inf if surface.max() <= 0 else float((self.cfl * m.min_half_size_m / np.maximum(
            surface, 1e-30)).min())
        candidates = {"timestep": m.timestep_s, "contact": 0.5 * m.contact_time_constant_s, "motion": motion_dt}
        counts = {k: max(1, math.ceil(frame_dt / v - 1e-9)) for k, v in candidates.items()}
        term = max(counts, key=counts.get)
        n = counts[term]
        if n > self.max_substeps_per_frame:
            raise SubstepLimitError(
                f"the rigid time-step rule needs {n} substeps per frame ({term}: fastest surface point "
                f"{surface.max():.3g} m/s), more than max_substeps_per_frame={self.max_substeps_per_frame}: lower "
                "the bodies' speeds or raise max_substeps_per_frame", term)
        return n, term

    def stable_substeps(self, frame_dt: float) -> int:
        """Substeps the time-step rule needs for the next frame (`substeps_for_frame`'s count)."""
        return self.substeps_for_frame(frame_dt)[0]

    def stats(self) -> RigidFrameStats:
        m = self.model
        pose, vel = self.poses(), self.velocities()
        rot = quaternion_matrices(pose[:, 3:])
        inertia = np.einsum("rij,rjk,rlk->ril", rot, self._inertia_body, rot)
        spin = np.einsum("rij,rj->ri", inertia, vel[:, 3:])
        linear = m.mass_kg[:, None] * vel[:, :3]
        energy = 0.5 * float((linear * vel[:, :3]).sum() + (spin * vel[:, 3:]).sum())
        angular = (np.cross(pose[:, :3], linear) + spin).sum(0)
        return RigidFrameStats(
            kinetic_energy_j=energy, momentum_kg_m_s=tuple(float(c) for c in linear.sum(0)),
            angular_momentum_kg_m2_s=tuple(float(c) for c in angular),
            max_speed_m_s=float(np.linalg.norm(vel[:, :3], axis=1).max()), contacts=int(self._data.ncon))

    def get_state(self) -> dict[str, np.ndarray]:
        """A copy of MuJoCo's full integration state (qpos, qvel, act, warm start, applied forces, time)."""
        size = mujoco.mj_stateSize(self._mj, self._state_kind)
        state = np.empty(size)
        mujoco.mj_getState(self._mj, self._data, state, self._state_kind)
        return {"mujoco": state}

    def set_state(self, state: dict[str, np.ndarray]) -> None:
        """Restore a `get_state` copy; continuing from it reproduces the original run bitwise."""
        values = np.asarray(state["mujoco"], np.float64)
        size = mujoco.mj_stateSize(self._mj, self._state_kind)
        if values.shape != (size,):
            raise ValueError(f"RigidSolver.set_state: the state has {values.shape} values, this model needs ({size},): "
                             "it was saved from a different set of rigid bodies")
        mujoco.mj_setState(self._mj, self._data, values, self._state_kind)
        mujoco.mj_forward(self._mj, self._data)
