"""PhysGaia scenes, one module per scene: ``default_config()`` and ``build(config) -> Scene``.

`SCENES` maps the scene name (the env id is ``PhysGaia/<name>-v0``) to its module path, so
listing scenes imports nothing heavy; `load_scene` builds one with config overrides applied.
Only scenes that are implemented end to end are listed.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Any, Mapping

from ..config import SceneConfig


@dataclass(frozen=True)
class SceneEntry:
    module: str
    release_name: str  # folder name in the public PhysGaia release
    materials: tuple[str, ...]
    solvers: tuple[str, ...]
    coverage: str  # camera rig: "360" or "180"


SCENES: dict[str, SceneEntry] = {
    "JellyParty": SceneEntry("physgaia_env.scenes.jelly_party", "falling_jelly", ("elastic",), ("mpm",), "360"),
    "BouncingBalls": SceneEntry("physgaia_env.scenes.bouncing_balls", "bouncing_balls", ("elastic",), ("mpm",), "360"),
    "Cow": SceneEntry("physgaia_env.scenes.cow", "cow", ("elastic",), ("mpm",), "180"),
    "Pancake": SceneEntry("physgaia_env.scenes.pancake", "pancake", ("viscous", "chunky"), ("mpm",), "360"),
    "Basin": SceneEntry("physgaia_env.scenes.basin", "box_falling_into_cloth", ("cloth", "rigid"), ("rigid", "xpbd"), "360"),
    "Flags": SceneEntry("physgaia_env.scenes.flags", "flags", ("cloth",), ("xpbd",), "360"),
    "Lucy": SceneEntry("physgaia_env.scenes.lucy", "cloth_falling_onto_statue", ("cloth",), ("xpbd",), "360"),
    "SingleFlag": SceneEntry("physgaia_env.scenes.pinned_flag", "pinned_flag", ("cloth",), ("xpbd",), "180"),
    "Tube": SceneEntry("physgaia_env.scenes.tube_flag", "tube_flag", ("cloth",), ("xpbd",), "180"),
    "Cereal": SceneEntry("physgaia_env.scenes.cereal", "torus_falling_into_water", ("liquid", "rigid"), ("flip", "rigid"), "360"),
    "Hanok": SceneEntry("physgaia_env.scenes.hanok", "hanok", ("liquid",), ("flip",), "360"),
    "Ice": SceneEntry("physgaia_env.scenes.fountain", "fountain", ("liquid",), ("flip",), "360"),
    "Ship": SceneEntry("physgaia_env.scenes.ship", "ship", ("liquid", "rigid"), ("flip", "rigid"), "360"),
    "Pisa": SceneEntry("physgaia_env.scenes.pisa", "pisa", ("smoke",), ("smoke",), "360"),
    "BoxSmoke": SceneEntry("physgaia_env.scenes.smoke_box", "smoke_box", ("smoke",), ("smoke",), "360"),
    "SingleSmoke": SceneEntry("physgaia_env.scenes.simple_smoke", "simple_smoke", ("smoke",), ("smoke",), "360"),
    "Falling": SceneEntry("physgaia_env.scenes.smoke_fall", "smoke_fall", ("smoke", "rigid"), ("rigid", "smoke"), "360"),
}


def scene_module(name: str):
    """The module of scene `name` (raises KeyError with the valid names)."""
    if name not in SCENES:
        raise KeyError(f"unknown PhysGaia scene {name!r}; available: {sorted(SCENES)}")
    return importlib.import_module(SCENES[name].module)


def default_config(name: str) -> SceneConfig:
    return scene_module(name).default_config()


def episode_frames(name: str) -> int:
    """Frames of scene `name`'s default episode (`Scene.n_frames`), from its config alone: building
    all 17 scenes' geometry to read it would add 0.3 s to ``import physgaia_env``."""
    from ..scene import Scene, frame_count

    return frame_count(default_config(name).duration_s, Scene.fps)


def load_scene(name: str, config_overrides: Mapping[str, Any] | None = None):
    """Build scene `name` with its locked default config and `config_overrides` applied."""
    module = scene_module(name)
    return module.build(module.default_config().replace(config_overrides))
