"""Checkpoints: `World.set_state` restores its own scene's `get_state` and refuses anything else
before touching the solver."""

from __future__ import annotations

import numpy as np
import pytest

from physgaia_env.quality import PRESETS
from physgaia_env.world import World

from conftest import block_scene

NO_ACTION = np.zeros(3)


@pytest.fixture(scope="module")
def world():
    scene = block_scene()
    world = World(scene, PRESETS["draft"])
    world.reset(scene, seed=0)
    world.advance(NO_ACTION)
    return world


def test_a_checkpoint_names_its_scene_and_preset_and_restores_bitwise(world):
    state = world.get_state()
    assert (state["scene"], state["quality"], state["frame"]) == ("Block", "draft", world.frame)
    world.advance(NO_ACTION)
    after = world.snapshot().positions_m
    world.set_state(state)
    world.advance(NO_ACTION)
    np.testing.assert_array_equal(world.snapshot().positions_m, after)


def corrupt(state: dict, **changes) -> dict:
    out = dict(state)
    for key, value in changes.items():
        if value is None:
            del out[key]
        else:
            out[key] = value
    return out


@pytest.mark.parametrize(
    "change, message",
    [
        ({"x": None}, r"lacks \['x'\]"),
        ({"scene": "JellyParty"}, "from scene 'JellyParty'"),
        ({"quality": "default"}, "at quality 'default'"),
        ({"frame": -1}, "'frame' must be a non-negative integer"),
        ({"frame": 2.5}, "'frame' must be a non-negative integer"),
        ({"frame": "3"}, "'frame' must be a non-negative integer"),
        ({"x": "truncated"}, r"'x' must be a numeric array of shape \(\d+, 3\)"),
    ],
)
def test_set_state_refuses_malformed_checkpoints(world, change, message):
    state = world.get_state()
    with pytest.raises(ValueError, match=message):
        world.set_state(corrupt(state, **change))


def test_set_state_refuses_wrong_sizes_and_non_finite_values_without_touching_the_state(world):
    state = world.get_state()
    before = world.snapshot().positions_m.copy()
    n = world.n_particles
    for key, bad in (("x", state["x"][: n // 2]), ("F", np.zeros((n + 7, 3, 3))), ("q", state["q"][:, :3])):
        with pytest.raises(ValueError, match=rf"'{key}' must be a numeric array of shape"):
            world.set_state(corrupt(state, **{key: bad}))
    poisoned = state["v"].copy()
    poisoned[3, 1] = np.nan
    with pytest.raises(ValueError, match="'v' holds non-finite values"):
        world.set_state(corrupt(state, v=poisoned))
    with pytest.raises(ValueError, match="needs the dict returned by get_state"):
        world.set_state([state])
    np.testing.assert_array_equal(world.snapshot().positions_m, before)
