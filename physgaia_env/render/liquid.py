"""Screen-space liquid surface: FLIP particles drawn as one smooth, translucent body of water.

What and why
------------
A liquid is a cloud of particles, but a person expects to see a surface: smooth, clear,
tinted, with highlights. Meshing it every frame (marching cubes on a particle density) is
costly and view-independent work; the screen-space method of van der Laan, Green & Sainz
(2009) builds only what each camera sees, from the particle splats, per view:

1. Splat every liquid particle as a sphere of radius ``SPLAT_RADIUS_SPACINGS`` particle
   spacings into a liquid depth buffer (nearest wins, ties to the lower row, as in the opaque
   z-buffer), skipping the parts behind the opaque surface already drawn. The same pass adds
   each sphere's chord (clipped at the opaque surface) into a thickness buffer, scaled by
   spacing^3 / sphere volume so that the buffer holds metres of liquid along the ray.
2. Smooth the depth with ``SMOOTHING_ITERATIONS`` separable bilateral passes: a spatial
   Gaussian of ``FILTER_RADIUS_SPACINGS`` spacings (in pixels at the pixel's depth, at most
   ``MAX_FILTER_PX``) times a range Gaussian of one spacing, so the sphere bumps of a flat
   face average out while a liquid surface in front of another stays separate. Only liquid
   pixels are filtered and read. The thickness gets one plain Gaussian pass of the same size.
3. Normals from the smoothed depth (camera-space positions of the neighbours, the side with
   the smaller depth step, so silhouettes do not bend the normal).
4. Shade, where the smoothed surface lies in front of the opaque surface:
   ``(1 - F) * transmitted + F * sky + specular``, with

   * transmitted: the opaque image behind, looked up at an offset along the normal (a cheap
     refraction, ``REFRACTION_OFFSET`` of the thickness), attenuated per channel by
     Beer-Lambert ``exp(-sigma * thickness)``. ``sigma = -ln(colour) / TINT_DEPTH_M``: white
     light through ``TINT_DEPTH_M`` of the liquid comes out in the liquid's colour (the
     snapshot's per-row colour of the front particle). A fraction ``SCATTER_ALBEDO`` of the
     absorbed light returns as the liquid's own lit colour (in-scattering), so deep water
     looks like coloured water rather than black;
   * F: Schlick's Fresnel term with ``FRESNEL_F0`` (water), sky: the scene's background
     colour, darker for reflected rays that point down;
   * specular: Blinn-Phong from every scene light (exponent 2^``SHININESS_DOUBLINGS``,
     strength ``SPECULAR``, inverse-square irradiance as for every other surface).

The liquid writes the opaque buffers of its `Renderer` before translucent meshes are blended
over them: ``depth`` reports the liquid surface (camera z) where it is in front, ``body_id``
the liquid body of the front particle. It casts and receives no shadows.

Determinism: the depth key is an integer ``atomic_min``, the thickness a fixed-point integer
``atomic_add``; the filters and shading are per-pixel gathers. Same inputs, same image.

Cost: see the README's rendering section (`benchmarks` figures, 640 x 720).
"""

import math

import numpy as np
import taichi as ti

from .primitives import MIN_LIGHT_DISTANCE_M
from .rasterizer import (
    FIXED_POINT_SCALE,
    NEAR_M,
    _depth_key,
    _empty_key,
    _key_depth,
    _key_index,
    _pixel_ray,
    _pixel_span,
    _power_of_two_exponent,
    _tangent_extent,
)

SPLAT_RADIUS_SPACINGS = 1.0  # sphere radius / particle spacing: closes the gaps of a jittered FLIP cloud
FILTER_RADIUS_SPACINGS = 2.0  # spatial radius of the depth filter (3 sigma), in spacings
MAX_FILTER_PX = 16
SMOOTHING_ITERATIONS = 3
RANGE_SIGMA_SPACINGS = 1.0
TINT_DEPTH_M = 0.5
MIN_TINT = 0.02  # a colour channel of 0 would absorb infinitely
SCATTER_ALBEDO = 0.35
REFRACTION_OFFSET = 0.25  # screen offset (m) per metre of thickness along the normal, (1 - 1/1.33) of water
MAX_REFRACTION_PX = 24.0
FRESNEL_F0 = 0.02  # water, n = 1.33
SPECULAR = 1.5
SHININESS_DOUBLINGS = 10  # Blinn-Phong exponent 1024: the small, sharp glints of water


@ti.func
def _ray_sphere_span(ray, centre, radius):
    """Camera depths (front, back) where ray s * (x, y, 1) enters and leaves a sphere; (inf, inf) on a miss."""
    ray_length_sq = ray.dot(ray)
    along = ray.dot(centre) / ray_length_sq
    offset = centre - along * ray
    half_chord_sq = radius * radius - offset.dot(offset)
    front = ti.math.inf
    back = ti.math.inf
    if half_chord_sq >= 0.0:
        half = ti.sqrt(half_chord_sq / ray_length_sq)
        front = along - half
        back = along + half
    return front, back


@ti.data_oriented
class LiquidSurface:
    """The liquid layer of one `Renderer` (module docstring): fields for ``max_particles`` liquid
    particles of spacing ``particle_spacing_m`` and the renderer's image size.

    Call `upload` once per state, then `draw` per view after the renderer resolved its opaque
    image (`Renderer.render_views(..., liquid=this)` does both).
    """

    def __init__(self, renderer, max_particles: int, particle_spacing_m: float):
        if isinstance(particle_spacing_m, bool) or not isinstance(particle_spacing_m, (int, float, np.floating, np.integer)):
            raise ValueError(f"liquid_particle_spacing_m must be a positive number of metres, got {particle_spacing_m!r}")
        if not (math.isfinite(particle_spacing_m) and particle_spacing_m > 0.0):
            raise ValueError(
                f"liquid_particle_spacing_m must be finite and > 0 (the FLIP grid dx / 2), got {particle_spacing_m!r}"
            )
        if isinstance(max_particles, bool) or not isinstance(max_particles, (int, np.integer)) or max_particles <= 0:
            raise ValueError(f"max_particles must be a positive int, got {max_particles!r}")
        # The renderer's opaque buffers (read, then overwritten where the liquid is in front) and lighting.
        self.opaque_rgb, self.opaque_depth, self.opaque_body = renderer.opaque_rgb, renderer.opaque_depth, renderer.opaque_body
        self.light_position, self.light_power = renderer.light_position, renderer.light_power
        self.light_count = len(renderer.lights)
        self.background, self.ambient = renderer.background, renderer.ambient
        self.max_particles = int(max_particles)
        self.spacing = float(particle_spacing_m)
        self.radius = SPLAT_RADIUS_SPACINGS * self.spacing
        self.volume_scale = self.spacing**3 / (4.0 / 3.0 * math.pi * self.radius**3)
        self.count = 0
        h, w, p = renderer.height, renderer.width, self.max_particles
        self.position = ti.Vector.field(3, ti.f32, shape=p)
        self.color = ti.Vector.field(3, ti.f32, shape=p)
        self.body = ti.field(ti.i32, shape=p)
        self.key = ti.field(ti.i64, shape=(h, w))
        self.thickness_fixed = ti.field(ti.i32, shape=(h, w))
        self.depth = ti.field(ti.f32, shape=(h, w))
        self.depth_scratch = ti.field(ti.f32, shape=(h, w))
        self.thickness = ti.field(ti.f32, shape=(h, w))
        self.thickness_scratch = ti.field(ti.f32, shape=(h, w))
        self.rgb = ti.Vector.field(3, ti.f32, shape=(h, w))

    def upload(self, positions: np.ndarray, colors: np.ndarray, body_ids: np.ndarray) -> None:
        """The liquid particles of this state: (N, 3) world metres, (N, 3) colours in [0, 1], (N,) body ids."""
        positions = np.ascontiguousarray(positions, dtype=np.float32)
        colors = np.ascontiguousarray(colors, dtype=np.float32)
        body_ids = np.ascontiguousarray(body_ids, dtype=np.int32)
        count = len(positions)
        if positions.shape != (count, 3) or colors.shape != (count, 3) or body_ids.shape != (count,):
            raise ValueError(
                f"liquid particles need positions (N, 3), colors (N, 3) and body ids (N,), "
                f"got {positions.shape}, {colors.shape}, {body_ids.shape}"
            )
        if count > self.max_particles:
            raise ValueError(f"{count} liquid particles, more than max_particles={self.max_particles}: build the renderer larger")
        if count and not (colors.min() >= 0.0 and colors.max() <= 1.0):
            raise ValueError("liquid colors must lie in [0, 1]")
        if count and body_ids.min() < 0:
            raise ValueError("liquid body ids must be >= 0 (-1 is reserved for background)")
        if count:
            self._upload(positions, colors, body_ids)
        self.count = count

    def draw(self, view) -> None:
        """Draw the uploaded liquid through ``view`` (the renderer's camera view) over its opaque buffers."""
        if not self.count:
            return
        self._splat(view, self.count)
        self._start_filter(self.volume_scale)
        for _ in range(SMOOTHING_ITERATIONS):
            self._bilateral(view, self.depth, self.depth_scratch, 1, 0)
            self._bilateral(view, self.depth_scratch, self.depth, 0, 1)
        self._gaussian(view, self.thickness, self.thickness_scratch, 1, 0)
        self._gaussian(view, self.thickness_scratch, self.thickness, 0, 1)
        self._shade(view)
        self._write_over_opaque()

    @ti.kernel
    def _upload(
        self,
        positions: ti.types.ndarray(dtype=ti.f32, ndim=2),
        colors: ti.types.ndarray(dtype=ti.f32, ndim=2),
        body_ids: ti.types.ndarray(dtype=ti.i32, ndim=1),
    ):
        for i in range(positions.shape[0]):
            self.position[i] = ti.Vector([positions[i, 0], positions[i, 1], positions[i, 2]])
            self.color[i] = ti.Vector([colors[i, 0], colors[i, 1], colors[i, 2]])
            self.body[i] = body_ids[i]

    @ti.kernel
    def _splat(self, view: ti.template(), count: ti.i32):
        """Nearest sphere per pixel (depth key) and the summed chords (thickness), in front of the opaque surface."""
        for y, x in self.key:
            self.key[y, x] = _empty_key()
            self.thickness_fixed[y, x] = 0
        radius = ti.static(self.radius)
        for i in range(count):
            centre = view.to_camera(self.position[i])
            if centre.z > NEAR_M + radius and centre.z < 1e15 and ti.abs(centre.x) < 1e15 and ti.abs(centre.y) < 1e15:
                fp = view.focal_principal[None]
                left, right = _tangent_extent(centre.x, centre.z, radius)
                top, bottom = _tangent_extent(centre.y, centre.z, radius)
                x0, x1 = _pixel_span(fp[0] * left + fp[2], fp[0] * right + fp[2], view.width)
                y0, y1 = _pixel_span(fp[1] * top + fp[3], fp[1] * bottom + fp[3], view.height)
                for y in range(y0, y1 + 1):
                    for x in range(x0, x1 + 1):
                        ray = _pixel_ray(fp, x, y)
                        front, back = _ray_sphere_span(ray, centre, radius)
                        behind = self.opaque_depth[y, x]
                        if front < behind:
                            key = _depth_key(front, i)
                            if key < self.key[y, x]:
                                ti.atomic_min(self.key[y, x], key)
                            chord = (ti.min(back, behind) - front) * ray.norm()
                            ti.atomic_add(self.thickness_fixed[y, x], ti.cast(chord * FIXED_POINT_SCALE, ti.i32))

    @ti.kernel
    def _start_filter(self, volume_scale: ti.f32):
        for y, x in self.key:
            self.depth[y, x] = _key_depth(self.key[y, x])
            self.thickness[y, x] = self.thickness_fixed[y, x] * (volume_scale / FIXED_POINT_SCALE)

    @ti.func
    def _filter_radius_px(self, view: ti.template(), depth):
        """Pixel radius of the filter at a camera depth: FILTER_RADIUS_SPACINGS spacings, 1 to MAX_FILTER_PX."""
        world = ti.static(FILTER_RADIUS_SPACINGS * self.spacing)
        return ti.math.clamp(world * view.focal_principal[None][0] / depth, 1.0, MAX_FILTER_PX)

    @ti.kernel
    def _bilateral(self, view: ti.template(), source: ti.template(), target: ti.template(), dx: ti.i32, dy: ti.i32):
        """One separable bilateral pass over liquid pixels along (dx, dy) (module docstring, step 2)."""
        inv_range = ti.static(1.0 / (2.0 * (RANGE_SIGMA_SPACINGS * self.spacing) ** 2))
        for y, x in source:
            depth = source[y, x]
            result = depth
            if depth < ti.math.inf:
                radius = self._filter_radius_px(view, depth)
                inv_spatial = 4.5 / (radius * radius)  # sigma = radius / 3
                reach = ti.cast(radius, ti.i32)
                total = 0.0
                weight_sum = 0.0
                for k in range(-reach, reach + 1):
                    xx, yy = x + k * dx, y + k * dy
                    if 0 <= xx < view.width and 0 <= yy < view.height:
                        tap = source[yy, xx]
                        if tap < ti.math.inf:
                            step = tap - depth
                            weight = ti.exp(-k * k * inv_spatial - step * step * inv_range)
                            total += weight * tap
                            weight_sum += weight
                result = total / weight_sum
            target[y, x] = result

    @ti.kernel
    def _gaussian(self, view: ti.template(), source: ti.template(), target: ti.template(), dx: ti.i32, dy: ti.i32):
        """One separable Gaussian pass of the thickness, sized by the liquid depth at the pixel."""
        for y, x in source:
            depth = self.depth[y, x]
            result = source[y, x]
            if depth < ti.math.inf:
                radius = self._filter_radius_px(view, depth)
                inv_spatial = 4.5 / (radius * radius)
                reach = ti.cast(radius, ti.i32)
                total = 0.0
                weight_sum = 0.0
                for k in range(-reach, reach + 1):
                    xx, yy = x + k * dx, y + k * dy
                    if 0 <= xx < view.width and 0 <= yy < view.height:
                        weight = ti.exp(-k * k * inv_spatial)
                        total += weight * source[yy, xx]
                        weight_sum += weight
                result = total / weight_sum
            target[y, x] = result

    @ti.func
    def _camera_point(self, view: ti.template(), x, y):
        return self.depth[y, x] * view.pixel_ray(x, y)

    @ti.func
    def _tangent(self, view: ti.template(), x, y, dx: ti.template(), dy: ti.template()):
        """Camera-space step to the neighbour along (dx, dy) with the smaller depth change (either side)."""
        here = self._camera_point(view, x, y)
        step = ti.Vector([0.0, 0.0, 0.0])
        best = ti.math.inf
        for sign in ti.static((1, -1)):
            xx, yy = x + sign * dx, y + sign * dy
            if 0 <= xx < view.width and 0 <= yy < view.height:
                if self.depth[yy, xx] < ti.math.inf:
                    candidate = (self._camera_point(view, xx, yy) - here) * sign
                    if ti.abs(candidate.z) < best:
                        best = ti.abs(candidate.z)
                        step = candidate
        if best == ti.math.inf:  # an isolated pixel: the tangent of a surface facing the camera
            step = (view.pixel_ray(x + dx, y + dy) - view.pixel_ray(x, y)) * self.depth[y, x]
        return step

    @ti.kernel
    def _shade(self, view: ti.template()):
        for y, x in self.depth:
            depth = self.depth[y, x]
            if depth < self.opaque_depth[y, x]:
                camera_point = self._camera_point(view, x, y)
                camera_normal = self._tangent(view, x, y, 0, 1).cross(self._tangent(view, x, y, 1, 0)).normalized()
                if camera_normal.dot(camera_point) > 0.0:
                    camera_normal = -camera_normal
                normal = view.to_world_direction(camera_normal)
                ray = view.pixel_ray(x, y)
                direction = view.to_world_direction(ray)
                point = view.origin[None] + depth * direction
                to_eye = -direction.normalized()
                tint = self.color[_key_index(self.key[y, x])]
                thickness = self.thickness[y, x]
                behind = self._refracted_background(view, x, y, camera_normal, thickness, depth)
                sigma = -ti.log(ti.max(tint, MIN_TINT)) / TINT_DEPTH_M
                transmittance = ti.exp(-sigma * thickness)
                lit = ti.Vector([1.0, 1.0, 1.0]) * (self.ambient * (0.75 + 0.25 * normal.y))
                specular = ti.Vector([0.0, 0.0, 0.0])
                for k in ti.static(range(self.light_count)):
                    to_light = self.light_position[k] - point
                    distance_sq = to_light.dot(to_light)
                    light_direction = to_light / ti.sqrt(distance_sq)
                    irradiance = self.light_power[k] / ti.max(distance_sq, MIN_LIGHT_DISTANCE_M**2)
                    halfway = (light_direction + to_eye).normalized()
                    highlight = _power_of_two_exponent(ti.max(normal.dot(halfway), 0.0), SHININESS_DOUBLINGS)
                    lit += irradiance * ti.max(normal.dot(light_direction), 0.0)
                    specular += irradiance * (SPECULAR * highlight)
                transmitted = behind * transmittance + SCATTER_ALBEDO * tint * lit * (1.0 - transmittance)
                cos_view = ti.math.clamp(normal.dot(to_eye), 0.0, 1.0)
                fresnel = FRESNEL_F0 + (1.0 - FRESNEL_F0) * (1.0 - cos_view) ** 5
                reflected = direction.normalized() - 2.0 * direction.normalized().dot(normal) * normal
                sky = ti.Vector(self.background) * ti.math.mix(0.55, 1.0, ti.math.smoothstep(-0.2, 0.4, reflected.y))
                self.rgb[y, x] = (1.0 - fresnel) * transmitted + fresnel * sky + specular

    @ti.func
    def _refracted_background(self, view: ti.template(), x, y, camera_normal, thickness, depth):
        """The opaque colour seen through the liquid, shifted along the normal; unshifted where the shift
        lands on something in front of the liquid."""
        shift = -camera_normal * (REFRACTION_OFFSET * thickness * view.focal_principal[None][0] / depth)
        sx = ti.cast(ti.round(ti.math.clamp(shift.x, -MAX_REFRACTION_PX, MAX_REFRACTION_PX)), ti.i32) + x
        sy = ti.cast(ti.round(ti.math.clamp(shift.y, -MAX_REFRACTION_PX, MAX_REFRACTION_PX)), ti.i32) + y
        color = self.opaque_rgb[y, x]
        if 0 <= sx < view.width and 0 <= sy < view.height:
            if self.opaque_depth[sy, sx] > depth:
                color = self.opaque_rgb[sy, sx]
        return color

    @ti.kernel
    def _write_over_opaque(self):
        """Replace the opaque colour, depth and body id wherever the liquid surface is in front."""
        for y, x in self.depth:
            depth = self.depth[y, x]
            if depth < self.opaque_depth[y, x]:
                self.opaque_rgb[y, x] = self.rgb[y, x]
                self.opaque_depth[y, x] = depth
                self.opaque_body[y, x] = self.body[_key_index(self.key[y, x])]
