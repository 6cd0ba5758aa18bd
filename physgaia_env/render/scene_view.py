"""Draw a `Scene` and a world `Snapshot` through the PhysGaia cameras.

`SceneRenderer` is the bridge between the solver-agnostic scene and the `Renderer`: it turns
colliders into what the renderer draws (the ground half-space into the checkered ground plane,
another half-space into a wall, every other collider into a triangle mesh with its colour and
opacity), assigns body ids (bodies first, in scene order, then colliders) and renders every
requested camera from one snapshot: its particles as sphere splats, its meshes (cloth, posed
rigid bodies; smooth normals, lit on both sides) as opaque triangles, its liquid particles (the
alive `POINT_LIQUID` rows) as one smooth translucent water surface (`liquid.py`; needs
``liquid_particle_spacing_m``), clear or milky by each `Liquid` body's ``turbidity_per_m``, and
its smoke (`Snapshot.volumes`) ray-marched over all that (`smoke.py`; built on the first snapshot
that has volumes, sized from them, so a scene without smoke pays nothing). Depth for pixels
without a surface is reported as 0.

Image kinds: ``rgb``, ``depth`` and ``mask`` (the smoke's where its optical depth exceeds
`smoke.MASK_OPTICAL_DEPTH`), and ``surface_depth``: the depth of the opaque surfaces only
(meshes, planes, particles, liquid; the same as ``depth`` without smoke), against which smoke
tracers' occlusion is decided (`tracks.py`).
"""

from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np

from ..geometry import HalfSpace
from ..scene import Liquid, Scene
from .camera import Camera
from .primitives import GroundPlane, Mesh, WallPlane
from .rasterizer import Renderer
from .smoke import SmokeVolumes, validated_volumes, volume_cells

COLLIDER_MESH_RESOLUTION = 48


class SceneRenderer:
    """One `Renderer` per image size, configured from `scene`'s colliders and lights."""

    def __init__(
        self,
        scene: Scene,
        width: int,
        height: int,
        max_particles: int,
        max_dynamic_triangles: int = 0,
        liquid_particle_spacing_m: float | None = None,
        smoke_downsample: int = 1,
    ):
        """``liquid_particle_spacing_m``: the liquid solver's particle spacing (FLIP: grid dx / 2), which
        sizes the liquid's splats and smoothing; None for scenes without liquid. ``smoke_downsample``:
        the smoke is marched at 1 / this of the image resolution and upsampled (2 for the draft preset,
        1 otherwise)."""
        n_bodies = len(scene.bodies)
        self.body_names = tuple(b.name for b in scene.bodies) + tuple(c.name for c in scene.colliders)
        ground = wall = None
        meshes = []
        for index, collider in enumerate(scene.colliders):
            body_id = n_bodies + index
            shape = collider.shape
            if isinstance(shape, HalfSpace) and np.allclose(shape.normal, (0.0, 1.0, 0.0)) and abs(shape.offset) < 1e-9:
                ground = GroundPlane(body_id, color=collider.color)
            elif isinstance(shape, HalfSpace):
                if wall is not None:
                    raise ValueError(f"scene {scene.name!r}: the renderer draws at most one wall half-space")
                normal = np.asarray(shape.normal)
                wall = WallPlane(normal * shape.offset, normal, body_id, color=collider.color)
            else:
                vertices, faces = shape.mesh(COLLIDER_MESH_RESOLUTION)
                meshes.append(Mesh(vertices, faces, collider.color, body_id, opacity=collider.opacity))
        self.meshes = tuple(meshes)
        triangles = sum(len(m.faces) for m in meshes)
        self.renderer = Renderer(
            width,
            height,
            max_particles=max(max_particles, 1),
            lights=scene.lights,
            background=scene.background,
            ground=ground,
            wall=wall,
            max_mesh_triangles=max(triangles + max_dynamic_triangles, 1),
        )
        self.liquid = None
        if liquid_particle_spacing_m is not None:
            from .liquid import LiquidSurface  # here: a scene without liquid never imports it

            turbidity = [body.turbidity_per_m if isinstance(body, Liquid) else 0.0 for body in scene.bodies]
            self.liquid = LiquidSurface(self.renderer, max(max_particles, 1), liquid_particle_spacing_m, turbidity)
        if isinstance(smoke_downsample, bool) or not isinstance(smoke_downsample, (int, np.integer)) or not 1 <= smoke_downsample <= 16:
            raise ValueError(f"smoke_downsample must be an int in [1, 16] (2 for draft, 1 otherwise), got {smoke_downsample!r}")
        self.smoke_downsample = int(smoke_downsample)
        self.smoke: SmokeVolumes | None = None  # built on the first snapshot with volumes

    def render(self, snapshot, cameras: Mapping[str, Camera], kinds: Sequence[str]) -> dict[str, dict[str, np.ndarray]]:
        """``{kind: {camera: image}}`` for kinds among rgb, depth, mask, surface_depth."""
        out: dict[str, dict[str, np.ndarray]] = {kind: {} for kind in kinds}
        rows = snapshot.splat_rows
        dynamic = tuple(Mesh(m.vertices_m, m.triangles, m.color, m.body_id) for m in snapshot.meshes)
        images = self.renderer.render_views(
            tuple(cameras.values()),
            snapshot.positions_m[rows],
            snapshot.radius_m,
            snapshot.colors[rows],
            snapshot.body_id[rows],
            self.meshes + dynamic,
            liquid=self._uploaded_liquid(snapshot),
            volume=self._uploaded_smoke(snapshot),
        )
        for name, image in zip(cameras, images):
            if "rgb" in out:
                out["rgb"][name] = image["rgb"]
            if "depth" in out:
                depth = image["depth"]
                out["depth"][name] = np.where(np.isfinite(depth), depth, 0.0).astype(np.float32)
            if "mask" in out:
                out["mask"][name] = image["body_id"].astype(np.int32)
            if "surface_depth" in out:
                surface = image.get("surface_depth", image["depth"])
                out["surface_depth"][name] = np.where(np.isfinite(surface), surface, 0.0).astype(np.float32)
        return out

    def _uploaded_smoke(self, snapshot):
        """The `SmokeVolumes` holding this snapshot's volumes (built, or rebuilt larger, as needed), or None."""
        volumes = validated_volumes(snapshot.volumes)
        if not volumes:
            return None
        cells = volume_cells(volumes)
        if self.smoke is None or cells > self.smoke.max_cells or len(volumes) > self.smoke.max_volumes:
            self.smoke = SmokeVolumes(self.renderer, cells, len(volumes), self.smoke_downsample)
        self.smoke.upload(volumes)
        return self.smoke

    def _uploaded_liquid(self, snapshot):
        """The `LiquidSurface` holding this snapshot's alive liquid rows, or None if it has none."""
        rows = snapshot.liquid_rows
        if not len(rows):
            return None
        if self.liquid is None:
            raise ValueError(
                f"the snapshot has {len(rows)} liquid particles but this SceneRenderer was built without "
                "liquid_particle_spacing_m: pass the liquid solver's particle spacing (FLIP: grid dx / 2)"
            )
        self.liquid.upload(snapshot.positions_m[rows], snapshot.colors[rows], snapshot.body_id[rows])
        return self.liquid
