"""On-disk cache of a scene's sampled geometry: particle layouts and collider grids.

Filling a body with particles (the cow's smooth union of ellipsoids) and sampling the colliders'
(and the rigid bodies') signed distance on every grid node are the slowest parts of building a
world, and all depend only on the scene's geometry and the quality preset. Other geometry that is
slow to compute and depends only on the scene uses the same `cached` (the FLIP pool's particles,
the Ship's waterline).

An entry is one ``.npz`` file of numpy arrays, named by a SHA-256 key over everything the
arrays are computed from (for a layout: the particle spacing, every body's shape, material,
colour and labelling / colouring functions and the muscles' parts; for a collider grid: the
colliders and the grid), this package's version and the source of every module in it (so any
code change invalidates the cache). Functions enter the key by their code, defaults and closure
values and by the source of the file that defines them; anything without a faithful
description (an object whose ``repr`` is its address) makes the result uncacheable, and it is
computed every time, as without the cache.

Writes go to a temporary file in the cache folder and are renamed into place (atomic), so
concurrent processes see either no entry or a complete one. An entry that cannot be read, or
whose stored key or arrays do not match, is ignored and rewritten. Failing to write (a read-only
folder) only costs the next process the sampling time.

The folder is ``PHYSGAIA_LAYOUT_CACHE`` if set, else ``physgaia-layouts`` inside
``PHYSGAIA_KERNEL_CACHE`` (next to Taichi's kernel cache) if that is set, else
``$XDG_CACHE_HOME/physgaia-env/layouts`` (``~/.cache/physgaia-env/layouts``).

Size: since every code change keys new entries, old ones would pile up (a reference-preset
collider grid is about 50 MB). After each write the folder is pruned to
``PHYSGAIA_LAYOUT_CACHE_MAX_MB`` (default 1024) by deleting the least recently used entries
(a hit refreshes an entry's modification time); the entry just written is kept. Pruning counts
and deletes only files this module wrote: ``.npz`` files whose stored ``_key`` is their own name
(`is_entry`). Anything else in the folder (a user's own ``.npz`` files, when
``PHYSGAIA_LAYOUT_CACHE`` points at a folder that holds them) is never touched.
"""

from __future__ import annotations

import functools
import hashlib
import inspect
import io
import os
import types
import zipfile
from pathlib import Path
from typing import Callable, Mapping, TypeVar

import numpy as np

from ..atomic import write_atomic
from ..geometry import grid_sdf
from ..runtime import megabytes_setting

#: Bump when the entry format changes.
FORMAT_VERSION = 1
#: Default size cap of the cache folder, in megabytes (see `max_bytes`).
DEFAULT_MAX_MB = 1024
_PACKAGE_ROOT = Path(__file__).resolve().parents[1]
T = TypeVar("T")


class Uncacheable(Exception):
    """An input of the layout has no faithful description, so it cannot key a cache entry."""


def cache_dir() -> Path:
    """The cache folder (see module docstring); not created until the first write."""
    explicit = os.environ.get("PHYSGAIA_LAYOUT_CACHE")
    if explicit:
        return Path(explicit)
    kernels = os.environ.get("PHYSGAIA_KERNEL_CACHE")
    if kernels:
        return Path(kernels) / "physgaia-layouts"
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "physgaia-env" / "layouts"


def max_bytes() -> int:
    """The cache's size cap: ``PHYSGAIA_LAYOUT_CACHE_MAX_MB`` megabytes (default `DEFAULT_MAX_MB`; 0
    keeps only the entry just written)."""
    return megabytes_setting("PHYSGAIA_LAYOUT_CACHE_MAX_MB", DEFAULT_MAX_MB)


@functools.lru_cache(maxsize=None)
def _file_digest(path: str) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


@functools.lru_cache(maxsize=1)
def code_version() -> str:
    """Package version plus a digest of every module's source."""
    from .. import __version__

    digest = hashlib.sha256(f"{FORMAT_VERSION} {__version__}".encode())
    for path in sorted(_PACKAGE_ROOT.rglob("*.py")):
        digest.update(str(path.relative_to(_PACKAGE_ROOT)).encode())
        digest.update(_file_digest(str(path)).encode())
    return digest.hexdigest()


def describe(value) -> str:
    """A text that determines `value`'s behaviour in a layout computation (raises Uncacheable)."""
    if value is None or isinstance(value, (bool, int, float, str, bytes)):
        return repr(value)
    if isinstance(value, np.ndarray):
        return f"array({value.dtype}, {value.shape}, {hashlib.sha256(np.ascontiguousarray(value).tobytes()).hexdigest()})"
    if isinstance(value, (tuple, list)):
        return f"{type(value).__name__}({', '.join(describe(v) for v in value)})"
    if isinstance(value, Mapping):
        return "{" + ", ".join(f"{describe(k)}: {describe(v)}" for k, v in value.items()) + "}"
    if isinstance(value, types.MethodType):
        return f"method({describe(value.__func__)}, {describe(value.__self__)})"
    if isinstance(value, types.FunctionType):
        return _describe_function(value)
    if isinstance(value, types.CodeType):
        return _describe_code(value)
    text = repr(value)
    if " at 0x" in text or " object at " in text:
        raise Uncacheable(f"{type(value).__name__} has no content-based repr")
    return f"{type(value).__module__}.{type(value).__qualname__}:{text}"


def _describe_code(code: types.CodeType) -> str:
    consts = ", ".join(describe(c) for c in code.co_consts)
    name = getattr(code, "co_qualname", code.co_name)  # co_qualname: Python 3.11+
    return f"code({name}, {code.co_code.hex()}, [{consts}], {code.co_names})"


def _describe_function(fn: types.FunctionType) -> str:
    source = inspect.getsourcefile(fn)
    if source is None or not os.path.isfile(source):
        raise Uncacheable(f"function {fn.__qualname__} has no source file")
    cells = tuple(cell.cell_contents for cell in fn.__closure__ or ())
    return (
        f"function({fn.__module__}.{fn.__qualname__}, {_describe_code(fn.__code__)}, "
        f"defaults={describe(fn.__defaults__)}, kwdefaults={describe(fn.__kwdefaults__)}, "
        f"closure={describe(cells)}, file={_file_digest(source)})"
    )


def key_of(parts) -> str | None:
    """Hex key of an entry computed from `parts` (with the code version); None if uncacheable."""
    try:
        text = describe(parts)
    except (Uncacheable, TypeError, OSError):
        return None
    return hashlib.sha256(f"{code_version()}\n{text}".encode()).hexdigest()


def load(key: str) -> dict[str, np.ndarray] | None:
    """The arrays stored under `key`, or None if there is no readable entry with that key."""
    path = cache_dir() / f"{key}.npz"
    try:
        with np.load(path, allow_pickle=False) as entry:
            arrays = {name: entry[name] for name in entry.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile):
        return None
    stored = arrays.pop("_key", None)
    if stored is None or str(stored) != key:
        return None
    try:
        os.utime(path)  # recently used: the last to be pruned
    except OSError:
        pass
    return arrays


def store(key: str, arrays: Mapping[str, np.ndarray]) -> None:
    """Write `arrays` under `key` atomically, then prune the folder to its size cap; an unwritable
    cache folder is silently skipped."""
    folder = cache_dir()
    limit = max_bytes()
    buffer = io.BytesIO()
    np.savez(buffer, _key=np.array(key), **arrays)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        write_atomic(folder / f"{key}.npz", buffer.getvalue())
    except OSError:
        return
    prune(folder, limit, keep=folder / f"{key}.npz")


def is_entry(path: Path) -> bool:
    """True if `path` is a cache entry this module wrote: an NPZ whose ``_key`` array is its file name's stem."""
    try:
        with np.load(path, allow_pickle=False) as entry:
            return "_key" in entry.files and str(entry["_key"]) == path.stem
    except (OSError, ValueError, EOFError, zipfile.BadZipFile):
        return False


def prune(folder: Path, limit_bytes: int, keep: Path | None = None) -> None:
    """Delete the least recently used entries of `folder` until they total at most `limit_bytes`.

    Only cache entries (`is_entry`) are counted and deleted; other files are left alone. `keep`
    is never deleted. Entries another process removes meanwhile, or that cannot be deleted, are
    skipped: a reader that loses an entry just recomputes it.
    """
    entries = []
    for path in folder.glob("*.npz"):
        if not is_entry(path):
            continue
        try:
            info = path.stat()
        except OSError:
            continue
        entries.append((info.st_mtime, info.st_size, path))
    total = sum(size for _, size, _ in entries)
    for _, size, path in sorted(entries, key=lambda entry: entry[0]):
        if total <= limit_bytes:
            break
        if path == keep:
            continue
        try:
            path.unlink()
        except OSError:
            continue
        total -= size


def cached(parts, compute: Callable[[], dict[str, np.ndarray]], accept: Callable[[dict[str, np.ndarray]], T | None]) -> T:
    """``accept(arrays)`` for the entry keyed by `parts`, else for freshly computed (and stored) arrays.

    `accept` turns arrays into the result, or returns None for arrays that are not a valid entry
    (missing, of the wrong dtype or shape), which are then recomputed.
    """
    key = key_of(parts)
    if key is not None:
        arrays = load(key)
        result = None if arrays is None else accept(arrays)
        if result is not None:
            return result
    arrays = compute()
    if key is not None:
        store(key, arrays)
    result = accept(arrays)
    assert result is not None, "freshly computed arrays must be accepted"
    return result


def _float32_arrays(arrays: Mapping[str, np.ndarray], shapes: Mapping[str, tuple[int, ...]]) -> bool:
    """Whether `arrays` are exactly the float32 arrays named in `shapes`, of those shapes."""
    return set(arrays) == set(shapes) and all(arrays[k].dtype == np.float32 and arrays[k].shape == v for k, v in shapes.items())


def collider_fields(colliders, origin: np.ndarray, dx: float, shape: tuple[int, int, int]):
    """Nearest-collider signed distance, normal and friction of `colliders` (objects with `shape`
    and `friction`) on the nodes of a grid (node (0, 0, 0) at `origin`, spacing `dx`); None for
    each without colliders. Every solver that samples colliders on a grid (MPM's grid, the
    cloth's collider grid) calls this, so each grid is sampled once per geometry and cached."""
    colliders = list(colliders)
    if not colliders:
        return None, None, None
    shape = tuple(int(n) for n in shape)
    expected = {"sdf": shape, "normal": shape + (3,), "friction": shape}

    def sample() -> dict[str, np.ndarray]:
        best = np.full(shape, np.inf, np.float32)
        normal = np.zeros(shape + (3,), np.float32)
        friction = np.zeros(shape, np.float32)
        for collider in colliders:  # the nearest collider wins a node
            sdf, nrm = grid_sdf(collider.shape, origin, dx, shape)
            closer = sdf < best
            best[closer] = sdf[closer]
            normal[closer] = nrm[closer]
            friction[closer] = collider.friction
        return {"sdf": best, "normal": normal, "friction": friction}

    def accept(arrays):
        return (arrays["sdf"], arrays["normal"], arrays["friction"]) if _float32_arrays(arrays, expected) else None

    inputs = ("collider_fields", [(c.shape, c.friction) for c in colliders], origin, dx, shape)
    return cached(inputs, sample, accept)


def shape_fields(shape, origin: np.ndarray, dx: float, counts: tuple[int, int, int]):
    """`geometry.grid_sdf` of one `shape` (signed distance and outward normal on the nodes of a grid),
    cached on disk like `collider_fields`: a rigid body's body-frame grid is sampled once per geometry."""
    counts = tuple(int(n) for n in counts)
    expected = {"sdf": counts, "normal": counts + (3,)}

    def sample() -> dict[str, np.ndarray]:
        sdf, normal = grid_sdf(shape, origin, dx, counts)
        return {"sdf": sdf, "normal": normal}

    def accept(arrays):
        return (arrays["sdf"], arrays["normal"]) if _float32_arrays(arrays, expected) else None

    return cached(("shape_fields", shape, np.asarray(origin, np.float64), float(dx), counts), sample, accept)
