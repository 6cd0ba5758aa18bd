"""Headless Taichi renderer: shaded sphere splats, meshes, ground/wall planes, shadows.

What and why
------------
PhysGaia scenes are particle simulations (MPM) with a few static colliders.
``Renderer`` turns one simulation state into what a camera sees, fast enough
to render every view of every frame during an episode, on the Taichi CPU
backend with no display, OpenGL or GUI (plain kernels, so CUDA works too).
The caller initialises Taichi (``ti.init``); this module never does.

Camera convention
-----------------
``render`` takes a :class:`~physgaia_env.render.camera.Camera`: world-to-
camera extrinsics in OpenCV axes (x right, y down, z forward), K in pixels,
pixel (row i, column j) sampled at its centre (j + 0.5, i + 0.5).  The world
is y up, metres, ground y = 0.

What is drawn
-------------
* Particles: each is a sphere impostor: per pixel, the exact ray/sphere
  intersection gives the depth and the normal.  Lambert + Blinn-Phong
  specular from every point light (inverse-square falloff clamped at
  ``MIN_LIGHT_DISTANCE_M``), plus a hemispheric ambient term.
* Opaque meshes (``Mesh.opacity == 1``): rasterised triangles with
  perspective-correct depth and smooth normals, shaded like particles.
  Triangles with a corner closer than ``NEAR_M`` to the camera are skipped.
* Ground (y = 0) and an optional wall: analytic planes, intersected per
  pixel, with a checkerboard whose contrast fades once a checker square gets
  smaller than two pixels (no moire).  Planes receive shadows, cast none.
* Shadows from the first light: a shadow map (``shadow_map_size`` square)
  rendered from the light with the same sphere splatting and triangle
  rasteriser, fitted to the bounding sphere of the particles and opaque
  meshes; 3x3 percentage-closer filtering.  Particles and opaque meshes cast
  shadows on everything opaque, themselves included.
* Liquid (optional, ``render_views(..., liquid=)``): a screen-space water
  surface (:mod:`.liquid`) drawn over the resolved opaque image, with its
  depth and body id, before translucent meshes.
* Smoke (optional, ``render_views(..., volume=)``): density grids ray-marched
  with absorption and single scattering (:mod:`.smoke`) over the opaque image
  (after the liquid); ``depth`` and ``body_id`` report the smoke where its
  optical depth exceeds 1.
* Translucent meshes (``Mesh.opacity < 1``, e.g. a glass fish bowl): every
  fragment in front of the opaque surface is blended over the opaque image
  with weighted order-independent blending; alpha grows towards grazing
  angles (Fresnel, like glass) and sharp specular glints are added.  They
  change ``rgb`` only: ``depth`` and ``body_id`` report the opaque surfaces
  behind them.  They cast no shadow.
* Colours are display values in [0, 1]; shaded values above ``TONE_KNEE``
  roll off smoothly towards white instead of clipping.

Outputs of ``render``
---------------------
``rgb`` (H, W, 3) uint8; ``depth`` (H, W) float32, camera z in metres (not
the distance along the ray) of the nearest opaque surface, ``np.inf`` for
background; ``body_id`` (H, W) int32, the body id of that surface (the
particle's, the opaque mesh's, or the ground's / wall's), -1 for background.

Determinism
-----------
The z-buffer holds a 64-bit key (float bits of the depth << 32 | primitive
index) updated with ``atomic_min``: the nearest fragment wins and exact ties
go to the lowest index, independent of thread order.  Translucent layers are
accumulated with integer (fixed-point) atomic adds, which are associative.
Same inputs give the same image bit for bit.

Cost per view
-------------
Measured on 2 CPU cores (shared machine, quiet at the time), Taichi 1.7.4
CPU backend, median over the 6 rig views, after the first call.  Scene: two
particle blobs (100,391 particles) in a 2,000-triangle fish bowl, on the
ground, three lights, default shadow map (360^2 at 640x720, 128^2 at
160x180):

==========  ===============================  =========  ========
view        particles on screen              bowl       time
==========  ===============================  =========  ========
640x720     radius 2.4 mm, about 1.3 px      glass      55 ms
640x720     radius 2.4 mm, about 1.3 px      opaque     35 ms
640x720     radius 6.1 mm, about 3.3 px      glass      80 ms
160x180     radius 2.4 mm                    glass      14 ms
160x180     radius 2.4 mm                    opaque     11 ms
==========  ===============================  =========  ========

The cost grows with the number of covered pixels (particles x their pixel
area, in the view and in the shadow map) and with translucent coverage.
``render_views`` renders one state through several cameras and draws the
shadow map once for all of them (it depends on the scene, not the camera),
so each further view costs less than the figures above.
The first ``render`` of a new Renderer compiles its kernels (with Taichi's
offline cache warm, it still parses and loads them: under 1 s), once per
Renderer.
"""


import math
from typing import NamedTuple, Sequence

import numpy as np
import taichi as ti

from .camera import Camera, look_at
from .primitives import MIN_LIGHT_DISTANCE_M, GroundPlane, Mesh, PointLight, WallPlane

NEAR_M = 1e-3
MAX_LIGHTS = 3
SHADOW_FIT_MAX_HALF_ANGLE_RAD = math.radians(75.0)
SHADOW_NORMAL_OFFSET_TEXELS = 1.5
SHADOW_DEPTH_BIAS_TEXELS = 2.0
FIXED_POINT_SCALE = 65536.0
MAX_GLASS_ALPHA = 0.95
TONE_KNEE = 0.8
GLASS_SPECULAR = 2.0
GLASS_SHININESS_DOUBLINGS = 10  # Blinn-Phong exponent 2**10 = 1024: small, sharp glints
SHININESS_DOUBLINGS = 5  # exponent 2**5 = 32 for every opaque surface
PARTICLE_SPECULAR = 0.25
MESH_SPECULAR = 0.3
PLANE_SPECULAR = 0.04
HIT_NONE, HIT_PARTICLE, HIT_TRIANGLE, HIT_GROUND, HIT_WALL = 0, 1, 2, 3, 4

@ti.func
def _depth_key(depth, index):
    """64-bit z-buffer key: positive float bits order like the floats, index breaks ties."""
    return (ti.cast(ti.bit_cast(ti.cast(depth, ti.f32), ti.i32), ti.i64) << 32) | ti.cast(index, ti.i64)


@ti.func
def _depth_test(zbuffer: ti.template(), y, x, key):
    """Keep the smaller key; the plain read skips most atomics once near fragments are in."""
    if key < zbuffer[y, x]:
        ti.atomic_min(zbuffer[y, x], key)


@ti.func
def _power_of_two_exponent(value, doublings: ti.template()):
    """value ** (2 ** doublings) by repeated squaring (cheaper than pow)."""
    result = value
    for _ in ti.static(range(doublings)):
        result = result * result
    return result


@ti.func
def _key_depth(key):
    return ti.bit_cast(ti.cast(key >> 32, ti.i32), ti.f32)


@ti.func
def _key_index(key):
    return ti.cast(key - ((key >> 32) << 32), ti.i32)


@ti.func
def _empty_key():
    return ti.cast(0x7F800000, ti.i64) << 32  # depth = +inf


@ti.func
def _edge(a, b, p):
    return (b.x - a.x) * (p.y - a.y) - (b.y - a.y) * (p.x - a.x)


@ti.func
def _screen_barycentrics(s0, s1, s2, p):
    """Screen-space barycentrics of pixel point p in triangle (s0, s1, s2), either winding."""
    area = _edge(s0, s1, s2)
    weights = ti.Vector([0.0, 0.0, 0.0])
    if ti.abs(area) > 1e-12:
        weights = ti.Vector([_edge(s1, s2, p), _edge(s2, s0, p), _edge(s0, s1, p)]) / area
    return weights


@ti.func
def _perspective_weights(weights, s0, s1, s2):
    """Perspective-correct weights and camera depth from screen barycentrics."""
    q = ti.Vector([weights[0] / s0.z, weights[1] / s1.z, weights[2] / s2.z])
    depth = 1.0 / q.sum()
    return q * depth, depth


@ti.func
def _ray_sphere_depth(ray, centre, radius):
    """Camera depth of the first hit of ray s * (x, y, 1) with a sphere, +inf if it misses."""
    ray_length_sq = ray.dot(ray)
    along = ray.dot(centre) / ray_length_sq
    offset = centre - along * ray
    half_chord_sq = radius * radius - offset.dot(offset)
    depth = ti.math.inf
    if half_chord_sq >= 0.0:
        depth = along - ti.sqrt(half_chord_sq / ray_length_sq)
    return depth


@ti.func
def _tangent_extent(lateral, depth, radius):
    """Range of lateral/depth over a sphere (exact silhouette tangents), for depth > radius."""
    denominator = depth * depth - radius * radius
    spread = radius * ti.sqrt(lateral * lateral + denominator)
    return (lateral * depth - spread) / denominator, (lateral * depth + spread) / denominator


@ti.func
def _pixel_span(low, high, size):
    """Indices of pixels whose centres lie in [low, high], clamped to [0, size - 1]."""
    first = ti.cast(ti.ceil(ti.math.clamp(low, -1.0, size + 1.0) - 0.5), ti.i32)
    last = ti.cast(ti.floor(ti.math.clamp(high, -1.0, size + 1.0) - 0.5), ti.i32)
    return ti.max(first, 0), ti.min(last, size - 1)


@ti.func
def _checker_albedo(color, a, b, size, contrast, footprint):
    """Base colour brightened/darkened by a checkerboard that fades below 2 px per square."""
    parity = (ti.cast(ti.floor(a / size), ti.i32) + ti.cast(ti.floor(b / size), ti.i32)) & 1
    fade = ti.math.clamp(1.0 - 2.0 * footprint / size, 0.0, 1.0)
    return color * (1.0 + contrast * fade * (1.0 - 2.0 * parity))


@ti.func
def _pixel_ray(focal_principal, px, py):
    """Camera-space ray (x, y, 1) through the centre of pixel (px, py), given (fx, fy, cx, cy)."""
    fp = focal_principal
    return ti.Vector([(px + 0.5 - fp[2]) / fp[0], (py + 0.5 - fp[3]) / fp[1], 1.0])


@ti.func
def _soft_knee(color):
    """Identity below TONE_KNEE, then an exponential shoulder towards 1 (no hard clipping)."""
    excess = ti.max(color - TONE_KNEE, 0.0)
    shoulder = TONE_KNEE + (1.0 - TONE_KNEE) * (1.0 - ti.exp(-excess / (1.0 - TONE_KNEE)))
    return ti.select(color > TONE_KNEE, shoulder, color)


@ti.data_oriented
class _PinholeView:
    """A pinhole view held in Taichi fields (camera or shadow-casting light)."""

    def __init__(self, width: int, height: int):
        self.width = width
        self.height = height
        self.rotation = ti.Matrix.field(3, 3, ti.f32, shape=())
        self.translation = ti.Vector.field(3, ti.f32, shape=())
        self.origin = ti.Vector.field(3, ti.f32, shape=())
        self.focal_principal = ti.Vector.field(4, ti.f32, shape=())

    def set_pose(self, world_to_camera: np.ndarray, intrinsics: np.ndarray) -> None:
        rotation = world_to_camera[:3, :3]
        translation = world_to_camera[:3, 3]
        k = intrinsics
        self.host_pose = (np.asarray(rotation, np.float32), np.asarray(translation, np.float32))  # as the fields store it
        self._store_pose(
            ti.Matrix(rotation.tolist()),
            ti.Vector(translation.tolist()),
            ti.Vector((-rotation.T @ translation).tolist()),
            ti.Vector([k[0, 0], k[1, 1], k[0, 2], k[1, 2]]),
        )

    @ti.kernel
    def _store_pose(
        self,
        rotation: ti.types.matrix(3, 3, ti.f32),
        translation: ti.types.vector(3, ti.f32),
        origin: ti.types.vector(3, ti.f32),
        focal_principal: ti.types.vector(4, ti.f32),
    ):
        self.rotation[None] = rotation
        self.translation[None] = translation
        self.origin[None] = origin
        self.focal_principal[None] = focal_principal

    @ti.func
    def to_camera(self, point):
        return self.rotation[None] @ point + self.translation[None]

    @ti.func
    def to_screen(self, camera_point):
        """(u, v, depth) of a camera-space point."""
        fp = self.focal_principal[None]
        return ti.Vector(
            [fp[0] * camera_point.x / camera_point.z + fp[2], fp[1] * camera_point.y / camera_point.z + fp[3], camera_point.z]
        )

    @ti.func
    def pixel_ray(self, px, py):
        """Camera-space ray (x, y, 1) through the centre of pixel (column px, row py)."""
        return _pixel_ray(self.focal_principal[None], px, py)

    @ti.func
    def to_world_direction(self, camera_direction):
        return self.rotation[None].transpose() @ camera_direction

    @ti.func
    def texel_size(self, depth):
        """World size of one pixel at a given camera depth."""
        return depth / self.focal_principal[None][0]


@ti.data_oriented
class Renderer:
    """Headless renderer for one image size (see the module docstring).

    ``width`` x ``height`` pixels; fields for ``max_particles`` particles
    and ``max_mesh_triangles`` triangles (all meshes of a call together)
    are allocated here.  ``lights``: 1 to 3 :class:`PointLight`, fixed for
    the Renderer; the first one casts shadows.  ``background``: RGB in
    [0, 1] for pixels that hit nothing.  ``ground`` / ``wall``: optional
    analytic planes with their own body ids.  ``ambient``: strength of the
    ambient term.  ``shadow_map_size``: side of the square shadow map
    (default: half the larger image side, clamped to [128, 1024]).

    Kernels compile once per Renderer on the first ``render``: build one per
    image size and reuse it for every view and frame.
    """

    def __init__(
        self,
        width: int,
        height: int,
        max_particles: int,
        lights: Sequence[PointLight],
        background: Sequence[float] = (0.82, 0.86, 0.90),
        ground: GroundPlane | None = None,
        wall: WallPlane | None = None,
        max_mesh_triangles: int = 4096,
        ambient: float = 0.3,
        shadow_map_size: int | None = None,
    ):
        self.width = _positive_int(width, "width")
        self.height = _positive_int(height, "height")
        self.max_particles = _positive_int(max_particles, "max_particles")
        self.max_mesh_triangles = _positive_int(max_mesh_triangles, "max_mesh_triangles")
        if self.max_particles + self.max_mesh_triangles >= 2**31:
            raise ValueError("max_particles + max_mesh_triangles must be < 2**31")
        if shadow_map_size is None:
            shadow_map_size = _default_shadow_map_size(self.width, self.height)
        self.shadow_map_size = _positive_int(shadow_map_size, "shadow_map_size")
        self.lights = _validated_lights(lights)
        self.background = tuple(float(c) for c in _unit_triple(background, "background"))
        if not (isinstance(ambient, (int, float)) and 0.0 <= ambient <= 1.0):
            raise ValueError(f"ambient must be a float in [0, 1], got {ambient!r}")
        self.ambient = float(ambient)
        if ground is not None and not isinstance(ground, GroundPlane):
            raise ValueError(f"ground must be a GroundPlane or None, got {type(ground).__name__}")
        if wall is not None and not isinstance(wall, WallPlane):
            raise ValueError(f"wall must be a WallPlane or None, got {type(wall).__name__}")
        self.ground = ground
        self.wall = wall
        self._has_ground = ground is not None
        self._has_wall = wall is not None
        self._ground_constants = _plane_constants(ground) if ground is not None else None
        self._horizon_fade = ground.horizon_fade if ground is not None else 0.0
        self._wall_constants = _plane_constants(wall) if wall is not None else None
        self._uploaded_meshes: tuple = ()
        self._opaque_triangles = 0
        self._translucent_triangles = 0
        self._allocate_fields()

    # ------------------------------------------------------------------ setup

    def _allocate_fields(self) -> None:
        h, w, p, t, s = self.height, self.width, self.max_particles, self.max_mesh_triangles, self.shadow_map_size
        self.camera_view = _PinholeView(w, h)
        self.light_view = _PinholeView(s, s)
        self.particle_position = ti.Vector.field(3, ti.f32, shape=p)
        self.particle_radius = ti.field(ti.f32, shape=p)
        self.particle_color = ti.Vector.field(3, ti.f32, shape=p)
        self.particle_body = ti.field(ti.i32, shape=p)
        self.triangle_corner = ti.Vector.field(3, ti.f32, shape=(t, 3))
        self.triangle_normal = ti.Vector.field(3, ti.f32, shape=(t, 3))
        self.triangle_color = ti.Vector.field(3, ti.f32, shape=t)
        self.triangle_body = ti.field(ti.i32, shape=t)
        self.triangle_opacity = ti.field(ti.f32, shape=t)
        self.light_position = ti.Vector.field(3, ti.f32, shape=len(self.lights))
        self.light_power = ti.Vector.field(3, ti.f32, shape=len(self.lights))
        self._upload_lights(
            np.array([l.position for l in self.lights], dtype=np.float32),
            np.array([l.color * l.intensity for l in self.lights], dtype=np.float32),
        )
        self.camera_zbuffer = ti.field(ti.i64, shape=(h, w))
        self.shadow_zbuffer = ti.field(ti.i64, shape=(s, s))
        self.opaque_rgb = ti.Vector.field(3, ti.f32, shape=(h, w))
        self.opaque_depth = ti.field(ti.f32, shape=(h, w))
        self.opaque_body = ti.field(ti.i32, shape=(h, w))
        self.glass_color = ti.Vector.field(3, ti.i32, shape=(h, w))
        self.glass_alpha = ti.field(ti.i32, shape=(h, w))
        self.glass_optical_depth = ti.field(ti.i32, shape=(h, w))

    # ---------------------------------------------------------------- public

    def render(
        self,
        camera: Camera,
        positions: np.ndarray,
        radii,
        colors: np.ndarray,
        body_ids,
        meshes: Sequence[Mesh] = (),
    ) -> dict:
        """Render one view.

        ``positions`` (N, 3) float world metres, N <= max_particles;
        ``radii`` (N,) or a scalar, >= 0 metres; ``colors`` (N, 3) or (3,) in
        [0, 1]; ``body_ids`` (N,) or a scalar int >= 0; ``meshes`` a sequence
        of :class:`Mesh` (re-uploaded only when the tuple of Mesh objects
        changes).  Returns ``{"rgb", "depth", "body_id"}`` (module docstring).
        Particles with non-finite positions or behind the camera are skipped.
        """
        return self.render_views((camera,), positions, radii, colors, body_ids, meshes)[0]

    def render_views(
        self,
        cameras: Sequence[Camera],
        positions: np.ndarray,
        radii,
        colors: np.ndarray,
        body_ids,
        meshes: Sequence[Mesh] = (),
        liquid=None,
        volume=None,
    ) -> list[dict]:
        """Render one scene state through several cameras: one ``render`` result per camera.

        The arguments after ``cameras`` are those of ``render``. The particles
        are uploaded and the shadow map (which depends on the scene, not the
        camera) is drawn once for all views; each image equals what ``render``
        returns for its camera, bit for bit. ``liquid``: a
        :class:`~physgaia_env.render.liquid.LiquidSurface` built on this
        Renderer with this state's liquid uploaded, drawn over the opaque image
        of every view before translucent meshes (None: no liquid). ``volume``: a
        :class:`~physgaia_env.render.smoke.SmokeVolumes` built on this Renderer with
        this state's smoke uploaded: its light grids are computed once (after the
        shadow map), and it is marched over every view after the opaque and liquid
        passes, before translucent meshes; each result then also holds
        ``surface_depth`` (the depth without the smoke). None: no smoke.
        """
        for camera in cameras:
            self._check_camera(camera)
        particles = self._validated_particles(positions, radii, colors, body_ids)
        self._upload_meshes_if_changed(meshes)
        count = len(particles[0])
        if count:
            self._upload_particles(*particles)
        self._clear_buffers(1)
        casts_shadow = self._fit_shadow_view(particles[0], particles[1])
        if casts_shadow:
            self._draw_opaque(self.light_view, self.shadow_zbuffer, count)
        if volume is not None:
            volume.prepare(casts_shadow)
        images = []
        for index, camera in enumerate(cameras):
            if index:
                self._clear_buffers(0)
            self.camera_view.set_pose(camera.world_to_camera, camera.intrinsics)
            self._draw_opaque(self.camera_view, self.camera_zbuffer, count)
            self._resolve_opaque(int(casts_shadow))
            if liquid is not None:
                liquid.draw(self.camera_view)
            if volume is not None:
                volume.draw(self.camera_view)
            if self._translucent_triangles:
                self._blend_translucent(self.camera_view, self._opaque_triangles, self._translucent_triangles)
            image = {
                "rgb": np.empty((self.height, self.width, 3), np.uint8),
                "depth": np.empty((self.height, self.width), np.float32),
                "body_id": np.empty((self.height, self.width), np.int32),
            }
            self._composite(image["rgb"], image["depth"], image["body_id"])
            if volume is not None:
                image["surface_depth"] = volume.surface_depth.to_numpy() if volume.count else image["depth"].copy()
            images.append(image)
        return images

    # ------------------------------------------------------------ validation

    def _check_camera(self, camera: Camera) -> None:
        if not isinstance(camera, Camera):
            raise ValueError(f"camera must be a Camera, got {type(camera).__name__}")
        if (camera.width, camera.height) != (self.width, self.height):
            raise ValueError(
                f"camera is {camera.width}x{camera.height} but this Renderer renders {self.width}x{self.height}"
            )

    def _validated_particles(self, positions, radii, colors, body_ids):
        positions = np.ascontiguousarray(positions, dtype=np.float32)
        if positions.ndim != 2 or positions.shape[1] != 3:
            raise ValueError(f"positions must have shape (N, 3), got {positions.shape}")
        count = len(positions)
        if count > self.max_particles:
            raise ValueError(f"positions has {count} particles, more than max_particles={self.max_particles}")
        radii = _per_particle(radii, count, (), np.float32, "radii")
        if not (np.all(np.isfinite(radii)) and np.all(radii >= 0.0)):
            raise ValueError("radii must be finite and >= 0")
        colors = _per_particle(colors, count, (3,), np.float32, "colors")
        if count and not (colors.min() >= 0.0 and colors.max() <= 1.0):
            raise ValueError("colors must lie in [0, 1]")
        body_ids = np.asarray(body_ids)
        if not np.issubdtype(body_ids.dtype, np.integer):
            raise ValueError(f"body_ids must be integers, got dtype {body_ids.dtype}")
        body_ids = _per_particle(body_ids, count, (), np.int32, "body_ids")
        if count and body_ids.min() < 0:
            raise ValueError("body_ids must be >= 0 (-1 is reserved for background)")
        return positions, radii, colors, body_ids

    # ---------------------------------------------------------------- upload

    def _upload_meshes_if_changed(self, meshes: Sequence[Mesh]) -> None:
        meshes = tuple(meshes)
        if len(meshes) == len(self._uploaded_meshes) and all(a is b for a, b in zip(meshes, self._uploaded_meshes)):
            return
        for mesh in meshes:
            if not isinstance(mesh, Mesh):
                raise ValueError(f"meshes must contain Mesh objects, got {type(mesh).__name__}")
        total = sum(len(mesh.faces) for mesh in meshes)
        if total > self.max_mesh_triangles:
            raise ValueError(f"meshes have {total} triangles, more than max_mesh_triangles={self.max_mesh_triangles}")
        ordered = [m for m in meshes if not m.is_translucent] + [m for m in meshes if m.is_translucent]
        first = 0
        for mesh in ordered:
            if len(mesh.faces):
                self._upload_triangles(
                    first,
                    np.ascontiguousarray(mesh.triangle_vertices),
                    np.ascontiguousarray(mesh.triangle_normals),
                    ti.Vector(mesh.color.tolist()),
                    mesh.body_id,
                    mesh.opacity,
                )
            first += len(mesh.faces)
        self._opaque_triangles = sum(len(m.faces) for m in meshes if not m.is_translucent)
        self._translucent_triangles = total - self._opaque_triangles
        self._uploaded_meshes = meshes

    @ti.kernel
    def _upload_lights(self, positions: ti.types.ndarray(dtype=ti.f32, ndim=2), powers: ti.types.ndarray(dtype=ti.f32, ndim=2)):
        for k in self.light_position:
            self.light_position[k] = ti.Vector([positions[k, 0], positions[k, 1], positions[k, 2]])
            self.light_power[k] = ti.Vector([powers[k, 0], powers[k, 1], powers[k, 2]])

    @ti.kernel
    def _upload_particles(
        self,
        positions: ti.types.ndarray(dtype=ti.f32, ndim=2),
        radii: ti.types.ndarray(dtype=ti.f32, ndim=1),
        colors: ti.types.ndarray(dtype=ti.f32, ndim=2),
        body_ids: ti.types.ndarray(dtype=ti.i32, ndim=1),
    ):
        for i in range(positions.shape[0]):
            self.particle_position[i] = ti.Vector([positions[i, 0], positions[i, 1], positions[i, 2]])
            self.particle_radius[i] = radii[i]
            self.particle_color[i] = ti.Vector([colors[i, 0], colors[i, 1], colors[i, 2]])
            self.particle_body[i] = body_ids[i]

    @ti.kernel
    def _upload_triangles(
        self,
        first: ti.i32,
        corners: ti.types.ndarray(dtype=ti.f32, ndim=3),
        normals: ti.types.ndarray(dtype=ti.f32, ndim=3),
        color: ti.types.vector(3, ti.f32),
        body_id: ti.i32,
        opacity: ti.f32,
    ):
        for f in range(corners.shape[0]):
            for c in ti.static(range(3)):
                self.triangle_corner[first + f, c] = ti.Vector([corners[f, c, 0], corners[f, c, 1], corners[f, c, 2]])
                self.triangle_normal[first + f, c] = ti.Vector([normals[f, c, 0], normals[f, c, 1], normals[f, c, 2]])
            self.triangle_color[first + f] = color
            self.triangle_body[first + f] = body_id
            self.triangle_opacity[first + f] = opacity

    # ---------------------------------------------------------------- shadow

    def _fit_shadow_view(self, positions: np.ndarray, radii: np.ndarray) -> bool:
        """Aim the shadow map of the first light at the shadow casters; False if there are none."""
        boxes = [_finite_bounds(positions)] if len(positions) else []
        for mesh in self._uploaded_meshes:
            if not mesh.is_translucent and len(mesh.faces):
                boxes.append(_finite_bounds(mesh.vertices))
        boxes = [box for box in boxes if box is not None]
        if not boxes:
            return False
        low = np.min([b[0] for b in boxes], axis=0).astype(np.float64)
        high = np.max([b[1] for b in boxes], axis=0).astype(np.float64)
        centre = 0.5 * (low + high)
        bounding_radius = 0.5 * np.linalg.norm(high - low) + (float(radii.max()) if len(radii) else 0.0) + 1e-4
        light = self.lights[0].position
        distance = float(np.linalg.norm(centre - light))
        half_angle = SHADOW_FIT_MAX_HALF_ANGLE_RAD
        if distance > bounding_radius:
            half_angle = min(math.asin(bounding_radius / distance), half_angle)
        direction = (centre - light) / max(distance, 1e-9)
        up = (0.0, 1.0, 0.0) if abs(direction[1]) < 0.99 else (0.0, 0.0, 1.0)
        target = centre if distance > 1e-9 else light + np.array([0.0, -1.0, 0.0])
        focal = 0.5 * self.shadow_map_size / math.tan(half_angle)
        half = 0.5 * self.shadow_map_size
        intrinsics = np.array([[focal, 0.0, half], [0.0, focal, half], [0.0, 0.0, 1.0]])
        self.light_view.set_pose(look_at(light, target, up), intrinsics)
        return True

    @ti.func
    def _light_visibility(self, point, normal, cos_incidence):
        """Fraction of the first light reaching ``point`` (3x3 PCF on the shadow map)."""
        view = self.light_view
        visibility = 1.0
        camera_point = view.to_camera(point)
        if camera_point.z > NEAR_M:
            texel = view.texel_size(camera_point.z)
            offset_point = view.to_camera(point + normal * (SHADOW_NORMAL_OFFSET_TEXELS * texel))
            if offset_point.z > NEAR_M:
                screen = view.to_screen(offset_point)
                slope = ti.sqrt(ti.max(1.0 - cos_incidence * cos_incidence, 0.0)) / ti.max(cos_incidence, 0.2)
                reference = offset_point.z - texel * SHADOW_DEPTH_BIAS_TEXELS * (1.0 + slope)
                centre_x = ti.cast(ti.floor(ti.math.clamp(screen.x, -2.0, view.width + 2.0)), ti.i32)
                centre_y = ti.cast(ti.floor(ti.math.clamp(screen.y, -2.0, view.height + 2.0)), ti.i32)
                lit = 0.0
                for dy, dx in ti.ndrange((-1, 2), (-1, 2)):
                    x, y = centre_x + dx, centre_y + dy
                    texel_lit = 1.0
                    if 0 <= x < view.width and 0 <= y < view.height:
                        if _key_depth(self.shadow_zbuffer[y, x]) < reference:
                            texel_lit = 0.0
                    lit += texel_lit
                visibility = lit / 9.0
        return visibility

    # ------------------------------------------------------------- z-buffer

    @ti.kernel
    def _clear_buffers(self, shadow: ti.i32):
        """Clear the camera's buffers, and the shadow map if ``shadow`` != 0."""
        for y, x in self.camera_zbuffer:
            self.camera_zbuffer[y, x] = _empty_key()
            self.glass_color[y, x] = ti.Vector([0, 0, 0])
            self.glass_alpha[y, x] = 0
            self.glass_optical_depth[y, x] = 0
        for y, x in self.shadow_zbuffer:
            if shadow != 0:
                self.shadow_zbuffer[y, x] = _empty_key()

    def _draw_opaque(self, view: _PinholeView, zbuffer, particle_count: int) -> None:
        if particle_count:
            self._splat_spheres(view, zbuffer, particle_count)
        if self._opaque_triangles:
            self._rasterise_opaque_triangles(view, zbuffer, self._opaque_triangles)

    @ti.kernel
    def _splat_spheres(self, view: ti.template(), zbuffer: ti.template(), count: ti.i32):
        for i in range(count):
            centre = view.to_camera(self.particle_position[i])
            radius = self.particle_radius[i]
            if centre.z > NEAR_M + radius and centre.z < 1e15 and ti.abs(centre.x) < 1e15 and ti.abs(centre.y) < 1e15:
                fp = view.focal_principal[None]
                left, right = _tangent_extent(centre.x, centre.z, radius)
                top, bottom = _tangent_extent(centre.y, centre.z, radius)
                x0, x1 = _pixel_span(fp[0] * left + fp[2], fp[0] * right + fp[2], view.width)
                y0, y1 = _pixel_span(fp[1] * top + fp[3], fp[1] * bottom + fp[3], view.height)
                for y in range(y0, y1 + 1):
                    for x in range(x0, x1 + 1):
                        depth = _ray_sphere_depth(_pixel_ray(fp, x, y), centre, radius)
                        if depth < ti.math.inf:
                            _depth_test(zbuffer, y, x, _depth_key(depth, i))

    @ti.func
    def _triangle_on_screen(self, view: ti.template(), f):
        """Screen corners (u, v, depth) of triangle f, and whether all lie beyond the near plane."""
        s0 = view.to_screen(view.to_camera(self.triangle_corner[f, 0]))
        s1 = view.to_screen(view.to_camera(self.triangle_corner[f, 1]))
        s2 = view.to_screen(view.to_camera(self.triangle_corner[f, 2]))
        visible = s0.z > NEAR_M and s1.z > NEAR_M and s2.z > NEAR_M
        return s0, s1, s2, visible

    @ti.kernel
    def _rasterise_opaque_triangles(self, view: ti.template(), zbuffer: ti.template(), count: ti.i32):
        for f in range(count):
            s0, s1, s2, visible = self._triangle_on_screen(view, f)
            if visible:
                x0, x1 = _pixel_span(ti.min(s0.x, s1.x, s2.x), ti.max(s0.x, s1.x, s2.x), view.width)
                y0, y1 = _pixel_span(ti.min(s0.y, s1.y, s2.y), ti.max(s0.y, s1.y, s2.y), view.height)
                for y in range(y0, y1 + 1):
                    for x in range(x0, x1 + 1):
                        weights = _screen_barycentrics(s0, s1, s2, ti.Vector([x + 0.5, y + 0.5]))
                        if weights.min() >= 0.0 and weights.sum() > 0.5:
                            _, depth = _perspective_weights(weights, s0, s1, s2)
                            _depth_test(zbuffer, y, x, _depth_key(depth, self.max_particles + f))

    # --------------------------------------------------------------- shading

    @ti.func
    def _shade(self, point, normal, to_eye, albedo, specular_strength, shadows):
        """Ambient + Lambert + Blinn-Phong from every light; shadows from light 0 if ``shadows`` != 0."""
        sky = 0.75 + 0.25 * normal.y
        color = albedo * (self.ambient * sky)
        for k in ti.static(range(len(self.lights))):
            to_light = self.light_position[k] - point
            distance_sq = to_light.dot(to_light)
            direction = to_light / ti.sqrt(distance_sq)
            cos_incidence = normal.dot(direction)
            if cos_incidence > 0.0:
                irradiance = self.light_power[k] / ti.max(distance_sq, MIN_LIGHT_DISTANCE_M**2)
                visibility = 1.0
                if ti.static(k == 0):
                    if shadows != 0:
                        visibility = self._light_visibility(point, normal, cos_incidence)
                halfway = (direction + to_eye).normalized()
                highlight = _power_of_two_exponent(ti.max(normal.dot(halfway), 0.0), SHININESS_DOUBLINGS)
                color += visibility * irradiance * (albedo * cos_incidence + specular_strength * highlight)
        return color

    @ti.func
    def _triangle_normal_at(self, view: ti.template(), f, x, y, to_eye):
        """Smooth normal of triangle f at pixel (x, y), facing the viewer."""
        s0, s1, s2, _visible = self._triangle_on_screen(view, f)
        weights = _screen_barycentrics(s0, s1, s2, ti.Vector([x + 0.5, y + 0.5]))
        perspective, _depth = _perspective_weights(weights, s0, s1, s2)
        return self._interpolated_normal(f, perspective, to_eye)

    @ti.func
    def _interpolated_normal(self, f, perspective, to_eye):
        """Normal of triangle f at perspective-correct weights, facing the viewer."""
        normal = (
            perspective[0] * self.triangle_normal[f, 0]
            + perspective[1] * self.triangle_normal[f, 1]
            + perspective[2] * self.triangle_normal[f, 2]
        )
        if normal.norm() < 1e-6:
            a, b, c = self.triangle_corner[f, 0], self.triangle_corner[f, 1], self.triangle_corner[f, 2]
            normal = (b - a).cross(c - a)
        normal = normal.normalized()
        if normal.dot(to_eye) < 0.0:
            normal = -normal
        return normal

    @ti.func
    def _nearest_plane_hit(self, origin, direction, nearest):
        """(kind, depth) of the ground or wall if either is nearer than ``nearest``."""
        kind = HIT_NONE
        depth = nearest
        if ti.static(self._has_ground):
            if ti.abs(direction.y) > 1e-12:
                ground_depth = -origin.y / direction.y
                if NEAR_M < ground_depth < depth:
                    kind, depth = HIT_GROUND, ground_depth
        if ti.static(self._has_wall):
            wall = ti.static(self._wall_constants)
            wall_normal = ti.Vector(wall.normal)
            denominator = direction.dot(wall_normal)
            if ti.abs(denominator) > 1e-12:
                wall_depth = (ti.Vector(wall.point) - origin).dot(wall_normal) / denominator
                if NEAR_M < wall_depth < depth:
                    kind, depth = HIT_WALL, wall_depth
        return kind, depth

    @ti.func
    def _plane_surface(self, kind, point, normal, direction, depth):
        """(normal facing the viewer, checker albedo, body id) of a plane hit."""
        view = self.camera_view
        cos_view = ti.max(ti.abs(direction.normalized().dot(normal)), 0.05)
        footprint = view.texel_size(depth) * direction.norm() / cos_view
        facing = normal
        if direction.dot(normal) > 0.0:
            facing = -normal
        albedo = ti.Vector([0.0, 0.0, 0.0])
        body = -1
        if ti.static(self._has_ground):
            if kind == HIT_GROUND:
                g = ti.static(self._ground_constants)
                albedo = _checker_albedo(ti.Vector(g.color), point.x, point.z, g.checker_size, g.contrast, footprint)
                body = g.body_id
        if ti.static(self._has_wall):
            if kind == HIT_WALL:
                w = ti.static(self._wall_constants)
                albedo = _checker_albedo(
                    ti.Vector(w.color),
                    point.dot(ti.Vector(w.tangent_a)),
                    point.dot(ti.Vector(w.tangent_b)),
                    w.checker_size,
                    w.contrast,
                    footprint,
                )
                body = w.body_id
        return facing, albedo, body

    @ti.func
    def _plane_normal(self, kind):
        normal = ti.Vector([0.0, 1.0, 0.0])
        if ti.static(self._has_wall):
            if kind == HIT_WALL:
                normal = ti.Vector(self._wall_constants.normal)
        return normal

    @ti.kernel
    def _resolve_opaque(self, shadows: ti.i32):
        view = self.camera_view
        for y, x in self.camera_zbuffer:
            key = self.camera_zbuffer[y, x]
            depth = _key_depth(key)
            index = _key_index(key)
            kind = HIT_NONE
            if depth < ti.math.inf:
                kind = HIT_PARTICLE if index < self.max_particles else HIT_TRIANGLE
            ray = view.pixel_ray(x, y)
            origin = view.origin[None]
            direction = view.to_world_direction(ray)
            plane_kind, plane_depth = self._nearest_plane_hit(origin, direction, depth)
            if plane_kind != HIT_NONE:
                kind, depth = plane_kind, plane_depth
            color = ti.Vector(self.background)
            body = -1
            if kind != HIT_NONE:
                point = origin + depth * direction
                to_eye = -direction.normalized()
                normal = ti.Vector([0.0, 1.0, 0.0])
                albedo = ti.Vector([0.0, 0.0, 0.0])
                specular_strength = PLANE_SPECULAR
                if kind == HIT_PARTICLE:
                    centre = view.to_camera(self.particle_position[index])
                    normal = view.to_world_direction((depth * ray - centre).normalized())
                    albedo = self.particle_color[index]
                    body = self.particle_body[index]
                    specular_strength = PARTICLE_SPECULAR
                elif kind == HIT_TRIANGLE:
                    f = index - self.max_particles
                    normal = self._triangle_normal_at(view, f, x, y, to_eye)
                    albedo = self.triangle_color[f]
                    body = self.triangle_body[f]
                    specular_strength = MESH_SPECULAR
                else:
                    normal, albedo, body = self._plane_surface(kind, point, self._plane_normal(kind), direction, depth)
                color = self._shade(point, normal, to_eye, albedo, specular_strength, shadows)
                if ti.static(self._horizon_fade > 0.0):
                    if kind == HIT_GROUND:
                        descent = ti.abs(to_eye.y) / self._horizon_fade
                        color = ti.math.mix(ti.Vector(self.background), color, ti.math.smoothstep(0.0, 1.0, descent))
            self.opaque_rgb[y, x] = color
            self.opaque_depth[y, x] = depth
            self.opaque_body[y, x] = body

    # ----------------------------------------------------------- translucent

    @ti.kernel
    def _blend_translucent(self, view: ti.template(), first: ti.i32, count: ti.i32):
        for f in range(first, first + count):
            s0, s1, s2, visible = self._triangle_on_screen(view, f)
            if visible:
                x0, x1 = _pixel_span(ti.min(s0.x, s1.x, s2.x), ti.max(s0.x, s1.x, s2.x), view.width)
                y0, y1 = _pixel_span(ti.min(s0.y, s1.y, s2.y), ti.max(s0.y, s1.y, s2.y), view.height)
                for y in range(y0, y1 + 1):
                    for x in range(x0, x1 + 1):
                        weights = _screen_barycentrics(s0, s1, s2, ti.Vector([x + 0.5, y + 0.5]))
                        if weights.min() >= 0.0 and weights.sum() > 0.5:
                            perspective, depth = _perspective_weights(weights, s0, s1, s2)
                            if depth < self.opaque_depth[y, x]:
                                self._accumulate_glass_fragment(view, f, x, y, perspective, depth)

    @ti.func
    def _accumulate_glass_fragment(self, view: ti.template(), f, x, y, perspective, depth):
        direction = view.to_world_direction(view.pixel_ray(x, y))
        point = view.origin[None] + depth * direction
        to_eye = -direction.normalized()
        normal = self._interpolated_normal(f, perspective, to_eye)
        grazing = 1.0 - normal.dot(to_eye)
        fresnel = 0.04 + 0.96 * grazing**5
        opacity = self.triangle_opacity[f]
        alpha = ti.min(opacity + (1.0 - opacity) * fresnel, MAX_GLASS_ALPHA)
        color, specular = self._glass_light(point, normal, to_eye, self.triangle_color[f])
        premultiplied = alpha * color + specular
        for c in ti.static(range(3)):
            ti.atomic_add(self.glass_color[y, x][c], ti.cast(premultiplied[c] * FIXED_POINT_SCALE, ti.i32))
        ti.atomic_add(self.glass_alpha[y, x], ti.cast(alpha * FIXED_POINT_SCALE, ti.i32))
        ti.atomic_add(self.glass_optical_depth[y, x], ti.cast(-ti.log(1.0 - alpha) * FIXED_POINT_SCALE, ti.i32))

    @ti.func
    def _glass_light(self, point, normal, to_eye, tint):
        """(diffuse colour, additive glint) of a glass fragment, two-sided, unshadowed."""
        diffuse = ti.Vector([1.0, 1.0, 1.0]) * (self.ambient * (0.75 + 0.25 * normal.y))
        specular = ti.Vector([0.0, 0.0, 0.0])
        for k in ti.static(range(len(self.lights))):
            to_light = self.light_position[k] - point
            distance_sq = to_light.dot(to_light)
            direction = to_light / ti.sqrt(distance_sq)
            irradiance = self.light_power[k] / ti.max(distance_sq, MIN_LIGHT_DISTANCE_M**2)
            halfway = (direction + to_eye).normalized()
            glint = _power_of_two_exponent(ti.max(normal.dot(halfway), 0.0), GLASS_SHININESS_DOUBLINGS)
            diffuse += irradiance * ti.abs(normal.dot(direction))
            specular += irradiance * (GLASS_SPECULAR * glint)
        return tint * diffuse, specular

    @ti.kernel
    def _composite(
        self,
        rgb: ti.types.ndarray(dtype=ti.u8, ndim=3),
        depth: ti.types.ndarray(dtype=ti.f32, ndim=2),
        body: ti.types.ndarray(dtype=ti.i32, ndim=2),
    ):
        """Blend the glass over the opaque image and write the three outputs (numpy arrays)."""
        for y, x in self.opaque_rgb:
            color = self.opaque_rgb[y, x]
            alpha_sum = self.glass_alpha[y, x] / FIXED_POINT_SCALE
            if alpha_sum > 0.0:
                transmittance = ti.exp(-self.glass_optical_depth[y, x] / FIXED_POINT_SCALE)
                glass = self.glass_color[y, x] / (FIXED_POINT_SCALE * alpha_sum)
                color = color * transmittance + glass * (1.0 - transmittance)
            pixel = ti.cast(ti.math.clamp(_soft_knee(color), 0.0, 1.0) * 255.0 + 0.5, ti.u8)
            for c in ti.static(range(3)):
                rgb[y, x, c] = pixel[c]
            depth[y, x] = self.opaque_depth[y, x]
            body[y, x] = self.opaque_body[y, x]


class _PlaneConstants(NamedTuple):
    """Plane parameters as plain Python values, baked into the kernels at compile time."""

    point: tuple
    normal: tuple
    tangent_a: tuple
    tangent_b: tuple
    color: tuple
    checker_size: float
    contrast: float
    body_id: int


def _plane_constants(plane: GroundPlane | WallPlane) -> _PlaneConstants:
    if isinstance(plane, GroundPlane):
        point, normal, tangents = (0.0, 0.0, 0.0), (0.0, 1.0, 0.0), ((1.0, 0.0, 0.0), (0.0, 0.0, 1.0))
    else:
        point, normal = tuple(plane.point.tolist()), tuple(plane.normal.tolist())
        tangents = tuple(tuple(t.tolist()) for t in plane.tangents)
    return _PlaneConstants(
        point=point,
        normal=normal,
        tangent_a=tangents[0],
        tangent_b=tangents[1],
        color=tuple(plane.color.tolist()),
        checker_size=plane.checker_size_m,
        contrast=plane.checker_contrast,
        body_id=plane.body_id,
    )


def _finite_bounds(points: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """Axis-aligned bounds of the finite rows of (N, 3) points; None if there are none."""
    low = np.array([points[:, axis].min() for axis in range(3)])
    high = np.array([points[:, axis].max() for axis in range(3)])
    if np.all(np.isfinite(low)) and np.all(np.isfinite(high)):
        return low, high
    finite = points[np.all(np.isfinite(points), axis=1)]
    return _finite_bounds(finite) if len(finite) else None


def _default_shadow_map_size(width: int, height: int) -> int:
    """Half the larger image side, in [128, 1024] (360 for 640x720).

    The map is fitted to the shadow casters, which usually fill about half
    the view, so a texel lands near one screen pixel: sharper maps cost splat
    time (the shadow pass is the largest single cost) without visible gain.
    """
    return min(max(max(width, height) // 2, 128), 1024)


def _positive_int(value, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value <= 0:
        raise ValueError(f"{name} must be a positive int, got {value!r}")
    return int(value)


def _unit_triple(value, name: str) -> np.ndarray:
    array = np.asarray(value, dtype=np.float64)
    if array.shape != (3,) or not np.all((array >= 0.0) & (array <= 1.0)):
        raise ValueError(f"{name} must be 3 floats in [0, 1], got {value!r}")
    return array


def _validated_lights(lights) -> tuple[PointLight, ...]:
    lights = tuple(lights)
    if not 1 <= len(lights) <= MAX_LIGHTS:
        raise ValueError(f"lights must hold 1 to {MAX_LIGHTS} PointLight objects, got {len(lights)}")
    for light in lights:
        if not isinstance(light, PointLight):
            raise ValueError(f"lights must hold PointLight objects, got {type(light).__name__}")
    return lights


def _per_particle(value, count: int, item_shape: tuple, dtype, name: str) -> np.ndarray:
    """Broadcast a per-particle attribute (one value for all, or one per particle) to (count, *item_shape)."""
    array = np.asarray(value, dtype=dtype)
    if array.shape == item_shape:
        array = np.broadcast_to(array, (count, *item_shape))
    if array.shape != (count, *item_shape):
        raise ValueError(f"{name} must have shape {item_shape} or {(count, *item_shape)}, got {array.shape}")
    return np.ascontiguousarray(array)
