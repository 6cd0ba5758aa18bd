"""Locked scene configurations: defaults that reject mistyped or mistyped-type overrides.

Each scene module exposes ``default_config() -> SceneConfig``; ``gym.make(...,
config_overrides={...})`` applies overrides through `SceneConfig.replace`, which fails loudly on
an unknown key (listing the valid ones) or a value of the wrong type, instead of silently
ignoring a typo.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from typing import Any


class ConfigError(ValueError):
    """An override names an unknown key or has the wrong type."""


class SceneConfig(Mapping[str, Any]):
    """An immutable mapping with attribute access; keys and value types are fixed at creation."""

    def __init__(self, scene: str, **values: Any):
        self._scene = scene
        self._values = dict(values)

    def __getattr__(self, key: str) -> Any:
        try:
            return self.__dict__["_values"][key]
        except KeyError:
            raise AttributeError(f"{self.__dict__.get('_scene', '?')} config has no key {key!r}") from None

    def __getitem__(self, key: str) -> Any:
        return self._values[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self._values)

    def __len__(self) -> int:
        return len(self._values)

    def __repr__(self) -> str:
        return f"SceneConfig({self._scene!r}, {self._values!r})"

    def replace(self, overrides: Mapping[str, Any] | None) -> "SceneConfig":
        """A copy with `overrides` applied; unknown keys and wrong types raise `ConfigError`."""
        if overrides is None:
            return self
        if not isinstance(overrides, Mapping):
            raise ConfigError(
                f"{self._scene} config overrides must be a mapping of key -> value like {{'duration_s': 2.0}}, "
                f"got {type(overrides).__name__} {overrides!r}; valid keys: {sorted(self._values)}"
            )
        values = dict(self._values)
        for key, value in overrides.items():
            if key not in values:
                raise ConfigError(f"{self._scene} config has no key {key!r}; valid keys: {sorted(values)}")
            default = values[key]
            if isinstance(default, bool) or isinstance(value, bool):
                ok = isinstance(value, bool) and isinstance(default, bool)
            elif isinstance(default, float):
                ok = isinstance(value, (int, float))
                value = float(value) if ok else value
            elif isinstance(default, tuple):
                ok = isinstance(value, (tuple, list)) and len(value) == len(default)
                value = tuple(value) if ok else value
            else:
                ok = isinstance(value, type(default))
            if not ok:
                raise ConfigError(
                    f"{self._scene} config key {key!r} expects {type(default).__name__} like {default!r}, got {value!r}"
                )
            values[key] = value
        return SceneConfig(self._scene, **values)
