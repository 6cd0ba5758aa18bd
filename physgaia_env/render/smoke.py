"""Volume rendering of smoke: absorption and single scattering ray-marched through density grids.

What and why
------------
A smoke body is a density field on a grid (`physgaia_env.snapshot.SmokeVolume`), not a surface:
what a camera sees is the light it scatters towards the eye and the dimming of what lies behind
it. `SmokeVolumes` draws every volume of a state through the same cameras as the `Renderer`
(its own fields, the renderer's lights, shadow map and opaque buffers), on the Taichi CPU or
CUDA backend (plain kernels, per-pixel gathers, no atomics: same inputs, same image).

Model (per volume v, at a point x)
----------------------------------
* Density ``rho_v(x)``: trilinear between cell centres, 0 outside the grid (zero padding, so the
  density fades to 0 one cell beyond the outer cell centres). Extinction
  ``sigma(x) = sum_v kappa_v rho_v(x)`` with ``kappa_v = extinction_per_m`` (per unit
  concentration); ``albedo_v = color`` (single-scattering albedo, per channel).
* Light: for each scene point light k (position, ``power = intensity * color`` as the rasterizer
  uses them), the irradiance ``E_k(x) = power_k / max(|l_k - x|^2, MIN_LIGHT_DISTANCE_M^2)``
  (inverse square, as for surfaces) times the light's transmittance ``T_k,v(x) = exp(-int sigma_v
  ds)`` along the segment from x to the light, times, for the first light (the one that casts
  shadows), the renderer's shadow map (smoke behind an opaque body, seen from the light, is dark).
* Source per unit length ``S(x) = sum_v kappa_v rho_v albedo_v (PHASE_GAIN * sum_k E_k T_k,v +
  AMBIENT_SKY * ambient)``: isotropic scattering; ``PHASE_GAIN = 2`` makes an optically thick
  slab of albedo a, lit and seen head-on, as bright as a Lambert surface of albedo a in the
  rasterizer's units (it stands in for the multiple scattering left out); the ambient term is the
  renderer's ``ambient`` at its mean sky factor.
* Camera ray (the pixel's ray, parametrised by camera z): from the near plane or the grid's entry
  to the opaque depth (meshes, planes, particles and the liquid surface, whatever the renderer
  wrote before) or the grid's exit, in steps of ``STEP_CELLS`` cells (the smallest cell of the
  state's volumes), sampled at ``t_enter + (i + u) ds`` with a fixed per-pixel offset u (a 4 x 4
  Bayer pattern: banding turns into a fine, fixed dither, and as u spreads evenly over a step the
  midpoint rule's errors on the density's linear ramps cancel on average; no random numbers, so
  images are deterministic), each for the step of length ds around it (the last one ending at
  the opaque surface where that lies inside the smoke), with constant coefficients:
  ``L += T * S / sigma * (1 - exp(-sigma ds))``, ``T *= exp(-sigma ds)``; stop when
  ``T < EARLY_TERMINATION_TRANSMITTANCE``. Pixel colour: ``opaque * T + L``. As the phase is
  isotropic, what a cell scatters is view-independent: ``rho`` and ``rho * albedo * (...)`` (the
  bracket of S at the cell centre) are baked per cell once per state and read trilinearly
  together, so ``S / sigma`` is the density-weighted mean of the corners' in-scattered light.
* Light transmittance grids ``T_k,v`` at the cell centres, once per frame per light per volume,
  shared by all views (`prepare`): swept slice by slice from the side of the light (each cell's
  value is the upstream cell slice's, bilinearly read where the ray to the light crosses it, times
  the trapezoid transmittance of that segment; O(cells); on the CPU in one serial launch, on a
  GPU one parallel launch per slice); where the light is not outside the
  grid along an axis at a sweep cosine of ``MIN_SWEEP_COSINE`` or more, each cell marches to the
  light instead (O(cells x cells along the way)).

Outputs
-------
``rgb``: the smoke composited over the opaque image. ``mask`` / ``depth``: the smoke's body id
where the optical depth along the pixel's ray, up to the opaque surface, exceeds
``MASK_OPTICAL_DEPTH`` (1: transmittance below 1/e), with the camera z at which it first crosses
it (linear within the step); else the surface's id and depth. ``surface_depth``
(the ``surface_depth`` field): the opaque depth before the smoke, which point-track occlusion of smoke
tracers uses (`physgaia_env.render.tracks`).

Reduced internal resolution: ``downsample`` f > 1 marches one ray per f x f pixels (through the
block's centre, stopped at the opaque depth of the pixel under it) and upsamples bilinearly,
keeping only the low-resolution samples whose ray ended within ``UPSAMPLE_DEPTH_TOLERANCE`` of
the pixel's own end (no smoke halo across silhouettes); mask and depth come from the nearest
such sample. Recommended: 2 for the draft preset, 1 otherwise.

Limits: single scattering only (no multiple scattering; `PHASE_GAIN` compensates on average);
isotropic phase; no emission (the paper's gas is smoke, not fire); a volume shadows its own light
but not another volume's; smoke casts no shadow on surfaces; translucent meshes are blended
after the smoke, over it, where they lie in front of the reported depth.

Empty space: blocks of ``BLOCK``^3 cells whose density adds less than
``EMPTY_BLOCK_OPTICAL_DEPTH`` across them are skipped by a camera ray at one read each (exact for
zero density).

Cost at 640 x 720, measured on 2 CPU cores under a load of 9-12 (other work running, so only a
rough guide; a quiet machine is several times faster), Taichi 1.7.4 CPU, medians of 3, two runs,
for a dense plume (a widening Gaussian column, extinction 20 1/m per unit concentration, cut to 0
below 0.01) filling most of the view, two lights:

=======  ========  =======================  ================  ================
grid     upload    light grids (per frame)  march, full res   march, half res
=======  ========  =======================  ================  ================
64^3     0.03 s    0.11 s                   2.2 s per view    0.6 - 0.95 s
128^3    0.1 s     0.8 - 1.0 s              4.9 - 5.4 s       1.3 - 1.8 s
=======  ========  =======================  ================  ================

(light grids: serial sweep, load 13). The opaque pass of the same view took 0.1 s. The march
costs about (pixels / downsample^2) x (steps through non-empty smoke before early termination).
"""

import math

import numpy as np
import taichi as ti

from ..snapshot import SmokeVolume
from .primitives import MIN_LIGHT_DISTANCE_M
from .rasterizer import NEAR_M

#: Optical depth above which a pixel's mask is the smoke (transmittance below e^-1).
MASK_OPTICAL_DEPTH = 1.0
#: The camera ray stops once less than this fraction of the light behind still comes through.
EARLY_TERMINATION_TRANSMITTANCE = 0.01
#: Camera-ray step, in cells of the finest volume of the state.
STEP_CELLS = 1.0
#: Light-grid march (fallback) stops below this light transmittance.
LIGHT_CUTOFF_TRANSMITTANCE = 1e-4
#: The slice sweep needs |direction to the light . sweep axis| >= this for every cell (steps <= 1/this cells).
MIN_SWEEP_COSINE = 0.35
PHASE_GAIN = 2.0
AMBIENT_SKY = 0.75  # the mean of the rasterizer's hemispheric ambient factor 0.75 + 0.25 n.y
#: Up-sampling: a low-resolution sample is used where its ray ended within this fraction of the
#: pixel's own ray end (plus two steps).
UPSAMPLE_DEPTH_TOLERANCE = 0.02
MAX_VOLUMES = 8
BLOCK = 4  # cells a side of the empty-space blocks
#: A block is skipped as empty where its peak density's optical depth across its diagonal is below this.
EMPTY_BLOCK_OPTICAL_DEPTH = 1e-4
BAYER_4X4 = (0, 8, 2, 10, 12, 4, 14, 6, 3, 11, 1, 9, 15, 7, 13, 5)


def validated_volumes(volumes) -> tuple[SmokeVolume, ...]:
    """`volumes` checked (finite, non-negative density on a 3D grid, positive cell, albedo in [0, 1],
    extinction >= 0, body id >= 0): a clear error naming the volume and the fix otherwise."""
    volumes = tuple(volumes)
    if len(volumes) > MAX_VOLUMES:
        raise ValueError(f"{len(volumes)} smoke volumes in one state; the renderer draws at most {MAX_VOLUMES}")
    for index, volume in enumerate(volumes):
        name = f"smoke volume {index} (body {getattr(volume, 'body_id', '?')})"
        if not isinstance(volume, SmokeVolume):
            raise ValueError(f"{name} must be a physgaia_env.snapshot.SmokeVolume, got {type(volume).__name__}")
        density = np.asarray(volume.density)
        if density.ndim != 3 or min(density.shape) < 1:
            raise ValueError(f"{name}: density must be a non-empty (nx, ny, nz) array, got shape {density.shape}")
        if not (np.isfinite(density).all() and density.min() >= 0.0):
            raise ValueError(f"{name}: density must be finite and >= 0 everywhere (check the smoke solver's state)")
        origin = np.asarray(volume.origin_m, dtype=np.float64)
        if origin.shape != (3,) or not np.isfinite(origin).all():
            raise ValueError(f"{name}: origin_m must be 3 finite metres, got {volume.origin_m!r}")
        if not (isinstance(volume.cell_m, (int, float, np.floating)) and math.isfinite(volume.cell_m) and volume.cell_m > 0):
            raise ValueError(f"{name}: cell_m must be a finite length > 0 m, got {volume.cell_m!r}")
        color = np.asarray(volume.color, dtype=np.float64)
        if color.shape != (3,) or not (np.isfinite(color).all() and color.min() >= 0.0 and color.max() <= 1.0):
            raise ValueError(f"{name}: color (single-scattering albedo) must be 3 floats in [0, 1], got {volume.color!r}")
        kappa = volume.extinction_per_m
        if not (isinstance(kappa, (int, float, np.floating)) and math.isfinite(kappa) and kappa >= 0):
            raise ValueError(f"{name}: extinction_per_m must be finite and >= 0 (1/m per unit concentration), got {kappa!r}")
        if isinstance(volume.body_id, bool) or not isinstance(volume.body_id, (int, np.integer)) or volume.body_id < 0:
            raise ValueError(f"{name}: body_id must be an int >= 0, got {volume.body_id!r}")
    return volumes


def volume_cells(volumes) -> int:
    """Total cell count of `volumes` (what a `SmokeVolumes` must hold)."""
    return int(sum(np.asarray(v.density).size for v in volumes))


@ti.func
def _ray_box(origin, direction, low, high):
    """(t_enter, t_exit) of the ray origin + t direction with the box [low, high] (enter > exit: miss)."""
    t_enter = -ti.math.inf
    t_exit = ti.math.inf
    for axis in ti.static(range(3)):
        if ti.abs(direction[axis]) > 1e-12:
            a = (low[axis] - origin[axis]) / direction[axis]
            b = (high[axis] - origin[axis]) / direction[axis]
            t_enter = ti.max(t_enter, ti.min(a, b))
            t_exit = ti.min(t_exit, ti.max(a, b))
        elif origin[axis] < low[axis] or origin[axis] > high[axis]:
            t_enter, t_exit = ti.math.inf, -ti.math.inf
    return t_enter, t_exit


@ti.data_oriented
class SmokeVolumes:
    """The smoke layer of one `Renderer` (module docstring): fields for up to ``max_cells`` cells in
    up to ``max_volumes`` volumes, marched at 1 / ``downsample`` of the renderer's resolution.

    Call `upload` once per state; `Renderer.render_views(..., volume=this)` then calls `prepare`
    (the light grids, after the shadow map) once and `draw` per view after the opaque and liquid
    passes. ``surface_depth`` holds the opaque depth of the last view before the smoke.
    """

    def __init__(self, renderer, max_cells: int, max_volumes: int = 1, downsample: int = 1):
        for value, name, top in ((max_cells, "max_cells", 2**31 - 1), (max_volumes, "max_volumes", MAX_VOLUMES), (downsample, "downsample", 16)):
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not 1 <= value <= top:
                raise ValueError(f"{name} must be an int in [1, {top}], got {value!r}")
        self.renderer = renderer
        self.max_cells, self.max_volumes, self.factor = int(max_cells), int(max_volumes), int(downsample)
        self.n_lights = len(renderer.lights)
        self.ambient = float(renderer.ambient)
        self.light_position, self.light_power = renderer.light_position, renderer.light_power
        self.opaque_rgb, self.opaque_depth, self.opaque_body = renderer.opaque_rgb, renderer.opaque_depth, renderer.opaque_body
        h, w = renderer.height, renderer.width
        self.density = ti.field(ti.f32, shape=self.max_cells)
        # (rho, rho * in-scattered radiance rgb) per cell: the phase is isotropic, so what a cell sends
        # towards any camera is view-independent and baked once per state after the light grids.
        self.medium = ti.Vector.field(4, ti.f32, shape=self.max_cells)
        # Max density over each block's trilinear stencils (BLOCK cells a side): empty blocks are skipped.
        self.block_max = ti.field(ti.f32, shape=self.max_cells)  # a volume never has more blocks than cells
        self.v_block_offset = ti.field(ti.i32, shape=self.max_volumes)
        self.light_transmittance = ti.field(ti.f32, shape=(self.n_lights, self.max_cells))
        mv = self.max_volumes
        self.v_origin = ti.Vector.field(3, ti.f32, shape=mv)  # lowest corner of the grid
        self.v_cell = ti.field(ti.f32, shape=mv)
        self.v_shape = ti.Vector.field(3, ti.i32, shape=mv)
        self.v_offset = ti.field(ti.i32, shape=mv)
        self.v_albedo = ti.Vector.field(3, ti.f32, shape=mv)
        self.v_extinction = ti.field(ti.f32, shape=mv)
        self.v_body = ti.field(ti.i32, shape=mv)
        self.v_active_low = ti.Vector.field(3, ti.f32, shape=mv)
        self.v_active_high = ti.Vector.field(3, ti.f32, shape=mv)
        self.bayer = ti.field(ti.f32, shape=16)
        self.bayer.from_numpy((np.array(BAYER_4X4, np.float32) + 0.5) / 16.0)
        low = (-(-h // self.factor), -(-w // self.factor))
        self.low_radiance = ti.Vector.field(3, ti.f32, shape=low)
        self.low_transmittance = ti.field(ti.f32, shape=low)
        self.low_end = ti.field(ti.f32, shape=low)  # camera z where the march ended (0: no smoke on the ray)
        self.low_cross = ti.field(ti.f32, shape=low)  # camera z of the MASK_OPTICAL_DEPTH crossing, inf if none
        self.low_body = ti.field(ti.i32, shape=low)
        self.surface_depth = ti.field(ti.f32, shape=(h, w))
        # The CPU sweeps the light grids in one serial launch, a GPU slice by slice (see `prepare`).
        self.serial_sweep = ti.lang.impl.current_cfg().arch in (ti.x64, ti.arm64)
        self.volumes: tuple[SmokeVolume, ...] = ()
        self.count = 0
        self.step_m = 0.0

    # ---------------------------------------------------------------- host side

    def upload(self, volumes) -> None:
        """The smoke volumes of this state (`physgaia_env.snapshot.SmokeVolume`, validated)."""
        volumes = validated_volumes(volumes)
        if len(volumes) > self.max_volumes or volume_cells(volumes) > self.max_cells:
            raise ValueError(
                f"{len(volumes)} smoke volumes with {volume_cells(volumes)} cells do not fit this SmokeVolumes "
                f"({self.max_volumes} volumes, {self.max_cells} cells): build one sized for them"
            )
        offsets = np.cumsum([0] + [v.density.size for v in volumes])
        if volumes:
            self._upload_density(np.concatenate([np.ascontiguousarray(v.density, np.float32).ravel() for v in volumes]))
        pad = self.max_volumes - len(volumes)
        boxes = [active_box(v) for v in volumes]
        blocks = np.cumsum([0] + [int(np.prod(np.asarray(v.density.shape) // BLOCK + 1)) for v in volumes])
        unused = (0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 0.0, 0.0, 0.0)  # an empty active box
        reals = np.array([(*v.origin_m, v.cell_m, *v.color, v.extinction_per_m, *box[0], *box[1])
                          for v, box in zip(volumes, boxes)] + [unused] * pad, np.float32).reshape(self.max_volumes, 14)
        ints = np.array([(*v.density.shape, offsets[i], v.body_id, blocks[i]) for i, v in enumerate(volumes)]
                        + [(1, 1, 1, 0, -1, 0)] * pad, np.int32).reshape(self.max_volumes, 6)
        self._upload_volumes(reals, ints)
        for v, volume in enumerate(volumes):
            self._fill_blocks(v, *(int(n) // BLOCK + 1 for n in volume.density.shape))
        self.volumes = volumes
        self.count = len(volumes)
        self.step_m = STEP_CELLS * min((v.cell_m for v in volumes), default=1.0)

    def prepare(self, shadows: bool) -> None:
        """The light-transmittance grids of the uploaded state, for every light (once per state; the
        first light's includes the renderer's shadow map when ``shadows``, which must be drawn)."""
        for v, volume in enumerate(self.volumes):
            for k, light in enumerate(self.renderer.lights):
                sweep = _sweep_axis(volume, np.asarray(light.position, np.float64))
                if sweep is None:
                    self._march_light_grid(v, k)
                else:
                    axis, towards_high = sweep
                    others = [a for a in range(3) if a != axis]
                    unit = np.eye(3, dtype=np.int32)
                    vectors = [ti.Vector(unit[a].tolist()) for a in (axis, *others)]
                    upstream = 1 if towards_high else -1
                    if self.serial_sweep:
                        self._sweep_serial(v, k, upstream, *vectors)
                    else:
                        n = volume.density.shape[axis]
                        for s in range(n - 1, -1, -1) if towards_high else range(n):
                            self._sweep_slice(v, k, s, upstream, *vectors)
            if shadows:
                self._apply_shadow_map(v)
            self._bake_medium(v)

    def draw(self, view) -> None:
        """March the uploaded smoke through ``view`` (the renderer's camera view) over its opaque buffers."""
        if not self.count:
            return
        self._march(view, self.count, self.step_m)
        self._composite(view, self.count, self.step_m)

    # ------------------------------------------------------------------ kernels

    @ti.kernel
    def _upload_density(self, values: ti.types.ndarray(dtype=ti.f32, ndim=1)):
        for i in range(values.shape[0]):
            self.density[i] = values[i]

    @ti.kernel
    def _upload_volumes(self, reals: ti.types.ndarray(dtype=ti.f32, ndim=2), ints: ti.types.ndarray(dtype=ti.i32, ndim=2)):
        """Every volume's placement and material in one launch (a `from_numpy` per field would compile
        a kernel for each): `reals` rows are origin xyz, cell, albedo rgb, extinction, active box
        low xyz and high xyz; `ints` rows shape abc, offset, body, block offset."""
        for v in range(reals.shape[0]):
            self.v_origin[v] = ti.Vector([reals[v, 0], reals[v, 1], reals[v, 2]])
            self.v_cell[v] = reals[v, 3]
            self.v_albedo[v] = ti.Vector([reals[v, 4], reals[v, 5], reals[v, 6]])
            self.v_extinction[v] = reals[v, 7]
            self.v_active_low[v] = ti.Vector([reals[v, 8], reals[v, 9], reals[v, 10]])
            self.v_active_high[v] = ti.Vector([reals[v, 11], reals[v, 12], reals[v, 13]])
            self.v_shape[v] = ti.Vector([ints[v, 0], ints[v, 1], ints[v, 2]])
            self.v_offset[v] = ints[v, 3]
            self.v_body[v] = ints[v, 4]
            self.v_block_offset[v] = ints[v, 5]

    @ti.func
    def _flat(self, v, index):
        shape = self.v_shape[v]
        return self.v_offset[v] + (index[0] * shape[1] + index[1]) * shape[2] + index[2]

    @ti.func
    def _cell_centre(self, v, index):
        return self.v_origin[v] + (ti.cast(index, ti.f32) + 0.5) * self.v_cell[v]

    @ti.func
    def _sample(self, v, point, light: ti.template(), k):
        """Trilinear value of volume v at a world point: ``light`` False: the density, 0 outside the
        grid; True: light k's transmittance, 1 outside the grid."""
        shape = self.v_shape[v]
        g = (point - self.v_origin[v]) / self.v_cell[v] - 0.5
        base = ti.cast(ti.floor(g), ti.i32)
        f = g - ti.cast(base, ti.f32)
        value = 0.0
        for dx, dy, dz in ti.static(ti.ndrange(2, 2, 2)):
            index = base + ti.Vector([dx, dy, dz])
            weight = (f[0] if dx else 1.0 - f[0]) * (f[1] if dy else 1.0 - f[1]) * (f[2] if dz else 1.0 - f[2])
            inside = 0 <= index[0] < shape[0] and 0 <= index[1] < shape[1] and 0 <= index[2] < shape[2]
            if ti.static(light):
                corner = 1.0
                if inside:
                    corner = self.light_transmittance[k, self._flat(v, index)]
                value += weight * corner
            else:
                if inside:
                    value += weight * self.density[self._flat(v, index)]
        return value

    @ti.func
    def _support(self, v):
        """The box outside which volume v's trilinear density is 0: half a cell beyond its non-zero
        cells' bounding box (`active_box`; low > high when the volume is empty)."""
        return self.v_active_low[v], self.v_active_high[v]

    @ti.func
    def _slice_sample(self, v, k, slice_base, point, first, second):
        """(light k's transmittance, density) bilinear within one cell-centre slice (``slice_base``:
        the slice's index along its axis, 0 along the others) at a point on it: 1 and 0 outside."""
        shape = self.v_shape[v]
        g = (point - self.v_origin[v]) / self.v_cell[v] - 0.5
        ga, gb = g.dot(ti.cast(first, ti.f32)), g.dot(ti.cast(second, ti.f32))
        a0, b0 = ti.cast(ti.floor(ga), ti.i32), ti.cast(ti.floor(gb), ti.i32)
        fa, fb = ga - a0, gb - b0
        transmittance = 0.0
        density = 0.0
        for da, db in ti.static(ti.ndrange(2, 2)):
            a, b = a0 + da, b0 + db
            weight = (fa if da else 1.0 - fa) * (fb if db else 1.0 - fb)
            if 0 <= a < shape.dot(first) and 0 <= b < shape.dot(second):
                flat = self._flat(v, slice_base + a * first + b * second)
                transmittance += weight * self.light_transmittance[k, flat]
                density += weight * self.density[flat]
            else:
                transmittance += weight
        return transmittance, density

    @ti.func
    def _sweep_cell(self, v, k, s, upstream, axis, first, second, a, b):
        """Light k's transmittance at cell (a, b) of slice s along ``axis`` (the slice ``s + upstream``
        towards the light done already, or outside the grid)."""
        cell = self.v_cell[v]
        index = s * axis + a * first + b * second
        centre = self._cell_centre(v, index)
        to_light = self.light_position[k] - centre
        along = ti.abs(to_light.dot(ti.cast(axis, ti.f32)))
        upstream_point = centre + to_light * (cell / along)
        length = to_light.norm() * cell / along
        upstream_transmittance = 1.0
        upstream_density = 0.0
        if 0 <= s + upstream < self.v_shape[v].dot(axis):
            upstream_transmittance, upstream_density = self._slice_sample(
                v, k, (s + upstream) * axis, upstream_point, first, second)
        tau = self.v_extinction[v] * length * 0.5 * (self.density[self._flat(v, index)] + upstream_density)
        self.light_transmittance[k, self._flat(v, index)] = upstream_transmittance * ti.exp(-tau)

    @ti.kernel
    def _sweep_slice(self, v: ti.i32, k: ti.i32, s: ti.i32, upstream: ti.i32, axis: ti.types.vector(3, ti.i32),
                     first: ti.types.vector(3, ti.i32), second: ti.types.vector(3, ti.i32)):
        """One slice of the sweep, its cells in parallel (one launch per slice: the GPU path)."""
        shape = self.v_shape[v]
        for a, b in ti.ndrange(shape.dot(first), shape.dot(second)):
            self._sweep_cell(v, k, s, upstream, axis, first, second, a, b)

    @ti.kernel
    def _sweep_serial(self, v: ti.i32, k: ti.i32, upstream: ti.i32, axis: ti.types.vector(3, ti.i32),
                      first: ti.types.vector(3, ti.i32), second: ti.types.vector(3, ti.i32)):
        """The whole sweep in one serial launch (the CPU path: a launch per slice costs more there
        than the slice's work). The same arithmetic per cell as `_sweep_slice`."""
        shape = self.v_shape[v]
        n = shape.dot(axis)
        ti.loop_config(serialize=True)
        for i in range(n):
            s = n - 1 - i if upstream > 0 else i
            for a, b in ti.ndrange(shape.dot(first), shape.dot(second)):
                self._sweep_cell(v, k, s, upstream, axis, first, second, a, b)

    @ti.kernel
    def _march_light_grid(self, v: ti.i32, k: ti.i32):
        """Light k's transmittance at every cell centre by marching to the light (one-cell steps)."""
        shape = self.v_shape[v]
        cell = self.v_cell[v]
        kappa = self.v_extinction[v]
        low, high = self._support(v)
        for i, j, l in ti.ndrange(shape[0], shape[1], shape[2]):
            index = ti.Vector([i, j, l])
            centre = self._cell_centre(v, index)
            to_light = self.light_position[k] - centre
            distance = to_light.norm()
            direction = to_light / ti.max(distance, 1e-12)
            _, t_exit = _ray_box(centre, direction, low, high)
            end = ti.min(distance, t_exit)
            steps = ti.cast(ti.ceil(end / cell), ti.i32)
            tau = 0.0
            for step in range(steps):
                t0 = step * cell
                t1 = ti.min(t0 + cell, end)
                tau += kappa * (t1 - t0) * self._sample(v, centre + 0.5 * (t0 + t1) * direction, False, 0)
                if tau > -ti.log(LIGHT_CUTOFF_TRANSMITTANCE):
                    break
            self.light_transmittance[k, self._flat(v, index)] = ti.exp(-tau)

    @ti.kernel
    def _apply_shadow_map(self, v: ti.i32):
        """Multiply light 0's transmittance by the renderer's shadow map at each cell centre."""
        shape = self.v_shape[v]
        for i, j, l in ti.ndrange(shape[0], shape[1], shape[2]):
            index = ti.Vector([i, j, l])
            centre = self._cell_centre(v, index)
            to_light = (self.light_position[0] - centre).normalized()
            visibility = self.renderer._light_visibility(centre, to_light, 1.0)
            self.light_transmittance[0, self._flat(v, index)] *= visibility

    @ti.kernel
    def _fill_blocks(self, v: ti.i32, bx: ti.i32, by: ti.i32, bz: ti.i32):
        """Block (a, b, c) of volume v: the max density of the cells that trilinear stencils with
        lower corner in [B a - 1, B (a + 1) - 1) per axis (B = BLOCK) read; 0 (empty, skipped) where
        it adds less than `EMPTY_BLOCK_OPTICAL_DEPTH` to any ray crossing the block."""
        shape = self.v_shape[v]
        for a, b, c in ti.ndrange(bx, by, bz):
            peak = 0.0
            for i, j, l in ti.ndrange(BLOCK + 1, BLOCK + 1, BLOCK + 1):
                index = ti.Vector([a * BLOCK - 1 + i, b * BLOCK - 1 + j, c * BLOCK - 1 + l])
                if 0 <= index[0] < shape[0] and 0 <= index[1] < shape[1] and 0 <= index[2] < shape[2]:
                    peak = ti.max(peak, self.density[self._flat(v, index)])
            if peak * self.v_extinction[v] * (BLOCK + 1) * ti.sqrt(3.0) * self.v_cell[v] < EMPTY_BLOCK_OPTICAL_DEPTH:
                peak = 0.0
            self.block_max[self.v_block_offset[v] + (a * by + b) * bz + c] = peak

    @ti.kernel
    def _bake_medium(self, v: ti.i32):
        """(rho, rho * albedo * (PHASE_GAIN sum_k E_k T_k + AMBIENT_SKY ambient)) at every cell centre."""
        shape = self.v_shape[v]
        for i, j, l in ti.ndrange(shape[0], shape[1], shape[2]):
            index = ti.Vector([i, j, l])
            flat = self._flat(v, index)
            centre = self._cell_centre(v, index)
            light = ti.Vector([1.0, 1.0, 1.0]) * (AMBIENT_SKY * self.ambient)
            for k in ti.static(range(self.n_lights)):
                to_light = self.light_position[k] - centre
                irradiance = self.light_power[k] / ti.max(to_light.dot(to_light), MIN_LIGHT_DISTANCE_M**2)
                light += PHASE_GAIN * irradiance * self.light_transmittance[k, flat]
            rho = self.density[flat]
            scattered = rho * self.v_albedo[v] * light
            self.medium[flat] = ti.Vector([rho, scattered[0], scattered[1], scattered[2]])

    @ti.func
    def _medium_sample(self, v, point, origin, direction, z):
        """Trilinear (rho, rho * in-scattered rgb) of volume v at the point at camera z ``z`` of a ray,
        and the camera z up to which v is certainly empty along the ray (``z``: not empty here; the
        exit of an empty block, which costs one read; the support's entry ahead; inf once past it)."""
        shape = self.v_shape[v]
        cell = self.v_cell[v]
        g = (point - self.v_origin[v]) / cell - 0.5
        base = ti.cast(ti.floor(g), ti.i32)
        value = ti.Vector([0.0, 0.0, 0.0, 0.0])
        empty_until = z
        if -1 <= base.min() and base[0] < shape[0] and base[1] < shape[1] and base[2] < shape[2]:
            block = (base + 1) // BLOCK
            blocks = shape // BLOCK + 1
            if self.block_max[self.v_block_offset[v] + (block[0] * blocks[1] + block[1]) * blocks[2] + block[2]] > 0.0:
                f = g - ti.cast(base, ti.f32)
                for dx, dy, dz in ti.static(ti.ndrange(2, 2, 2)):
                    index = base + ti.Vector([dx, dy, dz])
                    if 0 <= index.min() and index[0] < shape[0] and index[1] < shape[1] and index[2] < shape[2]:
                        weight = (f[0] if dx else 1.0 - f[0]) * (f[1] if dy else 1.0 - f[1]) * (f[2] if dz else 1.0 - f[2])
                        value += weight * self.medium[self._flat(v, index)]
            else:
                low = self.v_origin[v] + (ti.cast(block * BLOCK, ti.f32) - 0.5) * cell
                _, empty_until = _ray_box(origin, direction, low, low + BLOCK * cell)
                empty_until = ti.max(empty_until, z)
        else:
            low, high = self._support(v)
            enter, leave = _ray_box(origin, direction, low, high)
            if z < enter:
                empty_until = enter
            elif z > leave or enter > leave:
                empty_until = ti.math.inf
        return value, empty_until

    @ti.func
    def _medium(self, origin, direction, z, count):
        """At camera z along a ray: (extinction 1/m, scattered radiance per metre, id of the volume that
        extinguishes most, camera z up to which every volume is certainly empty)."""
        sigma = 0.0
        source = ti.Vector([0.0, 0.0, 0.0])
        body = -1
        strongest = 0.0
        empty_until = ti.math.inf
        point = origin + z * direction
        for v in range(count):
            sample, until = self._medium_sample(v, point, origin, direction, z)
            empty_until = ti.min(empty_until, until)
            if sample[0] > 0.0:
                kappa = self.v_extinction[v]
                extinction = kappa * sample[0]
                sigma += extinction
                source += kappa * ti.Vector([sample[1], sample[2], sample[3]])
                if extinction > strongest:
                    strongest = extinction
                    body = self.v_body[v]
        return sigma, source, body, empty_until

    @ti.func
    def _ray_span(self, origin, direction, count):
        """(enter, exit) camera z of the union of the volumes' supports along a pixel ray (enter >= NEAR_M)."""
        t_enter = ti.math.inf
        t_exit = -ti.math.inf
        for v in range(count):
            low, high = self._support(v)
            a, b = _ray_box(origin, direction, low, high)
            if a <= b:
                t_enter = ti.min(t_enter, a)
                t_exit = ti.max(t_exit, b)
        return ti.max(t_enter, NEAR_M), t_exit

    @ti.kernel
    def _march(self, view: ti.template(), count: ti.i32, step_m: ti.f32):
        """One camera ray per low-resolution pixel: transmittance, radiance, the mask crossing."""
        factor = ti.static(self.factor)
        for ly, lx in self.low_transmittance:
            px = (lx + 0.5) * factor - 0.5
            py = (ly + 0.5) * factor - 0.5
            sx = ti.min(lx * factor + factor // 2, view.width - 1)
            sy = ti.min(ly * factor + factor // 2, view.height - 1)
            origin = view.origin[None]
            direction = view.to_world_direction(view.pixel_ray(px, py))
            t_enter, t_exit = self._ray_span(origin, direction, count)
            end = ti.min(t_exit, self.opaque_depth[sy, sx])
            transmittance = 1.0
            radiance = ti.Vector([0.0, 0.0, 0.0])
            cross = ti.math.inf
            body = -1
            stop = 0.0
            if t_enter < end:
                stop = end
                speed = direction.norm()  # metres per unit of camera z
                dz = step_m / speed
                offset = self.bayer[(ly % 4) * 4 + lx % 4]
                at_surface = self.opaque_depth[sy, sx] < t_exit
                # Samples at t_enter + (i + offset) dz, each for the step of length dz around it: a shifted
                # grid, so the midpoint rule's errors on the density's ramps average out over pixels.
                steps = ti.cast(ti.ceil((end - t_enter) / dz - offset), ti.i32)
                tau = 0.0
                step = 0
                while step < steps:
                    z = t_enter + (step + offset) * dz
                    z0 = z - 0.5 * dz
                    z1 = z + 0.5 * dz
                    if at_surface and step == steps - 1:
                        z1 = end  # the last step ends at the opaque surface
                    next_step = step + 1
                    sigma, source, volume_body, empty_until = self._medium(origin, direction, z, count)
                    if sigma > 0.0:
                        d_tau = sigma * (z1 - z0) * speed
                        if cross == ti.math.inf and tau + d_tau > MASK_OPTICAL_DEPTH:
                            cross = z0 + (MASK_OPTICAL_DEPTH - tau) / (sigma * speed)
                            body = volume_body
                        attenuation = ti.exp(-d_tau)
                        radiance += transmittance * (source / sigma) * (1.0 - attenuation)
                        transmittance *= attenuation
                        tau += d_tau
                    elif empty_until > z:
                        # Every sample before empty_until lies in empty space: go to the first one after it
                        # (the same image as stepping through, at one read per empty block).
                        jump = ti.ceil((ti.min(empty_until, end) - t_enter) / dz - offset)
                        next_step = ti.max(next_step, ti.cast(ti.min(jump, steps * 1.0), ti.i32))
                    if transmittance < EARLY_TERMINATION_TRANSMITTANCE:
                        break
                    step = next_step
            self.low_transmittance[ly, lx] = transmittance
            self.low_radiance[ly, lx] = radiance
            self.low_end[ly, lx] = stop
            self.low_cross[ly, lx] = cross
            self.low_body[ly, lx] = body

    @ti.kernel
    def _composite(self, view: ti.template(), count: ti.i32, step_m: ti.f32):
        """Up-sample (depth-aware bilinear; the identity at full resolution) and composite the smoke
        over the opaque buffers; keep the opaque depth in ``surface_depth``."""
        factor = ti.static(self.factor)
        low_h, low_w = self.low_transmittance.shape[0], self.low_transmittance.shape[1]
        for y, x in self.opaque_depth:
            surface = self.opaque_depth[y, x]
            self.surface_depth[y, x] = surface
            transmittance = 1.0
            radiance = ti.Vector([0.0, 0.0, 0.0])
            cross = ti.math.inf
            body = -1
            if ti.static(factor == 1):
                transmittance = self.low_transmittance[y, x]
                radiance = self.low_radiance[y, x]
                cross = self.low_cross[y, x]
                body = self.low_body[y, x]
            else:
                origin = view.origin[None]
                direction = view.to_world_direction(view.pixel_ray(x, y))
                t_enter, t_exit = self._ray_span(origin, direction, count)
                end = ti.min(t_exit, surface)
                own_end = end if t_enter < end else 0.0
                tolerance = UPSAMPLE_DEPTH_TOLERANCE * own_end + 2.0 * step_m / direction.norm()
                gx = ti.math.clamp((x + 0.5) / factor - 0.5, 0.0, low_w - 1.0)
                gy = ti.math.clamp((y + 0.5) / factor - 0.5, 0.0, low_h - 1.0)
                x0 = ti.min(ti.cast(gx, ti.i32), ti.max(low_w - 2, 0))
                y0 = ti.min(ti.cast(gy, ti.i32), ti.max(low_h - 2, 0))
                fx, fy = gx - x0, gy - y0
                weight_sum = 0.0
                best_weight = -1.0
                nearest_gap = ti.math.inf
                nearest_x, nearest_y = x0, y0
                t_sum = 0.0
                l_sum = ti.Vector([0.0, 0.0, 0.0])
                for dy, dx in ti.static(ti.ndrange(2, 2)):
                    sx, sy = ti.min(x0 + dx, low_w - 1), ti.min(y0 + dy, low_h - 1)
                    weight = (fx if dx else 1.0 - fx) * (fy if dy else 1.0 - fy)
                    gap = ti.abs(self.low_end[sy, sx] - own_end)
                    if gap < nearest_gap:
                        nearest_gap, nearest_x, nearest_y = gap, sx, sy
                    if gap <= tolerance and weight > 0.0:
                        weight_sum += weight
                        t_sum += weight * self.low_transmittance[sy, sx]
                        l_sum += weight * self.low_radiance[sy, sx]
                        if weight > best_weight:
                            best_weight = weight
                            cross = self.low_cross[sy, sx]
                            body = self.low_body[sy, sx]
                if weight_sum > 0.0:
                    transmittance = t_sum / weight_sum
                    radiance = l_sum / weight_sum
                else:
                    transmittance = self.low_transmittance[nearest_y, nearest_x]
                    radiance = self.low_radiance[nearest_y, nearest_x]
                    cross = self.low_cross[nearest_y, nearest_x]
                    body = self.low_body[nearest_y, nearest_x]
            self.opaque_rgb[y, x] = self.opaque_rgb[y, x] * transmittance + radiance
            if cross < surface:
                self.opaque_depth[y, x] = cross
                self.opaque_body[y, x] = body


def active_box(volume: SmokeVolume) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) world corners of the box outside which `volume`'s trilinear density is 0: its
    non-zero cells' bounding box, widened by half a cell (the zero-padded interpolation reaches
    one cell beyond the outer non-zero cell centres). An empty volume gives low > high."""
    density = np.asarray(volume.density)
    origin = np.asarray(volume.origin_m, np.float64)
    low, high = np.ones(3), np.zeros(3)
    occupied = [np.flatnonzero(density.any(axis=tuple(a for a in range(3) if a != axis))) for axis in range(3)]
    if all(len(o) for o in occupied):
        first = np.array([o[0] for o in occupied], np.float64)
        last = np.array([o[-1] for o in occupied], np.float64)
        low, high = origin + (first - 0.5) * volume.cell_m, origin + (last + 1.5) * volume.cell_m
    return low, high


def _sweep_axis(volume: SmokeVolume, light: np.ndarray):
    """(axis, light on the high side) of the slice sweep for one volume and light, or None where the
    light is not at least one cell outside the grid along some axis with a sweep cosine >=
    `MIN_SWEEP_COSINE` at every corner cell."""
    shape = np.asarray(volume.density.shape)
    low = np.asarray(volume.origin_m, np.float64) + 0.5 * volume.cell_m
    high = low + (shape - 1) * volume.cell_m
    corners = np.array([[(low, high)[c][a] for a, c in enumerate(bits)] for bits in np.ndindex(2, 2, 2)])
    to_light = light - corners
    distance = np.linalg.norm(to_light, axis=1)
    best, best_cosine = None, MIN_SWEEP_COSINE
    for axis in range(3):
        if light[axis] >= high[axis] + volume.cell_m:
            side = True
        elif light[axis] <= low[axis] - volume.cell_m:
            side = False
        else:
            continue
        cosine = float(np.min(np.abs(to_light[:, axis]) / np.maximum(distance, 1e-12)))
        if cosine >= best_cosine:
            best, best_cosine = (axis, side), cosine
    return best
