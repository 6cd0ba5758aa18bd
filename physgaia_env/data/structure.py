"""Cheap structural checks of an open episode file: required fields present, shapes as declared.

Both `Episode` (on every open, unless told not to verify) and `validate` use these: they read
attributes and dataset shapes only, never data, so they cost the same for a 10 MB and a 10 GB
file. They catch what a reader would otherwise trip over deep inside h5py or numpy: a missing
dataset, a positions dataset shorter than ``n_frames`` (which would yield empty windows), a
camera whose intrinsics have another length than its poses.
"""

from __future__ import annotations

import h5py

from . import schema


def expand(handle: h5py.File, path: str) -> list[str]:
    """Concrete paths of a schema path: placeholders range over the existing group members."""
    head, at, attribute = path.partition("@")
    prefixes = ["/"]
    for part in filter(None, head.split("/")):
        expanded = []
        for prefix in prefixes:
            base = prefix.rstrip("/")
            if part.startswith("{"):
                group = handle.get(prefix)
                if isinstance(group, h5py.Group):
                    expanded += [f"{base}/{child}" for child in group]
            else:
                expanded.append(f"{base}/{part}")
        prefixes = expanded
    return [prefix + at + attribute for prefix in prefixes]


def _exists(handle: h5py.File, path: str) -> bool:
    head, _, attribute = path.partition("@")
    head = head or "/"
    if head not in handle:
        return False
    return attribute in handle[head].attrs if attribute else True


def missing_required(handle: h5py.File) -> list[str]:
    """One message per required attribute or dataset that is absent (and for a file without cameras)."""
    problems = []
    if not (isinstance(handle.get("cameras"), h5py.Group) and len(handle["cameras"])):
        problems.append("no cameras: /cameras must hold at least one camera")
    for entry in schema.FIELDS:
        if not entry.required:
            continue
        for path in expand(handle, entry.path):
            if not _exists(handle, path):
                problems.append(f"missing required {'attribute' if entry.is_attribute else 'dataset'} {path}")
    return problems


def shape_problem(handle: h5py.File, path: str, dataset: h5py.Dataset, entry: schema.Field) -> str | None:
    """A message if `dataset`'s shape differs from the one `entry` declares for this file, else None."""
    attrs = handle.attrs
    n_frames = int(attrs.get("n_frames", -1))
    sizes = {"T": n_frames, "S": n_frames - 1, "N": int(attrs.get("n_particles", -1))}
    if path.startswith("/images/"):
        camera = handle.get(f"cameras/{path.rsplit('/', 1)[1]}")
        if camera is None:
            return f"dataset {path}: images of a camera without a pose under /cameras"
        sizes.update(H=int(camera.attrs.get("height", -1)), W=int(camera.attrs.get("width", -1)))
    if path == "/actions":
        sizes["A"] = len(attrs.get("action_labels", ()))
    if path.startswith("/tracks/"):
        ids = handle.get(path.rsplit("/", 1)[0] + "/ids")
        if ids is None:
            return f"dataset {path}: tracks of a camera without /ids"
        sizes["Q"] = len(ids)
    expected = list(entry.shape)
    actual = dataset.shape
    if expected[-1:] == ["..."]:
        expected = expected[:-1]
        actual = actual[: len(expected)]

    def differs(size: int, symbol) -> bool:
        if isinstance(symbol, int):
            return size != symbol
        return symbol in sizes and size != sizes[symbol]  # V, F and K may take any size

    if len(actual) != len(expected) or any(differs(a, e) for a, e in zip(actual, expected)):
        return f"dataset {path} has shape {dataset.shape}, expected {tuple(expected)} with {sizes}"
    return None


def structure_problems(handle: h5py.File) -> list[str]:
    """Missing required fields, then every schema dataset whose shape disagrees with the metadata."""
    problems = missing_required(handle)
    datasets: list[tuple[str, h5py.Dataset]] = []
    handle.visititems(lambda name, obj: datasets.append(("/" + name, obj)) if isinstance(obj, h5py.Dataset) else None)
    for path, dataset in datasets:
        entry = schema.field_for(path)
        if entry is not None and not entry.is_attribute:
            problem = shape_problem(handle, path, dataset, entry)
            if problem:
                problems.append(problem)
    return problems
