"""Prediction files that ``physgaia evaluate`` scores: one layout, as NPZ or as HDF5.

Forecast (``.npz`` or ``.h5`` / ``.hdf5``)::

    positions       (H, M, 3) float, metres, world frame: the protocol's H scored frames, in order
    scored_frames   (H,) int, optional: episode frame indices; must equal the protocol's if present
    model           str, optional: the model's name (HDF5: a root attribute)
    protocol        str, optional: the protocol id; must equal the one evaluated if present (HDF5: attribute)

Parameters::

    params/<material>/<parameter>   scalar float, in the parameter's unit (e.g. params/jelly/youngs_modulus_pa)
    model                           str, optional

In an NPZ file the keys are the paths above (``np.savez(f, **{"params/jelly/poissons_ratio": 0.4})``);
in HDF5 they are datasets (groups ``params/<material>``). The writers below produce both.

Reading is defensive, because a prediction file comes from outside: before any array data is read,
each member's declared shape and dtype (the ``.npy`` header inside the NPZ zip, or the HDF5 dataset's
metadata) is checked against this layout and, for a forecast scored against a ground truth, against
that ground truth (``frames`` scored frames, at most :func:`max_forecast_points` points). Members
that are not plain ``.npy`` arrays (a pickle, say), object arrays, unknown members and zip entries
whose sizes contradict their headers or their compression are refused. So a zip bomb, a header
claiming terabytes or a pickled object is a :class:`PredictionFileError` naming the file, the member
and what was expected, never a memory exhaustion or code run from the file.
"""

from __future__ import annotations

import io
import math
import os
import zipfile
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.lib import format as npy_format

from physgaia_env.atomic import write_atomic

HDF5_SUFFIXES = (".h5", ".hdf5")
NPZ_SUFFIXES = (".npz",)

MAX_POINTS_PER_PARTICLE = 8
"""A forecast may hold up to this many points per ground-truth particle (a 4DGS model densifies)..."""
MIN_POINT_LIMIT = 1_000_000
"""...and at least this many whatever the particle count (about 0.6 GB of float32 over 48 frames)."""

_MAX_STRING_BYTES = 4096  # model names and protocol ids
_MAX_FRAMES = 100_000  # scored_frames entries (55 minutes at 30 fps), checked before the ground truth is known
_MAX_MEMBERS = 10_000  # members of one file
_DEFLATE_MAX_RATIO = 1032  # deflate cannot expand data by more than this factor
_ZIP_METHODS = {zipfile.ZIP_STORED: "stored", zipfile.ZIP_DEFLATED: "deflated"}
_STRING_KEYS = ("model", "protocol")
_FORECAST_KEYS = ("positions", "scored_frames", *_STRING_KEYS)


class PredictionFileError(ValueError):
    """A prediction file is missing, unreadable, hostile or not in the documented layout."""


def max_forecast_points(n_particles: int) -> int:
    """Most points a forecast may hold against a ground truth of ``n_particles`` particles."""
    return max(MAX_POINTS_PER_PARTICLE * int(n_particles), MIN_POINT_LIMIT)


def _format(path: Path) -> str:
    suffix = path.suffix.lower()
    if suffix in NPZ_SUFFIXES:
        return "npz"
    if suffix in HDF5_SUFFIXES:
        return "hdf5"
    raise PredictionFileError(f"{path}: unknown prediction file type {suffix!r}; use .npz, .h5 or .hdf5")


@dataclass(frozen=True)
class _Declared:
    """Shape and dtype a member declares, known before any of its data is read."""

    shape: tuple[int, ...]
    dtype: np.dtype

    @property
    def nbytes(self) -> int:
        return math.prod(self.shape) * self.dtype.itemsize

    def __str__(self) -> str:
        return f"shape {self.shape} dtype {self.dtype}"


class _Members:
    """The arrays of one prediction file, by key path: declared first, read on request.

    Opening checks what holds whatever the layout: members are plain (non-object) arrays whose
    sizes agree with their headers. :meth:`read` then reads one member's data.
    """

    def __init__(self, path: Path):
        self.path = path
        self.kind = _format(path)
        if not path.is_file():
            raise PredictionFileError(f"{path}: no such prediction file")
        self._zip = self._h5 = None
        try:
            if self.kind == "npz":
                self._zip = zipfile.ZipFile(path)
                self.declared, self._infos = self._npz_declared()
            else:
                import h5py

                self._h5 = h5py.File(path, "r")
                self.declared = self._hdf5_declared()
        except PredictionFileError:
            self.close()
            raise
        except (OSError, zipfile.BadZipFile, ValueError, EOFError) as error:
            self.close()
            raise self._unreadable(error) from None

    def __enter__(self) -> "_Members":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        for handle in (self._zip, self._h5):
            if handle is not None:
                handle.close()

    def _unreadable(self, error: Exception) -> PredictionFileError:
        return PredictionFileError(f"{self.path}: cannot read it as {self.kind.upper()} ({error}); is the file complete?")

    def error(self, key: str, problem: str) -> PredictionFileError:
        """An error naming the file and the member."""
        return PredictionFileError(f"{self.path}: member {key!r} {problem}")

    def _npz_declared(self) -> tuple[dict[str, _Declared], dict[str, zipfile.ZipInfo]]:
        infos = self._zip.infolist()
        if len(infos) > _MAX_MEMBERS:
            raise PredictionFileError(f"{self.path}: {len(infos)} members; a prediction file holds at most {_MAX_MEMBERS}")
        declared_by_key, by_key = {}, {}
        for info in infos:
            name = info.filename
            if not name.endswith(".npy"):
                raise self.error(name, "is not an .npy array; write prediction files with np.savez, "
                                       "np.savez_compressed or physgaia_env.tasks.prediction_files")
            key = name[: -len(".npy")]
            if key in by_key:
                raise self.error(key, "appears twice in the zip; a damaged or hand-made file")
            method = _ZIP_METHODS.get(info.compress_type)
            if method is None:
                raise self.error(key, f"uses zip compression method {info.compress_type}; expected stored or deflated "
                                      "(what np.savez and np.savez_compressed write)")
            if (method == "stored" and info.compress_size != info.file_size) or (
                method == "deflated" and info.file_size > _DEFLATE_MAX_RATIO * info.compress_size + 1024
            ):
                raise self.error(key, f"claims {info.file_size} bytes from {info.compress_size} {method} bytes, which "
                                      f"{method} data cannot give: the zip directory is damaged or forged")
            with self._zip.open(info) as stream:
                declared = self._npy_header(key, stream)
                header_bytes = stream.tell()
            if header_bytes + declared.nbytes != info.file_size:
                raise self.error(key, f"declares {declared} ({declared.nbytes} bytes of data) in its .npy header, but "
                                      f"holds {info.file_size - header_bytes} bytes: the file is damaged or its header edited")
            declared_by_key[key], by_key[key] = declared, info
        return declared_by_key, by_key

    def _npy_header(self, key: str, stream) -> _Declared:
        try:
            version = npy_format.read_magic(stream)
            if version == (1, 0):
                shape, _, dtype = npy_format.read_array_header_1_0(stream)
            elif version == (2, 0):
                shape, _, dtype = npy_format.read_array_header_2_0(stream)
            else:
                raise self.error(key, f"is in .npy format version {version}; expected 1.0 or 2.0 (what numpy writes)")
        except PredictionFileError:
            raise
        except (ValueError, EOFError) as error:
            raise self.error(key, f"is not a valid .npy array ({error}); prediction files hold numpy arrays only, "
                                  "never pickles or other data") from None
        return self._plain(key, _Declared(tuple(shape), dtype))

    def _plain(self, key: str, declared: _Declared) -> _Declared:
        if declared.dtype.hasobject:
            raise self.error(key, f"holds Python objects ({declared}), which numpy stores as a pickle; prediction "
                                  "files hold numbers and fixed-width strings only")
        return declared

    def _hdf5_declared(self) -> dict[str, _Declared]:
        import h5py

        found: dict[str, object] = {}
        self._h5.visititems(lambda name, obj: found.__setitem__(name, obj) if isinstance(obj, h5py.Dataset) else None)
        if len(found) > _MAX_MEMBERS:
            raise PredictionFileError(f"{self.path}: {len(found)} datasets; a prediction file holds at most {_MAX_MEMBERS}")
        declared = {}
        for key, dataset in found.items():
            if dataset.shape is None:
                raise self.error(key, "is an empty (null) dataset; expected an array")
            declared[key] = self._plain(key, _Declared(tuple(dataset.shape), dataset.dtype))
        return declared

    def read(self, key: str) -> np.ndarray:
        """The data of one member (its declared size has been checked by the caller)."""
        try:
            if self._zip is not None:
                with self._zip.open(self._infos[key]) as stream:
                    return npy_format.read_array(stream, allow_pickle=False)
            return np.asarray(self._h5[key][()])
        except (OSError, zipfile.BadZipFile, ValueError, EOFError) as error:
            raise self._unreadable(error) from None

    def strings(self) -> dict[str, str]:
        """The model and protocol fields (NPZ: string members; HDF5: root attributes)."""
        out = {}
        for key in _STRING_KEYS:
            if self._h5 is not None:
                if key in self._h5.attrs:
                    out[key] = self._checked_string(key, str(self._h5.attrs[key]))
            elif key in self.declared:
                declared = self.declared[key]
                if declared.shape != () or declared.dtype.kind not in "US" or declared.nbytes > 4 * _MAX_STRING_BYTES:
                    raise self.error(key, f"must be one string of at most {_MAX_STRING_BYTES} characters, declares {declared}")
                out[key] = self._checked_string(key, str(self.read(key)))
        return out

    def _checked_string(self, key: str, value: str) -> str:
        if len(value) > _MAX_STRING_BYTES:
            raise self.error(key, f"is {len(value)} characters long; expected at most {_MAX_STRING_BYTES}")
        return value

    def check_keys(self, allowed: Iterable[str], layout: str) -> None:
        """Refuse members the layout does not define (they are never read)."""
        unknown = sorted(set(self.declared) - set(allowed))
        if unknown:
            raise self.error(unknown[0], f"is not part of {layout}; expected only {sorted(allowed)}")


def _forecast_declared(members: _Members, frames: int | None, n_particles: int | None) -> _Declared:
    """Check the declared forecast layout (and sizes against the ground truth, when given)."""
    path = members.path
    if "positions" not in members.declared:
        raise PredictionFileError(f"{path}: no 'positions' array (H, M, 3); found {sorted(members.declared)}")
    members.check_keys(_FORECAST_KEYS if members.kind == "npz" else ("positions", "scored_frames"), "a forecast")
    positions = members.declared["positions"]
    if positions.dtype.kind != "f":
        raise PredictionFileError(f"{path}: 'positions' must be floating point (metres), got dtype {positions.dtype}")
    if len(positions.shape) != 3 or positions.shape[-1] != 3:
        raise members.error("positions", f"declares {positions}; expected (H, M, 3): H scored frames, M points, metres")
    if frames is not None and positions.shape[0] != frames:
        raise members.error("positions", f"declares {positions}, but the protocol scores {frames} frames: expected "
                                         f"({frames}, M, 3)")
    if n_particles is not None and positions.shape[1] > max_forecast_points(n_particles):
        raise members.error("positions", f"declares {positions.shape[1]} points, more than the "
                                         f"{max_forecast_points(n_particles)} allowed against a ground truth of "
                                         f"{n_particles} particles (max({MAX_POINTS_PER_PARTICLE} x particles, "
                                         f"{MIN_POINT_LIMIT})); subsample the prediction")
    frames_declared = members.declared.get("scored_frames")
    if frames_declared is not None:
        if len(frames_declared.shape) != 1 or frames_declared.dtype.kind not in "iu":
            raise PredictionFileError(f"{path}: 'scored_frames' must be a 1-D integer array, got {frames_declared.dtype} "
                                      f"{frames_declared.shape}")
        if frames_declared.shape[0] != positions.shape[0] or frames_declared.shape[0] > _MAX_FRAMES:
            raise members.error("scored_frames", f"declares {frames_declared.shape[0]} entries; expected one per frame of "
                                                 f"'positions' ({positions.shape[0]})")
    return positions


def forecast_info(path: str | os.PathLike) -> dict:
    """A forecast file's fields except the positions data, which is not read.

    Returns ``{"positions_shape", "scored_frames" (or None), "model" (or None), "protocol" (or None)}``:
    enough to choose the protocol and the ground truth, then :func:`read_forecast` with their sizes.
    """
    with _Members(Path(path)) as members:
        positions = _forecast_declared(members, None, None)
        scored = members.read("scored_frames") if "scored_frames" in members.declared else None
        strings = members.strings()
    return {"positions_shape": positions.shape, "scored_frames": scored, "model": strings.get("model"),
            "protocol": strings.get("protocol")}


def read_forecast(path: str | os.PathLike, *, frames: int | None = None, n_particles: int | None = None) -> dict:
    """``{"positions", "scored_frames" (or None), "model" (or None), "protocol" (or None)}`` of a forecast file.

    ``frames`` (the protocol's scored frame count) and ``n_particles`` (the ground truth's particle
    count) check the declared size of ``positions`` before it is read; pass them whenever the
    ground truth is known, as ``physgaia evaluate`` does.
    """
    with _Members(Path(path)) as members:
        _forecast_declared(members, frames, n_particles)
        positions = members.read("positions")
        scored = members.read("scored_frames") if "scored_frames" in members.declared else None
        strings = members.strings()
    return {"positions": positions, "scored_frames": scored, "model": strings.get("model"),
            "protocol": strings.get("protocol")}


def read_parameters(path: str | os.PathLike) -> dict:
    """``{"params": {material: {parameter: value}}, "model" (or None)}`` of a parameter file."""
    with _Members(Path(path)) as members:
        keys = [k for k in members.declared if not (members.kind == "npz" and k == "model")]
        for key in keys:
            parts, declared = key.split("/"), members.declared[key]
            if len(parts) != 3 or parts[0] != "params":
                raise PredictionFileError(f"{path}: unexpected entry {key!r}; parameters are params/<material>/<parameter>")
            if declared.shape != () or declared.dtype.kind not in "iuf":
                raise PredictionFileError(f"{path}: {key} must be a scalar number, got {declared.dtype} {declared.shape}")
        params: dict[str, dict[str, float]] = {}
        for key in keys:
            _, material, name = key.split("/")
            params.setdefault(material, {})[name] = float(members.read(key))
        strings = members.strings()
    if not params:
        raise PredictionFileError(f"{path}: no params/<material>/<parameter> entries")
    return {"params": params, "model": strings.get("model")}


def _write(path: str | os.PathLike, arrays: dict[str, np.ndarray], strings: dict[str, str]) -> Path:
    """Write a prediction file atomically (serialised in memory, then `write_atomic`)."""
    path = Path(path)
    kind = _format(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    buffer = io.BytesIO()
    if kind == "npz":
        np.savez(buffer, **arrays, **{k: np.asarray(v) for k, v in strings.items()})
    else:
        import h5py

        with h5py.File(buffer, "w") as f:
            for key, value in arrays.items():
                f.create_dataset(key, data=value)
            f.attrs.update(strings)
    return write_atomic(path, buffer.getvalue())


def write_forecast(path, positions, *, model: str | None = None, protocol: str | None = None, scored_frames=None) -> Path:
    """Write a forecast file (see module docstring)."""
    arrays = {"positions": np.asarray(positions, dtype=np.float32)}
    if scored_frames is not None:
        arrays["scored_frames"] = np.asarray(scored_frames, dtype=np.int64)
    strings = {k: v for k, v in (("model", model), ("protocol", protocol)) if v is not None}
    return _write(path, arrays, strings)


def write_parameters(path, params: dict, *, model: str | None = None) -> Path:
    """Write a parameter file from ``{material: {parameter: value}}``."""
    arrays = {f"params/{m}/{k}": np.float64(v) for m, values in params.items() for k, v in values.items()}
    return _write(path, arrays, {} if model is None else {"model": model})
