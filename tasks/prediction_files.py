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
"""

from __future__ import annotations

import io
import os
import zipfile
from pathlib import Path

import numpy as np

from physgaia_env.atomic import write_atomic

HDF5_SUFFIXES = (".h5", ".hdf5")
NPZ_SUFFIXES = (".npz",)


class PredictionFileError(ValueError):
    """A prediction file is missing, unreadable or not in the documented layout."""


def _format(path: Path) -> str:
    suffix = path.suffix.lower()
    if suffix in NPZ_SUFFIXES:
        return "npz"
    if suffix in HDF5_SUFFIXES:
        return "hdf5"
    raise PredictionFileError(f"{path}: unknown prediction file type {suffix!r}; use .npz, .h5 or .hdf5")


def _read_entries(path: str | os.PathLike) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    """All arrays of a prediction file by key path, and its string fields (model, protocol)."""
    path = Path(path)
    kind = _format(path)
    if not path.is_file():
        raise PredictionFileError(f"{path}: no such prediction file")
    try:
        if kind == "npz":
            with np.load(path, allow_pickle=False) as data:
                arrays = {k: data[k] for k in data.files}
            strings = {k: str(arrays.pop(k)) for k in ("model", "protocol") if k in arrays}
            return arrays, strings
        import h5py

        arrays: dict[str, np.ndarray] = {}
        with h5py.File(path, "r") as f:
            f.visititems(lambda name, obj: arrays.__setitem__(name, obj[()]) if isinstance(obj, h5py.Dataset) else None)
            strings = {k: str(f.attrs[k]) for k in ("model", "protocol") if k in f.attrs}
        return arrays, strings
    except (OSError, zipfile.BadZipFile, ValueError, EOFError) as error:
        raise PredictionFileError(f"{path}: cannot read it as {kind.upper()} ({error}); is the file complete?") from None


def read_forecast(path: str | os.PathLike) -> dict:
    """``{"positions", "scored_frames" (or None), "model" (or None), "protocol" (or None)}`` of a forecast file."""
    arrays, strings = _read_entries(path)
    if "positions" not in arrays:
        raise PredictionFileError(f"{path}: no 'positions' array (H, M, 3); found {sorted(arrays)}")
    positions = arrays["positions"]
    if not np.issubdtype(positions.dtype, np.floating):
        raise PredictionFileError(f"{path}: 'positions' must be floating point (metres), got dtype {positions.dtype}")
    frames = arrays.get("scored_frames")
    if frames is not None and (frames.ndim != 1 or not np.issubdtype(frames.dtype, np.integer)):
        raise PredictionFileError(f"{path}: 'scored_frames' must be a 1-D integer array, got {frames.dtype} {frames.shape}")
    return {"positions": positions, "scored_frames": frames, "model": strings.get("model"), "protocol": strings.get("protocol")}


def read_parameters(path: str | os.PathLike) -> dict:
    """``{"params": {material: {parameter: value}}, "model" (or None)}`` of a parameter file."""
    arrays, strings = _read_entries(path)
    params: dict[str, dict[str, float]] = {}
    for key, value in arrays.items():
        parts = key.split("/")
        if len(parts) != 3 or parts[0] != "params":
            raise PredictionFileError(f"{path}: unexpected entry {key!r}; parameters are params/<material>/<parameter>")
        if value.shape != () or not np.issubdtype(value.dtype, np.number):
            raise PredictionFileError(f"{path}: {key} must be a scalar number, got {value.dtype} {value.shape}")
        params.setdefault(parts[1], {})[parts[2]] = float(value)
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
