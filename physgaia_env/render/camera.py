"""Pinhole cameras and the PhysGaia multi-view camera rig.

What and why
------------
Every PhysGaia scene is observed by a small set of pinhole cameras: moving
*training* cameras on spiral trajectories and two static *test* cameras with a
wide baseline, so that novel-view methods can be trained on some views and
evaluated on others.  This module holds the camera model used by the renderer
and by the dataset writers, and the rig that places the cameras for one scene.

Conventions (fixed for the whole library)
-----------------------------------------
* World frame: right-handed, **y up**, metres.  The ground is the plane y = 0.
* ``Camera.world_to_camera`` is a 4x4 matrix in **OpenCV camera axes**:
  x right, y down, z forward (into the scene).  A world point ``p`` maps to
  camera coordinates ``c = R @ p + t`` with ``[R | t]`` the top three rows.
  ``c[2]`` is the depth in metres; it is positive in front of the camera.
* ``Camera.intrinsics`` is the 3x3 matrix ``K = [[fx, 0, cx], [0, fy, cy],
  [0, 0, 1]]`` in pixels.  Pixel ``(u, v)`` = ``(fx * x / z + cx,
  fy * y / z + cy)``; u grows to the right, v grows downwards, and the centre
  of pixel (row i, column j) is at ``(j + 0.5, i + 0.5)``.  Cameras built
  here use ``fx == fy`` and the principal point ``(W / 2, H / 2)``.
* ``Camera.camera_to_world_opengl`` is the camera-to-world matrix in
  OpenGL/Blender camera axes (x right, y up, camera looking down -z):
  ``inv(world_to_camera) @ diag(1, -1, -1, 1)``.  This is how the PhysGaia
  release stores ``transform_matrix``.
* ``Camera.fov_y_rad`` is the *vertical* field of view.  The PhysGaia release
  stores this value under the (misleading) key ``camera_angle_x``.

Rig geometry
------------
Azimuth is measured about the world y axis through the rig target: a camera
at azimuth ``a`` (degrees) sits at ``target + (r sin a, 0, r cos a)`` in x/z,
at absolute height ``y`` above the ground, and looks at the target.  Azimuth
0 is the +z side of the target.  With ``t = frame / (n_frames - 1)`` in
[0, 1], training camera ``k`` has azimuth ``start_k + azimuth_sweep_deg * t``
and height ``height_m + height_amplitude_m * sin(2 pi t)``; test cameras are
static at ``height_m``.  Layouts, relative to ``facing_azimuth_deg`` F and
with sweep s:

* ``coverage="360"``: training cameras 0, 3, 4, 5 start at F + 0, 90, 180,
  270 degrees (evenly spaced); test cameras 1 and 2 sit in the middle of the
  first two gaps between swept arcs, at F + 45 + s/2 and F + 135 + s/2
  (90 degrees apart).
* ``coverage="180"`` (a wall stands behind the scene, on the side opposite
  F): training cameras 0 and 3 sweep the arcs [F - 5 - s, F - 5] and
  [F + 5, F + 5 + s] of the front half; test cameras 1 and 2 are at F - 60
  and F + 60 (120 degrees apart).

The rig checks that every test camera stays at least
``MIN_TEST_CLEARANCE_DEG`` (10) degrees away, in azimuth, from every
training arc, so a test view never coincides with a training view: the
sweep may be at most 70 degrees for "360" and 45 degrees for "180".

Cost: building the cameras of one frame is a few microseconds of numpy work.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

OPENCV_TO_OPENGL_AXES = np.diag([1.0, -1.0, -1.0, 1.0])
WORLD_UP = (0.0, 1.0, 0.0)
CAMERA_CONVENTION = "opencv_world_to_camera"

TRAINING_IDS = {"360": (0, 3, 4, 5), "180": (0, 3)}
TEST_IDS = (1, 2)
MIN_TEST_CLEARANCE_DEG = 10.0
FRONT_HALF_MARGIN_DEG = 5.0
TEST_AZIMUTHS_180_DEG = (-60.0, 60.0)


def _as_finite_array(value, shape: tuple, name: str) -> np.ndarray:
    array = np.array(value, dtype=np.float64)
    if array.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be finite, got {array}")
    array.setflags(write=False)
    return array


def _check_positive_int(value, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value <= 0:
        raise ValueError(f"{name} must be a positive int, got {value!r}")
    return int(value)


def _check_finite_float(value, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name} must be a real number, got {value!r}")
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return float(value)


def intrinsics_from_fov(fov_y_rad: float, width: int, height: int) -> np.ndarray:
    """Pinhole K with fx = fy from a vertical field of view, principal point (W/2, H/2)."""
    width = _check_positive_int(width, "width")
    height = _check_positive_int(height, "height")
    fov_y_rad = _check_finite_float(fov_y_rad, "fov_y_rad")
    if not 0.0 < fov_y_rad < math.pi:
        raise ValueError(f"fov_y_rad must be in (0, pi), got {fov_y_rad}")
    focal = 0.5 * height / math.tan(0.5 * fov_y_rad)
    return np.array(
        [[focal, 0.0, 0.5 * width], [0.0, focal, 0.5 * height], [0.0, 0.0, 1.0]],
        dtype=np.float64,
    )


def look_at(eye: Sequence[float], target: Sequence[float], up: Sequence[float] = WORLD_UP) -> np.ndarray:
    """World-to-camera 4x4 (OpenCV axes: x right, y down, z forward) looking from eye at target.

    The camera z axis points from ``eye`` to ``target``; its x axis is
    ``forward x up`` (to the right when ``up`` points up in the image), and
    its y axis is ``forward x right`` (downwards in the image).
    """
    eye = _as_finite_array(eye, (3,), "eye")
    target = _as_finite_array(target, (3,), "target")
    up = _as_finite_array(up, (3,), "up")
    forward = target - eye
    distance = np.linalg.norm(forward)
    if distance < 1e-9:
        raise ValueError("look_at: eye and target coincide")
    forward = forward / distance
    right = np.cross(forward, up)
    right_norm = np.linalg.norm(right)
    if right_norm < 1e-9 * max(np.linalg.norm(up), 1.0):
        raise ValueError("look_at: up is zero or parallel to the viewing direction")
    right = right / right_norm
    down = np.cross(forward, right)
    world_to_camera = np.eye(4)
    world_to_camera[:3, :3] = np.stack([right, down, forward])
    world_to_camera[:3, 3] = -world_to_camera[:3, :3] @ eye
    return world_to_camera


@dataclass(frozen=True, eq=False)
class Camera:
    """A pinhole camera: OpenCV world-to-camera extrinsics and a 3x3 K in pixels.

    See the module docstring for the axis conventions.  Arrays are stored as
    read-only float64 copies.
    """

    name: str
    width: int
    height: int
    intrinsics: np.ndarray
    world_to_camera: np.ndarray

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"Camera.name must be a non-empty str, got {self.name!r}")
        object.__setattr__(self, "width", _check_positive_int(self.width, "Camera.width"))
        object.__setattr__(self, "height", _check_positive_int(self.height, "Camera.height"))
        object.__setattr__(self, "intrinsics", self._validated_intrinsics(self.intrinsics))
        object.__setattr__(self, "world_to_camera", self._validated_extrinsics(self.world_to_camera))

    @staticmethod
    def _validated_intrinsics(intrinsics) -> np.ndarray:
        k = _as_finite_array(intrinsics, (3, 3), "Camera.intrinsics")
        if k[0, 0] <= 0 or k[1, 1] <= 0:
            raise ValueError(f"Camera.intrinsics focal lengths must be positive, got fx={k[0, 0]}, fy={k[1, 1]}")
        if not np.allclose(k[2], [0.0, 0.0, 1.0]) or k[1, 0] != 0 or k[0, 1] != 0:
            raise ValueError("Camera.intrinsics must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]")
        return k

    @staticmethod
    def _validated_extrinsics(world_to_camera) -> np.ndarray:
        m = _as_finite_array(world_to_camera, (4, 4), "Camera.world_to_camera")
        if not np.allclose(m[3], [0.0, 0.0, 0.0, 1.0]):
            raise ValueError("Camera.world_to_camera last row must be [0, 0, 0, 1]")
        rotation = m[:3, :3]
        if not np.allclose(rotation @ rotation.T, np.eye(3), atol=1e-6) or np.linalg.det(rotation) <= 0:
            raise ValueError("Camera.world_to_camera rotation must be orthonormal and right-handed")
        return m

    @classmethod
    def from_look_at(
        cls,
        name: str,
        eye: Sequence[float],
        target: Sequence[float],
        fov_y_deg: float,
        width: int,
        height: int,
        up: Sequence[float] = WORLD_UP,
    ) -> "Camera":
        """Camera at ``eye`` looking at ``target`` with vertical fov ``fov_y_deg``."""
        fov_y_deg = _check_finite_float(fov_y_deg, "fov_y_deg")
        return cls(
            name=name,
            width=width,
            height=height,
            intrinsics=intrinsics_from_fov(math.radians(fov_y_deg), width, height),
            world_to_camera=look_at(eye, target, up),
        )

    @property
    def rotation(self) -> np.ndarray:
        """World-to-camera rotation R (3x3, OpenCV axes)."""
        return self.world_to_camera[:3, :3]

    @property
    def translation(self) -> np.ndarray:
        """World-to-camera translation t (3,), so that c = R p + t."""
        return self.world_to_camera[:3, 3]

    @property
    def camera_to_world_opengl(self) -> np.ndarray:
        """Camera-to-world 4x4 in OpenGL/Blender axes (PhysGaia ``transform_matrix``)."""
        return np.linalg.inv(self.world_to_camera) @ OPENCV_TO_OPENGL_AXES

    @property
    def fov_y_rad(self) -> float:
        """Vertical field of view in radians (PhysGaia's ``camera_angle_x``)."""
        return 2.0 * math.atan(0.5 * self.height / self.intrinsics[1, 1])

    @property
    def position(self) -> np.ndarray:
        """Camera centre in world coordinates (3,)."""
        return -self.rotation.T @ self.translation

    def project(self, points) -> tuple[np.ndarray, np.ndarray]:
        """Project world points (N, 3) to pixels.

        Returns ``uv`` (N, 2) in pixels (u right, v down) and ``depth`` (N,),
        the camera z in metres.  ``uv`` is only meaningful where depth > 0.
        """
        points = np.asarray(points, dtype=np.float64)
        if points.ndim != 2 or points.shape[1] != 3:
            raise ValueError(f"points must have shape (N, 3), got {points.shape}")
        camera_points = points @ self.rotation.T + self.translation
        depth = camera_points[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            normalised = camera_points[:, :2] / depth[:, None]
        k = self.intrinsics
        uv = np.stack([k[0, 0] * normalised[:, 0] + k[0, 2], k[1, 1] * normalised[:, 1] + k[1, 2]], axis=1)
        return uv, depth

    def as_dict(self) -> dict:
        """Plain-numpy description for dataset files.

        ``convention`` is ``"opencv_world_to_camera"``: ``world_to_camera``
        maps world points to OpenCV camera axes (x right, y down, z forward);
        ``camera_to_world_opengl`` is the same pose in OpenGL axes (the
        PhysGaia ``transform_matrix``); ``fov_y_rad`` is the vertical fov.
        """
        return {
            "name": self.name,
            "width": self.width,
            "height": self.height,
            "intrinsics": self.intrinsics.copy(),
            "world_to_camera": self.world_to_camera.copy(),
            "camera_to_world_opengl": self.camera_to_world_opengl,
            "fov_y_rad": self.fov_y_rad,
            "convention": CAMERA_CONVENTION,
        }


@dataclass(frozen=True, eq=False)
class CameraRig:
    """The PhysGaia camera rig of one scene (layout in the module docstring).

    Fields: ``target`` (3,) world point every camera looks at; ``radius_m``
    horizontal distance from the target; ``height_m`` absolute camera height
    above the ground (y); ``fov_y_deg`` vertical fov; ``coverage`` "360" or
    "180"; ``azimuth_sweep_deg`` azimuth a training camera travels over the
    episode; ``height_amplitude_m`` amplitude of the training cameras' height
    oscillation (one period per episode); ``facing_azimuth_deg`` reference
    azimuth F (for "180", the side the cameras are on).
    """

    target: np.ndarray
    radius_m: float
    height_m: float
    fov_y_deg: float
    coverage: str = "360"
    azimuth_sweep_deg: float = 40.0
    height_amplitude_m: float = 0.2
    facing_azimuth_deg: float = 0.0
    _arcs: tuple = field(init=False, repr=False)

    def __post_init__(self):
        object.__setattr__(self, "target", _as_finite_array(self.target, (3,), "CameraRig.target"))
        radius = _check_finite_float(self.radius_m, "CameraRig.radius_m")
        if radius <= 0:
            raise ValueError(f"CameraRig.radius_m must be > 0, got {radius}")
        fov = _check_finite_float(self.fov_y_deg, "CameraRig.fov_y_deg")
        if not 0.0 < fov < 180.0:
            raise ValueError(f"CameraRig.fov_y_deg must be in (0, 180), got {fov}")
        if self.coverage not in TRAINING_IDS:
            raise ValueError(f"CameraRig.coverage must be '360' or '180', got {self.coverage!r}")
        amplitude = _check_finite_float(self.height_amplitude_m, "CameraRig.height_amplitude_m")
        if amplitude < 0:
            raise ValueError(f"CameraRig.height_amplitude_m must be >= 0, got {amplitude}")
        height = _check_finite_float(self.height_m, "CameraRig.height_m")
        if height - amplitude <= 0:
            raise ValueError(
                f"CameraRig.height_m ({height}) must exceed height_amplitude_m ({amplitude}) "
                "so cameras stay above the ground"
            )
        _check_finite_float(self.facing_azimuth_deg, "CameraRig.facing_azimuth_deg")
        sweep = _check_finite_float(self.azimuth_sweep_deg, "CameraRig.azimuth_sweep_deg")
        if sweep < 0:
            raise ValueError(f"CameraRig.azimuth_sweep_deg must be >= 0, got {sweep}")
        for name, value in (
            ("radius_m", radius),
            ("height_m", height),
            ("fov_y_deg", fov),
            ("azimuth_sweep_deg", sweep),
            ("height_amplitude_m", amplitude),
            ("facing_azimuth_deg", float(self.facing_azimuth_deg)),
        ):
            object.__setattr__(self, name, value)
        object.__setattr__(self, "_arcs", self._layout(sweep))
        self._check_layout(sweep)

    def _layout(self, sweep: float) -> tuple:
        """(training start azimuths, test azimuths), relative to facing_azimuth_deg."""
        if self.coverage == "360":
            starts = (0.0, 90.0, 180.0, 270.0)
            tests = (45.0 + 0.5 * sweep, 135.0 + 0.5 * sweep)
        else:
            starts = (-FRONT_HALF_MARGIN_DEG - sweep, FRONT_HALF_MARGIN_DEG)
            tests = TEST_AZIMUTHS_180_DEG
        return starts, tests

    def _check_layout(self, sweep: float) -> None:
        starts, tests = self._arcs
        for test in tests:
            for start in starts:
                if _angular_distance_to_arc(test, start, sweep) < MIN_TEST_CLEARANCE_DEG:
                    raise ValueError(
                        f"CameraRig.azimuth_sweep_deg={sweep} brings a training camera within "
                        f"{MIN_TEST_CLEARANCE_DEG} degrees of a test camera (coverage {self.coverage})"
                    )

    @property
    def camera_names(self) -> tuple[str, ...]:
        """Camera names in PhysGaia order: train_0, test_1, test_2, train_3[, train_4, train_5]."""
        train = TRAINING_IDS[self.coverage]
        return (f"train_{train[0]}", *(f"test_{i}" for i in TEST_IDS), *(f"train_{i}" for i in train[1:]))

    def cameras_at(self, frame: int, n_frames: int, width: int, height: int) -> dict[str, Camera]:
        """All cameras of the rig at ``frame`` of an ``n_frames`` episode, in ``camera_names`` order."""
        n_frames = _check_positive_int(n_frames, "n_frames")
        if isinstance(frame, bool) or not isinstance(frame, (int, np.integer)) or not 0 <= frame < n_frames:
            raise ValueError(f"frame must be an int in [0, {n_frames}), got {frame!r}")
        progress = frame / (n_frames - 1) if n_frames > 1 else 0.0
        starts, tests = self._arcs
        poses = {}
        for camera_id, start in zip(TRAINING_IDS[self.coverage], starts):
            azimuth = start + self.azimuth_sweep_deg * progress
            lift = self.height_amplitude_m * math.sin(2.0 * math.pi * progress)
            poses[f"train_{camera_id}"] = (azimuth, self.height_m + lift)
        for camera_id, azimuth in zip(TEST_IDS, tests):
            poses[f"test_{camera_id}"] = (azimuth, self.height_m)
        return {name: self._camera(name, *poses[name], width, height) for name in self.camera_names}

    def _camera(self, name: str, relative_azimuth_deg: float, height_m: float, width: int, height: int) -> Camera:
        azimuth = math.radians(self.facing_azimuth_deg + relative_azimuth_deg)
        eye = (
            self.target[0] + self.radius_m * math.sin(azimuth),
            height_m,
            self.target[2] + self.radius_m * math.cos(azimuth),
        )
        return Camera.from_look_at(name, eye, self.target, self.fov_y_deg, width, height)


def _angular_distance_to_arc(angle_deg: float, arc_start_deg: float, arc_length_deg: float) -> float:
    """Smallest angle (degrees) between ``angle_deg`` and the arc [start, start + length]."""
    offset = (angle_deg - arc_start_deg) % 360.0
    if offset <= arc_length_deg:
        return 0.0
    return min(offset - arc_length_deg, 360.0 - offset)
