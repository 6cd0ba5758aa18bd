"""Rendering for PhysGaia-Env: cameras, the PhysGaia camera rig, and a headless Taichi renderer.

* :mod:`.camera`: ``Camera`` (OpenCV world-to-camera + K), ``look_at``,
  ``intrinsics_from_fov``, ``CameraRig`` (PhysGaia train/test camera layout).
* :mod:`.primitives`: ``PointLight``, ``GroundPlane``, ``WallPlane``, ``Mesh``.
* :mod:`.rasterizer`: ``Renderer`` (sphere splats, meshes, planes, shadows,
  translucency) on the Taichi CPU or CUDA backend; the caller runs ``ti.init``.
"""

from .camera import CAMERA_CONVENTION, Camera, CameraRig, intrinsics_from_fov, look_at
from .primitives import GroundPlane, Mesh, PointLight, WallPlane
from .rasterizer import Renderer

__all__ = [
    "CAMERA_CONVENTION",
    "Camera",
    "CameraRig",
    "GroundPlane",
    "Mesh",
    "PointLight",
    "Renderer",
    "WallPlane",
    "intrinsics_from_fov",
    "look_at",
]
