"""Reuse of a closed env's World and renderer by the next env of the same configuration.

Taichi keeps every field it allocated for the life of its runtime, and an `MPMSolver` or
`Renderer` instance gets its own copy of every kernel (Taichi specialises the kernels of a
data-oriented class per instance); the runtime has no cheap way to give either back. An env
that built its own World and renderer at every ``gym.make`` therefore grew the process by
about 26 MB per make / close cycle at the draft preset, and paid the kernel loading again.

So `PhysGaiaEnv.close` hands its World and renderer to this per-process pool, and the next
env that needs them takes them instead of building new ones. A key is everything the compiled
kernels and field shapes derive from: for the World, the scene (every field of its
description, shapes and functions included, described as the layout cache describes its
inputs: functions by their code and closure values) and the quality preset; for the renderer,
those and the image size. So an env of another image size still takes the World (the solver
kernels, most of a scene's compile) and builds only a renderer. A scene that cannot be
described that way (an object whose ``repr`` is its address) is never pooled: its env builds
its own parts and leaves them to Taichi when closed, as before.

The pool holds at most as many parts per key as were open at once, so repeated make / close
of one configuration uses constant memory. A process forked from one that ran
Taichi cannot use them (`physgaia_env.runtime` refuses before any kernel runs).
"""

from __future__ import annotations

import dataclasses
import threading
from collections.abc import Mapping
from typing import Any

from .quality import QualityPreset
from .scene import Scene
from .solvers import layout_cache

_lock = threading.Lock()
_free: dict[str, list[Any]] = {}


def _plain(value: Any) -> Any:
    """Dataclasses as (type, fields) tuples, recursively, so `layout_cache.describe` can key them."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        kind = f"{type(value).__module__}.{type(value).__qualname__}"
        return (kind, tuple((f.name, _plain(getattr(value, f.name))) for f in dataclasses.fields(value)))
    if isinstance(value, (tuple, list)):
        return tuple(_plain(v) for v in value)
    if isinstance(value, Mapping):
        return {k: _plain(v) for k, v in value.items()}
    return value


def pool_keys(scene: Scene, preset: QualityPreset, width: int, height: int) -> tuple[str | None, str | None]:
    """The pool keys of an env's World (scene and preset) and of its renderer (those and the image
    size); (None, None) for a scene that cannot be described."""
    world = layout_cache.key_of(("env_pool.world", _plain(scene), _plain(preset)))
    if world is None:
        return None, None
    return world, layout_cache.key_of(("env_pool.renderer", world, int(width), int(height)))


def take(key: str | None) -> Any | None:
    """A free part (a World or a renderer) stored under `key`, removed from the pool; None if there is none."""
    if key is None:
        return None
    with _lock:
        free = _free.get(key)
        return free.pop() if free else None


def give_back(key: str | None, part: Any) -> None:
    """Store a closed env's World or renderer under `key` for the next env that needs one."""
    if key is None:
        return
    with _lock:
        _free.setdefault(key, []).append(part)


def clear() -> None:
    """Drop every stored part (before Taichi restarts: their fields go with the runtime)."""
    with _lock:
        _free.clear()
