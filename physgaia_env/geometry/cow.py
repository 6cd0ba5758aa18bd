"""A procedural cow for the PhysGaia "elastic cow" scenes.

The cow is a smooth union of ellipsoids and capsules: a barrel body, neck,
head with a muzzle, two ears, two short horns, four legs with slight knees
(front) and hocks (back), an udder with teats and a tufted tail. It stands on
y = 0 facing +x, about 1 m long, 0.75 m tall (horn tips) and 0.3 m wide at
``scale = 1``. Its left side is -z (x forward, y up, z to its right).

Besides the shape it names its parts, so that particles can be labelled per
part (the solver drives each leg's "muscle" separately), and it colours
points like a Holstein: white with smooth black patches, pink muzzle and
udder, ivory horns, dark hooves.
"""

from __future__ import annotations

from dataclasses import dataclass
from types import MappingProxyType
from typing import Mapping

import numpy as np

from physgaia_env.geometry.rotation import rotation_from_euler_deg
from physgaia_env.geometry.shapes import Capsule, Ellipsoid, Shape, Transformed, Union

BLEND_M = 0.04  # fillet radius between parts at scale 1
LIMB_BLEND_M = 0.02  # fillet radius inside a multi-piece part (knee, teats, tail tuft)
HOOF_HEIGHT_M = 0.06  # leg points below this height (scale 1) are hoof-coloured
PATCH_WAVELENGTH_M = 0.3  # typical patch spacing at scale 1
PATCH_THRESHOLD = 0.35  # noise level above which the coat is black (about a third of the coat)

WHITE = (0.94, 0.93, 0.90)
BLACK = (0.07, 0.07, 0.07)
PINK = (0.92, 0.62, 0.62)
IVORY = (0.86, 0.80, 0.64)
HOOF = (0.15, 0.12, 0.10)


def _ellipsoid(centre, radii, rotation=None) -> Shape:
    return Transformed(Ellipsoid(radii), centre, np.eye(3) if rotation is None else rotation)


def _leg(hip_x: float, side_z: float, joint_dx: float, hoof_dx: float) -> Shape:
    """Upper leg from the hip to a knee/hock displaced by ``joint_dx``, lower leg down to the ground."""
    hip, joint = (hip_x, 0.46, side_z), (hip_x + joint_dx, 0.23, side_z)
    hoof_radius = 0.05
    hoof = (hip_x + hoof_dx, hoof_radius, side_z)  # the sphere around the hoof end touches y = 0
    return Union(Capsule(hip, joint, 0.062), Capsule(joint, hoof, hoof_radius), blend=LIMB_BLEND_M)


def _cow_parts() -> dict[str, Shape]:
    """Parts at scale 1 (metres), in label order."""
    teat_offsets = [(dx, dz) for dx in (-0.025, 0.025) for dz in (-0.025, 0.025)]
    teats = [Capsule((-0.10 + dx, 0.33, dz), (-0.10 + dx, 0.29, dz), 0.011) for dx, dz in teat_offsets]
    return {
        "body": _ellipsoid((0.0, 0.52, 0.0), (0.34, 0.165, 0.148)),
        "neck": Capsule((0.24, 0.55, 0.0), (0.35, 0.60, 0.0), 0.08),
        "head": _ellipsoid((0.43, 0.58, 0.0), (0.115, 0.062, 0.066), rotation_from_euler_deg(z_deg=-48.0)),
        "muzzle": _ellipsoid((0.505, 0.495, 0.0), (0.05, 0.045, 0.058), rotation_from_euler_deg(z_deg=-30.0)),
        "ear_left": _ellipsoid((0.375, 0.64, -0.09), (0.018, 0.024, 0.052), rotation_from_euler_deg(x_deg=-15.0)),
        "ear_right": _ellipsoid((0.375, 0.64, 0.09), (0.018, 0.024, 0.052), rotation_from_euler_deg(x_deg=15.0)),
        "horn_left": Capsule((0.385, 0.66, -0.04), (0.395, 0.735, -0.075), 0.012),
        "horn_right": Capsule((0.385, 0.66, 0.04), (0.395, 0.735, 0.075), 0.012),
        "leg_front_left": _leg(0.22, -0.085, 0.015, 0.005),
        "leg_front_right": _leg(0.22, 0.085, 0.015, 0.005),
        "leg_back_left": _leg(-0.22, -0.085, -0.035, -0.01),
        "leg_back_right": _leg(-0.22, 0.085, -0.035, -0.01),
        "udder": Union(_ellipsoid((-0.10, 0.37, 0.0), (0.07, 0.05, 0.065)), *teats, blend=LIMB_BLEND_M * 0.5),
        "tail": Union(
            Capsule((-0.33, 0.62, 0.0), (-0.39, 0.32, 0.0), 0.016),
            _ellipsoid((-0.393, 0.28, 0.0), (0.025, 0.05, 0.025)),
            blend=LIMB_BLEND_M,
        ),
    }


def _scaled(shape: Shape, scale: float) -> Shape:
    """``shape`` uniformly scaled about the origin (rebuilt with scaled dimensions, so sdfs stay exact)."""
    if isinstance(shape, Ellipsoid):
        return Ellipsoid(tuple(scale * r for r in shape.radii))
    if isinstance(shape, Capsule):
        return Capsule(tuple(scale * v for v in shape.a), tuple(scale * v for v in shape.b), scale * shape.radius)
    if isinstance(shape, Transformed):
        return Transformed(_scaled(shape.shape, scale), tuple(scale * v for v in shape.translation), shape.rotation)
    if isinstance(shape, Union):
        return Union(*(_scaled(s, scale) for s in shape.shapes), blend=scale * shape.blend)
    raise TypeError(f"cannot scale {type(shape).__name__}")


@dataclass(frozen=True, eq=False)
class Cow:
    """A procedural cow: its ``shape``, named ``parts`` and per-point labels and colours.

    Build it with ``make_cow``. ``parts`` maps part name to its Shape in world
    coordinates (read-only); ``shape`` is their smooth union.
    """

    parts: Mapping[str, Shape]
    shape: Shape
    scale: float
    patch_seed: int

    @property
    def part_names(self) -> tuple[str, ...]:
        """Part names in label order: ``label`` returns indices into this tuple."""
        return tuple(self.parts)

    def label(self, points) -> np.ndarray:
        """Index (N,) int32 into ``part_names`` of the part nearest each point (argmin of part sdfs)."""
        distances = np.stack([part.sdf(points) for part in self.parts.values()])
        return np.argmin(distances, axis=0).astype(np.int32)

    def _patch_noise(self, points: np.ndarray) -> np.ndarray:
        """Smooth deterministic noise in about [-1, 1]: a sum of plane waves with seeded directions."""
        rng = np.random.default_rng(self.patch_seed)
        n_waves = 7
        directions = rng.normal(size=(n_waves, 3))
        directions /= np.linalg.norm(directions, axis=1, keepdims=True)
        wavelengths = PATCH_WAVELENGTH_M * rng.uniform(0.7, 1.3, n_waves)
        phases = rng.uniform(0.0, 2 * np.pi, n_waves)
        k = 2 * np.pi * directions / wavelengths[:, None]
        unit = np.asarray(points, dtype=np.float64) / self.scale
        return np.sin(unit @ k.T + phases).sum(axis=1) / np.sqrt(n_waves / 2.0)

    def color(self, points) -> np.ndarray:
        """Holstein colouring: (N,3) float32 linear RGB in [0, 1] for each point.

        White coat with black patches from ``_patch_noise`` (deterministic for
        ``patch_seed``), pink muzzle and udder, ivory horns, dark hooves.
        """
        points = np.asarray(points, dtype=np.float64)
        labels = self.label(points)
        names = np.array(self.part_names)[labels]
        colors = np.where((self._patch_noise(points) > PATCH_THRESHOLD)[:, None], BLACK, WHITE)
        colors[np.isin(names, ["muzzle", "udder"])] = PINK
        colors[np.char.startswith(names, "horn")] = IVORY
        hoof = np.char.startswith(names, "leg") & (points[:, 1] < HOOF_HEIGHT_M * self.scale)
        colors[hoof] = HOOF
        return colors.astype(np.float32)


def make_cow(scale: float = 1.0, patch_seed: int = 0) -> Cow:
    """The procedural cow, ``scale`` times its 1 m length, standing on y = 0 facing +x.

    ``patch_seed`` picks the black-patch pattern of ``Cow.color``; geometry does not depend on it.
    """
    scale = float(scale)
    if not np.isfinite(scale) or scale <= 0.0:
        raise ValueError(f"make_cow: scale must be a finite number > 0, got {scale!r}")
    parts = {name: _scaled(part, scale) for name, part in _cow_parts().items()}
    shape = Union(*parts.values(), blend=BLEND_M * scale)
    return Cow(parts=MappingProxyType(parts), shape=shape, scale=scale, patch_seed=int(patch_seed))
