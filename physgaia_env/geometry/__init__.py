"""Geometry for PhysGaia-Env scenes: signed-distance shapes, the procedural cow and statue, and sampling.

Pure numpy (no taichi). World convention: right-handed, y up, metres, ground
at y = 0.

* ``shapes``: analytic signed-distance primitives (``Sphere``, ``Ellipsoid``,
  ``Box``, ``Cylinder``, ``Capsule``, ``Torus``, ``Lathe``, ``HalfSpace``,
  ``BowlShell``) and their combinations (``Union``, smooth with ``blend``,
  and ``CulledUnion`` for many parts; ``Intersection``; ``Difference``;
  ``Transformed`` to place a shape in the world), each with ``sdf``,
  ``bounds`` and ``mesh``; ``sdf_mesh`` meshes any shape by marching cubes.
* ``rotation``: rotation matrices from Euler angles, quaternions, directions.
* ``cow``: ``make_cow``, a recognisable procedural cow with named parts,
  per-point part labels (for per-part muscle actuation) and Holstein colours.
* ``statue``: ``Statue``, a procedural winged statue raising a torch on a
  plinth (the Lucy scene's static collider), with a fast culled sdf.
* ``ship``: ``ship.ship()`` builds a small steamboat (a ``Ship``: a convex
  ``ShipHull`` and its superstructure) with its volume and Archimedes
  waterline. (The builders keep their modules' names, so they are imported
  from their modules, not from this package.)
* ``hanok``: ``hanok.hanok()`` builds a Korean house (a ``Hanok`` of named
  parts, with a curved, tiled ``HanokRoof``), a static collider.
* ``fountain``: ``fountain.fountain()`` builds a tiered fountain (basin,
  pedestal, overflowing upper bowl, finial) and its nozzle's place.
* ``sampling``: ``sample_volume`` (jittered-lattice particles inside a shape)
  and ``grid_sdf`` (a collider's sdf and normals on the MPM grid).
"""

from physgaia_env.geometry.cow import Cow, make_cow
from physgaia_env.geometry.rotation import rotation_between, rotation_from_euler_deg, rotation_from_quaternion
from physgaia_env.geometry.sampling import grid_sdf, sample_volume
from physgaia_env.geometry.shapes import (
    BowlShell,
    Box,
    Capsule,
    CulledUnion,
    Cylinder,
    Difference,
    Ellipsoid,
    HalfSpace,
    Intersection,
    Lathe,
    Shape,
    Sphere,
    Torus,
    Transformed,
    Union,
    sdf_mesh,
)
from physgaia_env.geometry.hanok import Hanok, HanokRoof
from physgaia_env.geometry.ship import Ship, ShipHull
from physgaia_env.geometry.statue import Statue

__all__ = [
    "BowlShell",
    "Box",
    "Capsule",
    "Cow",
    "CulledUnion",
    "Cylinder",
    "Difference",
    "Ellipsoid",
    "HalfSpace",
    "Hanok",
    "HanokRoof",
    "Intersection",
    "Lathe",
    "Shape",
    "Ship",
    "ShipHull",
    "Sphere",
    "Statue",
    "Torus",
    "Transformed",
    "Union",
    "grid_sdf",
    "make_cow",
    "rotation_between",
    "rotation_from_euler_deg",
    "rotation_from_quaternion",
    "sample_volume",
    "sdf_mesh",
]
