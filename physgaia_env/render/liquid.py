"""Screen-space liquid surface: FLIP particles drawn as one smooth, translucent body of water.

What and why
------------
A liquid is a cloud of particles, but a person expects to see a surface: smooth, clear,
tinted, with highlights. Meshing it every frame (marching cubes on a particle density) is
costly and view-independent work; the screen-space method of van der Laan, Green & Sainz
(2009) builds only what each camera sees, from the particle splats, per view:

1. Splat every liquid particle as a sphere of radius ``SPLAT_RADIUS_SPACINGS`` particle
   spacings, as a depth sprite (camera depth ``z - r sqrt(1 - d^2)`` at screen distance d, in
   screen radii, from its projected centre) into a liquid z-buffer: a 64-bit key of depth and
   row, as in the opaque z-buffer, so the nearest sphere wins and exact ties go to the lower
   row. The image is cut into bands of rows, one thread per band going through the particles
   front to back: no two threads write one pixel, so there are no atomics (on the CPU they
   cost more than the splat itself), and the key is the minimum whatever the order. Particles
   ``BURIED_CELLS`` full cells deep (`buried_particles`, once per state) are skipped: a ray
   reaches them only through layers of densely packed spheres, so they never are the front
   (Ship, default preset: 55% of 311,686 particles skipped, every pixel of its six views the
   same, depth splat 247 -> 116 ms per 640 x 720 view on 2 loaded cores).
2. Splat the same spheres' chords, clipped at the opaque surface, into a thickness grid
   ``THICKNESS_DOWNSAMPLE`` times coarser than the image (thickness is a smooth field), scaled
   by spacing^3 / sphere volume so that it holds metres of liquid (a sphere smaller than a coarse
   pixel is widened to one with its volume kept), blurred ``THICKNESS_BLURS`` times (1 4 6 4 1)
   and read back bilinearly.
3. Smooth the depth with an edge-avoiding a-trous filter: ``SMOOTHING_LEVELS`` separable passes
   of (1 4 6 4 1) / 16 taps 1, 2, 4, 8 pixels apart, each tap weighted by a biweight of its
   depth step (support ``RANGE_SPACINGS`` spacings), so the sphere bumps of a flat face average
   out while a surface in front of another stays apart; a pass whose reach exceeds
   ``FILTER_RADIUS_SPACINGS`` spacings at the pixel's depth leaves the pixel alone (the filter
   is as wide in the world near and far). Only liquid pixels are filtered and read.
4. Normals from the smoothed depth (camera-space positions of the neighbours, the side with
   the smaller depth step, so silhouettes do not bend the normal).
5. Shade, where the smoothed surface lies in front of the opaque surface:
   ``(1 - F) * transmitted + F * sky + specular``, with

   * transmitted: the opaque image behind, looked up bilinearly at a shift along the normal (a
     cheap refraction, ``REFRACTION_OFFSET`` of the thickness), attenuated per channel by
     Beer-Lambert ``exp(-(sigma + turbidity) * thickness)``. ``sigma = -ln(colour) /
     TINT_DEPTH_M`` is absorption: white light through ``TINT_DEPTH_M`` of the liquid comes
     out in the liquid's colour (the snapshot's per-row colour of the front particle).
     ``turbidity`` (1/m, per liquid body: `physgaia_env.scene.Liquid.turbidity_per_m`) is
     extinction by scattering: milk, snow. What is taken out of the ray returns as the
     liquid's own lit colour (colour times the diffuse light at the surface): all of the
     scattered share and a fraction ``SCATTER_ALBEDO`` of the absorbed one, so deep clear
     water looks like coloured water rather than black, and a turbid liquid a few
     centimetres thick hides what lies behind it and shows its lit colour;
   * F: Schlick's Fresnel term with ``FRESNEL_F0`` (water), sky: the scene's background
     colour, darker for reflected rays that point down;
   * specular: Blinn-Phong from every scene light (exponent 2^``SHININESS_DOUBLINGS``,
     strength ``SPECULAR``, inverse-square irradiance as for every other surface).

The liquid writes the opaque buffers of its `Renderer` before translucent meshes are blended
over them: ``depth`` reports the liquid surface (camera z) where it is in front, ``body_id``
the liquid body of the front particle. It casts and receives no shadows. On a flat face the
surface lies about 0.9 spacings in front of the outer particles' centres (the sphere radius,
less what the smoothing takes off the bumps), 0.4 spacings outside their cells: a point-track
occlusion test of the outer layer needs a tolerance of more than a spacing.

Determinism: depth keys are minima, the thickness a fixed-point integer ``atomic_add``, the
filters and shading per-pixel gathers: same inputs, same image, on any thread count.

Cost: see the README's rendering section (640 x 720).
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
    _pixel_span,
    _power_of_two_exponent,
)

BURIED_CELLS = 2  # a particle this many liquid cells (2 spacings each) deep in full cells is not depth-splatted
FULL_CELL_PARTICLES = 4  # a cell counts as full with half its nominal 2^3 particles
MAX_BURIAL_GRID_CELLS = 1 << 24  # larger bounding boxes (stray particles) skip the burial test
SPLAT_RADIUS_SPACINGS = 1.0  # sphere radius / particle spacing: closes the gaps of a jittered FLIP cloud
FILTER_RADIUS_SPACINGS = 3.0  # reach of the depth filter, in spacings (at the pixel's depth)
SMOOTHING_LEVELS = 4  # a-trous levels, taps 1, 2, 4, 8 px apart: reach up to 30 px
CPU_BAND_ROWS = 16  # rows per thread of the depth splat on the CPU
RANGE_SPACINGS = 3.0  # support of the depth filter's range biweight: steps beyond it are other surfaces
THICKNESS_DOWNSAMPLE = 4  # the thickness is a smooth field: splatted and blurred on a grid this much coarser
THICKNESS_BLURS = 2
TINT_DEPTH_M = 0.3
MIN_TINT = 0.02  # a colour channel of 0 would absorb infinitely
SCATTER_ALBEDO = 0.35
REFRACTION_OFFSET = 0.12  # screen shift (m) per metre of thickness along the normal's screen part
MAX_REFRACTION_RAD = 0.03
FRESNEL_F0 = 0.02  # water, n = 1.33
SPECULAR = 1.5
SHININESS_DOUBLINGS = 10  # Blinn-Phong exponent 1024: the small, sharp glints of water


@ti.data_oriented
class LiquidSurface:
    """The liquid layer of one `Renderer` (module docstring): fields for ``max_particles`` liquid
    particles of spacing ``particle_spacing_m`` and the renderer's image size.

    Call `upload` once per state, then `draw` per view after the renderer resolved its opaque
    image (`Renderer.render_views(..., liquid=this)` does both).

    ``turbidity_per_m``: the scattering extinction (1/m) of each body id (a liquid body's id
    indexes it; ids past its end, or an empty sequence, are clear liquid).
    """

    def __init__(self, renderer, max_particles: int, particle_spacing_m: float, turbidity_per_m=()):
        if isinstance(particle_spacing_m, bool) or not isinstance(particle_spacing_m, (int, float, np.floating, np.integer)):
            raise ValueError(f"liquid_particle_spacing_m must be a positive number of metres, got {particle_spacing_m!r}")
        if not (math.isfinite(particle_spacing_m) and particle_spacing_m > 0.0):
            raise ValueError(
                f"liquid_particle_spacing_m must be finite and > 0 (the FLIP grid dx / 2), got {particle_spacing_m!r}"
            )
        if isinstance(max_particles, bool) or not isinstance(max_particles, (int, np.integer)) or max_particles <= 0:
            raise ValueError(f"max_particles must be a positive int, got {max_particles!r}")
        # The renderer's opaque buffers (read, then overwritten where the liquid is in front) and lighting.
        self.opaque_rgb, self.opaque_depth = renderer.opaque_rgb, renderer.opaque_depth
        self.opaque_body = renderer.opaque_body
        self.light_position, self.light_power = renderer.light_position, renderer.light_power
        self.light_count = len(renderer.lights)
        self.background, self.ambient = renderer.background, renderer.ambient
        turbidity = np.asarray(turbidity_per_m, dtype=np.float64).reshape(-1)
        if not (np.isfinite(turbidity).all() and (turbidity >= 0.0).all()):
            raise ValueError(f"turbidity_per_m must be finite and >= 0 (1/m) per body id, got {turbidity_per_m!r}")
        self.turbidity_count = len(turbidity)
        self.turbidity = ti.field(ti.f32, shape=max(len(turbidity), 1))
        if len(turbidity):
            self.turbidity.from_numpy(turbidity.astype(np.float32))
        self.max_particles = int(max_particles)
        self.spacing = float(particle_spacing_m)
        self.radius = SPLAT_RADIUS_SPACINGS * self.spacing
        self.volume_scale = self.spacing**3 / (4.0 / 3.0 * math.pi * self.radius**3)  # sphere volume -> the particle's
        self.count = 0
        h, w, p = renderer.height, renderer.width, self.max_particles
        self.position = ti.Vector.field(3, ti.f32, shape=p)
        self.color = ti.Vector.field(3, ti.f32, shape=p)
        self.body = ti.field(ti.i32, shape=p)
        self.order = ti.field(ti.i32, shape=p)  # rows front to back for the current view
        self.sprite = ti.Vector.field(4, ti.f32, shape=p)  # (u, v, radius px, camera z) in that order
        on_cpu = ti.lang.impl.current_cfg().arch in (ti.x64, ti.arm64)
        self.band_rows = CPU_BAND_ROWS if on_cpu else 1  # a GPU wants many threads, a CPU few long ones
        self.band_block_dim = 1 if on_cpu else 64  # one band per CPU task: bands differ much in cost
        self._positions = np.zeros((0, 3), np.float32)
        self._buried = np.zeros(0, bool)
        self.key = ti.field(ti.i64, shape=(h, w))
        self.depth = ti.field(ti.f32, shape=(h, w))
        self.depth_scratch = ti.field(ti.f32, shape=(h, w))
        coarse = (-(-h // THICKNESS_DOWNSAMPLE), -(-w // THICKNESS_DOWNSAMPLE))
        self.thickness_fixed = ti.field(ti.i32, shape=coarse)
        self.thickness = ti.field(ti.f32, shape=coarse)
        self.thickness_scratch = ti.field(ti.f32, shape=coarse)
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
            raise ValueError(
                f"{count} liquid particles, more than max_particles={self.max_particles}: "
                "build the renderer with max_particles at least the snapshot's row count"
            )
        if count and not (colors.min() >= 0.0 and colors.max() <= 1.0):
            raise ValueError("liquid colors must lie in [0, 1]")
        if count and body_ids.min() < 0:
            raise ValueError("liquid body ids must be >= 0 (-1 is reserved for background)")
        if count:
            self._upload(positions, colors, body_ids)
        self._positions = positions
        self._buried = buried_particles(positions, 2.0 * self.spacing)
        self.count = count

    def draw(self, view) -> None:
        """Draw the uploaded liquid through ``view`` (the renderer's camera view) over its opaque buffers."""
        if not self.count:
            return
        # Front to back, a nearer sphere is usually in the z-buffer before a farther one reaches its
        # pixels, so fewer fragments pass the depth test and store. The image does not depend on
        # this order: the nearest key wins in any order.
        rotation, translation = view.host_pose
        camera_z = self._positions @ rotation[2].astype(np.float32) + np.float32(translation[2])
        order = np.zeros(self.max_particles, np.int32)
        order[: self.count] = np.lexsort((camera_z, self._buried))  # exposed ones first
        self.order.from_numpy(order)
        self._project(view, self.count)
        self._splat_depth(self.count - int(self._buried.sum()))
        self._splat_thickness(view, self.count)
        self._start_filter()
        for level in range(SMOOTHING_LEVELS):
            self._smooth(view, self.depth, self.depth_scratch, 2**level, 0)
            self._smooth(view, self.depth_scratch, self.depth, 0, 2**level)
        for _ in range(THICKNESS_BLURS):
            self._blur_thickness(self.thickness, self.thickness_scratch, 1, 0)
            self._blur_thickness(self.thickness_scratch, self.thickness, 0, 1)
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
    def _project(self, view: ti.template(), count: ti.i32):
        """Screen sprite (u, v, radius px, camera z) of every particle, in front-to-back order; z = inf
        for particles that are not drawn (behind the near plane, not finite)."""
        radius = ti.static(self.radius)
        for j in range(count):
            centre = view.to_camera(self.position[self.order[j]])
            fp = view.focal_principal[None]
            sprite = ti.Vector([0.0, -1e9, 0.0, ti.math.inf])
            if centre.z > NEAR_M + radius and centre.z < 1e15 and ti.abs(centre.x) < 1e15 and ti.abs(centre.y) < 1e15:
                u = fp[0] * centre.x / centre.z + fp[2]
                v = fp[1] * centre.y / centre.z + fp[3]
                sprite = ti.Vector([u, v, fp[0] * radius / centre.z, centre.z])
            self.sprite[j] = sprite

    @ti.kernel
    def _splat_depth(self, count: ti.i32):
        """Nearest sphere front per pixel (depth key).

        Spheres are splatted as depth sprites (van der Laan et al.): camera depth
        ``z - r sqrt(1 - d^2)`` at screen distance d (in screen radii) from the projected centre.
        The image is cut into bands of ``band_rows`` rows, one thread per band going through the
        sprites front to back, so no two threads write one pixel: plain stores, no atomics (which
        cost more than the splat itself on the CPU); the nearest key wins whatever the order.
        """
        radius = ti.static(self.radius)
        rows = ti.static(self.band_rows)
        height, width = self.key.shape[0], self.key.shape[1]
        ti.loop_config(block_dim=self.band_block_dim)
        for band in range((height + rows - 1) // rows):
            first_row = band * rows
            last_row = ti.min(first_row + rows, height) - 1
            for y in range(first_row, last_row + 1):
                for x in range(width):
                    self.key[y, x] = _empty_key()
            for j in range(count):
                u, v, screen_radius, z = self.sprite[j]
                if v + screen_radius >= first_row and v - screen_radius <= last_row + 1 and z < ti.math.inf:
                    y0, y1 = _pixel_span(v - screen_radius, v + screen_radius, height)
                    inv_sq = 1.0 / (screen_radius * screen_radius)
                    i = self.order[j]
                    for y in range(ti.max(y0, first_row), ti.min(y1, last_row) + 1):
                        row = (y + 0.5 - v) ** 2
                        half_width = ti.sqrt(ti.max(screen_radius * screen_radius - row, 0.0))
                        x0, x1 = _pixel_span(u - half_width, u + half_width, width)
                        for x in range(x0, x1 + 1):
                            d_sq = ti.min(((x + 0.5 - u) ** 2 + row) * inv_sq, 1.0)
                            key = _depth_key(z - radius * ti.sqrt(1.0 - d_sq), i)
                            if key < self.key[y, x]:
                                self.key[y, x] = key

    @ti.kernel
    def _splat_thickness(self, view: ti.template(), count: ti.i32):
        """Summed sphere chords on the coarse grid (every THICKNESS_DOWNSAMPLE-th pixel centre), clipped
        at the opaque surface. A sphere smaller than a coarse pixel is widened to one, its chord
        lowered to keep its volume, so droplets keep their share."""
        for y, x in self.thickness_fixed:
            self.thickness_fixed[y, x] = 0
        step = ti.static(THICKNESS_DOWNSAMPLE)
        peak = ti.static(2.0 * self.radius * self.volume_scale)
        for j in range(count):
            u, v, screen_radius, z = self.sprite[j]
            if z < ti.math.inf:
                footprint = ti.max(screen_radius, float(step))
                amplitude = peak * (screen_radius / footprint) ** 2
                half_depth = ti.static(self.radius) * (screen_radius / footprint)
                x0, x1 = _pixel_span((u - footprint) / step, (u + footprint) / step, self.thickness_fixed.shape[1])
                y0, y1 = _pixel_span((v - footprint) / step, (v + footprint) / step, self.thickness_fixed.shape[0])
                inv_sq = 1.0 / (footprint * footprint)
                for y in range(y0, y1 + 1):
                    py = (y + 0.5) * step
                    behind_y = ti.min(ti.cast(py, ti.i32), view.height - 1)
                    for x in range(x0, x1 + 1):
                        px = (x + 0.5) * step
                        d_sq = ((px - u) ** 2 + (py - v) ** 2) * inv_sq
                        if d_sq <= 1.0:
                            half = ti.sqrt(1.0 - d_sq)
                            behind = self.opaque_depth[behind_y, ti.min(ti.cast(px, ti.i32), view.width - 1)]
                            front = z - half_depth * half
                            back = ti.min(z + half_depth * half, behind)
                            if back > front:
                                chord = amplitude * half * (back - front) / (2.0 * half_depth * half)
                                ti.atomic_add(self.thickness_fixed[y, x], ti.cast(chord * FIXED_POINT_SCALE, ti.i32))

    @ti.kernel
    def _start_filter(self):
        for y, x in self.key:
            self.depth[y, x] = _key_depth(self.key[y, x])
        for y, x in self.thickness_fixed:
            self.thickness[y, x] = self.thickness_fixed[y, x] / FIXED_POINT_SCALE

    @ti.kernel
    def _blur_thickness(self, source: ti.template(), target: ti.template(), dx: ti.i32, dy: ti.i32):
        """One separable binomial (1 4 6 4 1) / 16 pass on the coarse thickness grid."""
        height, width = source.shape[0], source.shape[1]
        for y, x in source:
            total = 0.0
            for k in ti.static(range(-2, 3)):
                xx = ti.math.clamp(x + k * dx, 0, width - 1)
                yy = ti.math.clamp(y + k * dy, 0, height - 1)
                total += ti.static((1.0, 4.0, 6.0, 4.0, 1.0)[k + 2] / 16.0) * source[yy, xx]
            target[y, x] = total

    @ti.kernel
    def _smooth(self, view: ti.template(), source: ti.template(), target: ti.template(), dx: ti.i32, dy: ti.i32):
        """One separable edge-avoiding a-trous pass over liquid pixels: taps (1 4 6 4 1) / 16 spaced
        (dx, dy) pixels apart, times a range biweight of support ``RANGE_SPACINGS`` spacings; a pixel
        whose filter radius is smaller than this pass's reach keeps its depth."""
        inv_range = ti.static(1.0 / (RANGE_SPACINGS * self.spacing))
        world = ti.static(FILTER_RADIUS_SPACINGS * self.spacing)
        reach = 2 * ti.max(ti.abs(dx), ti.abs(dy))
        for y, x in source:
            depth = source[y, x]
            result = depth
            if depth < ti.math.inf and (reach <= 2 or world * view.focal_principal[None][0] >= reach * depth):
                total = 0.0
                weight_sum = 0.0
                for k in ti.static(range(-2, 3)):
                    xx, yy = x + k * dx, y + k * dy
                    if 0 <= xx < view.width and 0 <= yy < view.height:
                        tap = source[yy, xx]
                        closeness = ti.abs(tap - depth) * inv_range
                        if closeness < 1.0:
                            weight = ti.static((1.0, 4.0, 6.0, 4.0, 1.0)[k + 2]) * (1.0 - closeness * closeness) ** 2
                            total += weight * tap
                            weight_sum += weight
                result = total / weight_sum
            target[y, x] = result

    @ti.func
    def _thickness_at(self, x, y):
        """Coarse thickness bilinearly interpolated at the centre of pixel (x, y)."""
        step = ti.static(THICKNESS_DOWNSAMPLE)
        height, width = self.thickness.shape[0], self.thickness.shape[1]
        gx = ti.math.clamp((x + 0.5) / step - 0.5, 0.0, width - 1.0)
        gy = ti.math.clamp((y + 0.5) / step - 0.5, 0.0, height - 1.0)
        x0 = ti.max(ti.min(ti.cast(gx, ti.i32), width - 2), 0)
        y0 = ti.max(ti.min(ti.cast(gy, ti.i32), height - 2), 0)
        x1, y1 = ti.min(x0 + 1, width - 1), ti.min(y0 + 1, height - 1)
        fx, fy = gx - x0, gy - y0
        top = (1.0 - fx) * self.thickness[y0, x0] + fx * self.thickness[y0, x1]
        bottom = (1.0 - fx) * self.thickness[y1, x0] + fx * self.thickness[y1, x1]
        return (1.0 - fy) * top + fy * bottom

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
                cross = self._tangent(view, x, y, 0, 1).cross(self._tangent(view, x, y, 1, 0))
                camera_normal = -camera_point.normalized()  # where the tangents are parallel: facing the eye
                if cross.norm() > 1e-12 * depth * depth:
                    camera_normal = cross.normalized()
                if camera_normal.dot(camera_point) > 0.0:
                    camera_normal = -camera_normal
                normal = view.to_world_direction(camera_normal)
                ray = view.pixel_ray(x, y)
                direction = view.to_world_direction(ray)
                point = view.origin[None] + depth * direction
                to_eye = -direction.normalized()
                front = _key_index(self.key[y, x])
                tint = self.color[front]
                turbidity = 0.0
                if self.body[front] < ti.static(self.turbidity_count):
                    turbidity = self.turbidity[self.body[front]]
                thickness = self._thickness_at(x, y) * ray.norm()
                behind = self._refracted_background(view, x, y, camera_normal, thickness, depth)
                sigma = -ti.log(ti.max(tint, MIN_TINT)) / TINT_DEPTH_M
                extinction = sigma + turbidity
                transmittance = ti.exp(-extinction * thickness)
                scattered = (turbidity + SCATTER_ALBEDO * sigma) / ti.max(extinction, 1e-6)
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
                transmitted = behind * transmittance + scattered * tint * lit * (1.0 - transmittance)
                cos_view = ti.math.clamp(normal.dot(to_eye), 0.0, 1.0)
                fresnel = FRESNEL_F0 + (1.0 - FRESNEL_F0) * (1.0 - cos_view) ** 5
                reflected = direction.normalized() - 2.0 * direction.normalized().dot(normal) * normal
                sky = ti.Vector(self.background) * ti.math.mix(0.55, 1.0, ti.math.smoothstep(-0.2, 0.4, reflected.y))
                self.rgb[y, x] = (1.0 - fresnel) * transmitted + fresnel * sky + specular

    @ti.func
    def _refracted_background(self, view: ti.template(), x, y, camera_normal, thickness, depth):
        """The opaque colour seen through the liquid: bilinearly looked up at a shift along the normal
        (``REFRACTION_OFFSET`` of the thickness, at most ``MAX_REFRACTION_RAD`` of view angle), from
        the taps that lie behind the liquid; the pixel's own colour where none does."""
        focal = view.focal_principal[None][0]
        limit = MAX_REFRACTION_RAD * focal
        shift = -camera_normal * (REFRACTION_OFFSET * thickness * focal / depth)
        gx = x + ti.math.clamp(shift.x, -limit, limit)
        gy = y + ti.math.clamp(shift.y, -limit, limit)
        x0, y0 = ti.cast(ti.floor(gx), ti.i32), ti.cast(ti.floor(gy), ti.i32)
        fx, fy = gx - x0, gy - y0
        total = ti.Vector([0.0, 0.0, 0.0])
        weight_sum = 0.0
        for dy, dx in ti.static(ti.ndrange(2, 2)):
            sx, sy = x0 + dx, y0 + dy
            weight = (fx if dx else 1.0 - fx) * (fy if dy else 1.0 - fy)
            if 0 <= sx < view.width and 0 <= sy < view.height and weight > 0.0:
                if self.opaque_depth[sy, sx] > depth:
                    total += weight * self.opaque_rgb[sy, sx]
                    weight_sum += weight
        color = self.opaque_rgb[y, x]
        if weight_sum > 1e-3:
            color = total / weight_sum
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


def buried_particles(positions: np.ndarray, cell_m: float) -> np.ndarray:
    """(N,) bool: particles whose cell (of side ``cell_m``, the FLIP cell) lies at least
    ``BURIED_CELLS`` cells inside a block of full cells (``FULL_CELL_PARTICLES`` or more particles
    each). Every ray to such a particle crosses a few layers of densely packed spheres first, so
    it never is the front surface: the depth splat skips it (most of a pool), the thickness does
    not. All False for a bounding box over ``MAX_BURIAL_GRID_CELLS`` cells; non-finite rows are
    never buried."""
    buried = np.zeros(len(positions), bool)
    finite = np.isfinite(positions).all(axis=1)
    if not finite.any():
        return buried
    cells = np.floor(positions[finite].astype(np.float64) / cell_m)
    cells -= cells.min(axis=0)
    shape = cells.max(axis=0) + 1
    if np.prod(shape) > MAX_BURIAL_GRID_CELLS:
        return buried
    shape = tuple(shape.astype(np.int64))
    linear = np.ravel_multi_index(tuple(cells.astype(np.int64).T), shape)
    full = np.bincount(linear, minlength=int(np.prod(shape))).reshape(shape) >= FULL_CELL_PARTICLES
    buried[finite] = eroded(full, BURIED_CELLS).reshape(-1)[linear]
    return buried


def eroded(full: np.ndarray, radius: int) -> np.ndarray:
    """The cells of boolean 3-D `full` whose (2 radius + 1)^3 box lies inside it, cells outside
    the array counting as empty: scipy.ndimage's ``minimum_filter`` (mode "constant", cval
    False), as three 1-D window minima in numpy, because importing scipy.ndimage (0.2 - 0.3 s)
    was most of a liquid scene's first render's cost for it."""
    out = np.asarray(full, bool)
    for axis in range(out.ndim):
        padding = [(radius, radius) if a == axis else (0, 0) for a in range(out.ndim)]
        windows = np.lib.stride_tricks.sliding_window_view(np.pad(out, padding), 2 * radius + 1, axis=axis)
        out = windows.all(axis=-1)
    return out
