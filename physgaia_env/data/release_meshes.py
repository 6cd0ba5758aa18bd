"""Cloth and rigid-body meshes in a release folder: ``meshes/<object>.obj`` and ``meshes/<object>_poses.json``.

The PhysGaia release holds points only (``particles/<object>/particles_frame_XXXX.json``); its
Vellum scenes store cloths and boxes as points too, and so does our export: cloth vertices and
rigid surface points are particle objects like MPM bodies. To re-render them, and to know on
import which points are which, an export of an episode with meshes (schema 1.3) adds per mesh:

- ``meshes/<object>.obj``: Wavefront OBJ, ``v x y z`` and ``f i j k`` (1-based) lines only. A
  cloth's vertices are its positions at release frame 1, vertex k being entry k of every
  ``particles/<object>/particles_frame_XXXX.json`` (frame n's cloth: those entries, these faces).
  A rigid body's are its rest mesh in the body frame (world axes at rest, origin at the rest
  centre of mass).
- ``meshes/<object>_poses.json`` (rigid bodies only): ``{"row": r, "frames": [{"frame": n,
  "position": [x, y, z], "quaternion_wxyz": [w, x, y, z]}, ...]}``: the body's pose per release
  frame, which places the mesh at ``R(q) v + p`` (its surface points are the particle files');
  ``row`` is its row among the episode's rigid bodies.

On import, an object with an OBJ and a poses file is a rigid body (its points are rigid surface
points), one with an OBJ alone a cloth (its points, contiguous rows, are the OBJ's vertices in
order), any other a particle object. Files are written inside the export's temporary folder,
which is renamed into place as a whole.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..snapshot import POINT_CLOTH_VERTEX, POINT_PARTICLE, POINT_RIGID_SURFACE
from .episode import Episode
from .release_extras import ReleaseFormatError, read_json
from .writer import MeshRecord

FOLDER = "meshes"
POSES_SUFFIX = "_poses.json"


# ---------------------------------------------------------------------------------- OBJ
def write_obj(path: Path, vertices: np.ndarray, triangles: np.ndarray, comment: str) -> None:
    """A minimal OBJ: a comment line, vertices with float32-exact digits, 1-based triangles."""
    lines = [f"# {comment}"]
    lines += [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in np.asarray(vertices, np.float32).tolist()]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in np.asarray(triangles, np.int64).tolist()]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


def read_obj(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (V, 3) float32, triangles (F, 3) int32, 0-based) of an OBJ of triangles; other records are skipped."""
    vertices, triangles = [], []
    try:
        for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            fields = line.split()
            if fields[:1] == ["v"]:
                vertices.append([float(value) for value in fields[1:4]])
            elif fields[:1] == ["f"]:
                if len(fields) != 4:
                    raise ValueError(f"line {number}: faces must be triangles, got {len(fields) - 1} corners")
                triangles.append([int(corner.split("/")[0]) - 1 for corner in fields[1:]])
    except (OSError, UnicodeDecodeError, ValueError) as error:
        raise ReleaseFormatError(f"{path}: not a readable OBJ triangle mesh ({error})") from None
    vertices = np.array(vertices, np.float32).reshape(-1, 3)
    triangles = np.array(triangles, np.int64).reshape(-1, 3)
    if not len(triangles) or triangles.min() < 0 or triangles.max() >= len(vertices):
        raise ReleaseFormatError(f"{path}: needs triangles (f lines) indexing its {len(vertices)} vertices (1-based)")
    return vertices, triangles.astype(np.int32)


# ---------------------------------------------------------------------------------- export
def export_meshes(episode: Episode, folder: Path) -> None:
    """Write the OBJ (and, for rigid bodies, the poses) of every mesh of `episode` into `folder`/meshes."""
    if not episode.meshes:
        return
    (folder / FOLDER).mkdir()
    rigid_rows = episode.rigid_body_ids.tolist()
    for name, mesh in episode.meshes.items():
        body = episode.body_names.index(name)
        if mesh.point_rows is not None:
            start, stop = mesh.point_rows
            if not np.array_equal(np.flatnonzero(episode.body_id == body), np.arange(start, stop)):
                raise ReleaseFormatError(
                    f"{episode.path}: cloth {name!r} has points outside its mesh rows {start}..{stop - 1}, so its particle "
                    "file entries would not be the OBJ's vertices"
                )
            comment = f"cloth {name}: vertex k is entry k of particles/{name}/particles_frame_XXXX.json (here: release frame 1)"
            write_obj(folder / FOLDER / f"{name}.obj", episode.positions(0)[start:stop], mesh.triangles, comment)
            continue
        row = rigid_rows.index(body)
        poses = episode.rigid_poses()[:, row].astype(np.float64)
        comment = f"rigid body {name} in its body frame; at release frame n it is at R(q) v + p, q and p from {name}{POSES_SUFFIX}"
        write_obj(folder / FOLDER / f"{name}.obj", mesh.body_vertices, mesh.triangles, comment)
        frames = [{"frame": t + 1, "position": pose[:3].tolist(), "quaternion_wxyz": pose[3:].tolist()} for t, pose in enumerate(poses)]
        (folder / FOLDER / f"{name}{POSES_SUFFIX}").write_text(json.dumps({"row": row, "frames": frames}), encoding="utf-8")


# ---------------------------------------------------------------------------------- import
@dataclass(frozen=True)
class ReleaseMeshes:
    """What ``meshes/`` says about the imported objects: kinds, meshes and rigid poses."""

    kinds: np.ndarray  # (objects,) uint8 point kind of each object's points
    meshes: dict[str, MeshRecord]  # by object name
    rigid_objects: tuple[int, ...]  # object indices of the rigid bodies, in row order
    rigid_poses: np.ndarray  # (T, R, 7)

    @property
    def present(self) -> bool:
        return bool(self.meshes)


def read_meshes(folder: Path, names: list[str], rows: list[np.ndarray], frame_numbers: list[int]) -> ReleaseMeshes:
    """Read ``folder/meshes`` for the objects `names`, whose points are the imported `rows` (per object)."""
    kinds = np.full(len(names), POINT_PARTICLE, np.uint8)
    meshes, rigid = {}, []
    root = folder / FOLDER
    files = sorted(root.glob("*.obj")) if root.is_dir() else []
    for path in files:
        name = path.stem
        if name not in names:
            raise ReleaseFormatError(f"{path}: mesh of {name!r}, which has no particles/{name} folder (objects: {names})")
        o = names.index(name)
        vertices, triangles = read_obj(path)
        poses_path = root / f"{name}{POSES_SUFFIX}"
        if poses_path.is_file():
            kinds[o] = POINT_RIGID_SURFACE
            row, poses = _read_poses(poses_path, frame_numbers)
            meshes[name] = MeshRecord(triangles, body_vertices=vertices)
            rigid.append((row, o, poses))
            continue
        kinds[o] = POINT_CLOTH_VERTEX
        mine = rows[o]
        if len(mine) != len(vertices):
            raise ReleaseFormatError(f"{path}: a cloth of {len(vertices)} vertices, but particles/{name} holds {len(mine)} points")
        if not np.array_equal(mine, mine[0] + np.arange(len(mine))):
            raise ReleaseFormatError(f"{path}: the cloth's points in particles/{name} must all be present from the first frame")
        meshes[name] = MeshRecord(triangles, point_rows=(int(mine[0]), int(mine[0]) + len(mine)))
    rigid.sort(key=lambda item: (item[0], item[1]))
    poses = np.stack([p for _, _, p in rigid], axis=1) if rigid else np.zeros((len(frame_numbers), 0, 7), np.float32)
    return ReleaseMeshes(kinds, meshes, tuple(o for _, o, _ in rigid), poses)


def _read_poses(path: Path, frame_numbers: list[int]) -> tuple[int, np.ndarray]:
    content = read_json(path)
    try:
        row = int(content.get("row", 0))
        by_frame = {int(entry["frame"]): list(entry["position"]) + list(entry["quaternion_wxyz"]) for entry in content["frames"]}
        poses = np.array([by_frame[number] for number in frame_numbers], np.float32)
    except (AttributeError, KeyError, TypeError, ValueError) as error:
        raise ReleaseFormatError(
            f"{path}: needs \"frames\": [{{\"frame\": n, \"position\": [x, y, z], \"quaternion_wxyz\": [w, x, y, z]}}] "
            f"for every frame {frame_numbers[0]}..{frame_numbers[-1]} ({type(error).__name__}: {error})"
        ) from None
    if poses.shape != (len(frame_numbers), 7):
        raise ReleaseFormatError(f"{path}: each pose needs 3 position and 4 quaternion numbers, got shape {poses.shape}")
    return row, poses
