"""Datasets of PhysGaia-Env episodes: record, read, validate, export to the PhysGaia release format.

- `EpisodeWriter` writes one episode file (HDF5, layout and units in `schema`, documented in
  ``docs/dataset.md``); the `physgaia_env.wrappers.RecordEpisode` wrapper drives it from an env.
- `Episode` reads one lazily: a frame or a camera without loading the rest.
- `validate` checks a file's schema, shapes, values and checksums.
- `export_release` / `import_release` convert to and from the public PhysGaia release layout.
- `generate` records many episodes in parallel processes (or on a Ray cluster), resumably; a
  writer holds its episode's lock (`EpisodeLockedError` for a second one).
- ``physgaia_env.data.torch_datasets`` (imports torch): trajectory windows for learned
  simulators and multi-view frames for image-based models.

Names are imported on first use, so ``physgaia --help`` does not pay for h5py or the renderer.
"""

import importlib

_EXPORTS = {
    "SCHEMA_VERSION": ".schema",
    "BodyRecord": ".writer",
    "EpisodeHeader": ".writer",
    "EpisodeWriter": ".writer",
    "FrameData": ".writer",
    "MeshRecord": ".writer",
    "Episode": ".episode",
    "EpisodeFormatError": ".episode",
    "EpisodeValidationError": ".validation",
    "ValidationReport": ".validation",
    "validate": ".validation",
    "export_release": ".release",
    "import_release": ".release",
    "ReleaseFormatError": ".release",
    "generate": ".generation",
    "GenerationError": ".generation",
    "EpisodeLockedError": ".locking",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name not in _EXPORTS:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(_EXPORTS[name], __name__), name)
