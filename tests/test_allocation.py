"""Every registered scene allocates only what it needs (`physgaia_env.allocation`), at draft.

Each scene's World is built once (no renderer, no step) and checked: the solver families are
exactly those its materials name, every grid covers the domain or bodies it serves within its
stated padding, and the reported field bytes agree with Taichi's own field trees and with the
grid and point counts.
"""

from __future__ import annotations

import functools
import json

import gymnasium as gym
import numpy as np
import pytest

import physgaia_env  # noqa: F401  (registers the envs)
from physgaia_env.allocation import allocation, world_allocation
from physgaia_env.cli import main
from physgaia_env.geometry import HalfSpace
from physgaia_env.quality import PRESETS
from physgaia_env.scene import RigidBody
from physgaia_env.scenes import SCENES, load_scene
from physgaia_env.solvers.mpm_scene import GRID_MARGIN_CELLS

#: Taichi aligns each field in its tree; the trees may exceed the fields' own bytes by this much per field.
ALIGNMENT_BYTES = 64
#: Bytes a point needs at least (a float32 position) and a grid cell at least (one float32 value).
MIN_POINT_BYTES = 12
MIN_CELL_BYTES = 4


@functools.lru_cache(maxsize=None)
def built(name: str):
    """(report, Taichi tree bytes created while building it) for scene `name` at draft."""
    from taichi.lang import impl

    program = impl.get_runtime().prog
    before = program.get_snode_tree_size()
    report = allocation(name, "draft")
    after = program.get_snode_tree_size()
    created = sum(int(program.get_snode_root(tree).cell_size_bytes) for tree in range(before, after))
    return report, created


@pytest.mark.parametrize("name", sorted(SCENES))
def test_a_scene_builds_exactly_the_solvers_its_materials_need(name):
    scene = load_scene(name)
    report, _ = built(name)
    needed = {scene.materials[body.material].solver for body in scene.bodies}
    assert set(report.solvers) == needed
    families = {f.name for f in report.families}
    assert families == needed - {"rigid"}  # MuJoCo lives inside the family it is coupled to
    has_rigid = any(isinstance(body, RigidBody) for body in scene.bodies)
    assert (sum(f.mujoco is not None for f in report.families) == 1) == has_rigid
    for family in report.families:
        grid_names = {g.name.split()[0] for g in family.grids}
        assert grid_names <= {family.name, "cloth", "rigid"}  # a cloth scene has no MPM grid, smoke no FLIP grid...
        if family.mujoco is not None:
            assert family.mujoco["bodies"] == sum(isinstance(b, RigidBody) for b in scene.bodies)
            assert family.mujoco["model_bytes"] > 0 and family.mujoco["data_bytes"] > 0


@pytest.mark.parametrize("name", sorted(SCENES))
def test_every_grid_covers_what_it_serves_within_its_stated_padding(name):
    scene = load_scene(name)
    report, _ = built(name)
    for family in report.families:
        for grid in family.grids:
            covers_lo, covers_hi = np.array(grid.covers_lo_m), np.array(grid.covers_hi_m)
            assert (covers_lo <= np.array(grid.serves_lo_m) + 1e-6).all(), grid
            assert (covers_hi >= np.array(grid.serves_hi_m) - 1e-6).all(), grid
            low, high = _stated_padding_cells(scene, family, grid)
            assert low - 1e-6 <= grid.padding_cells <= high + 1e-6, (grid.name, grid.padding_cells, low, high)
        if family.name == "xpbd":  # a collider grid exactly when a collider is bounded (planes are exact)
            bounded = any(not isinstance(c.shape, HalfSpace) for c in scene.colliders)
            assert bounded == any(g.name == "cloth collider sdf" for g in family.grids)
        if family.name == "mpm":  # the particles start inside the grid
            grid = family.grids[0]
            assert (np.array(family.bodies_lo_m) >= grid.covers_lo_m).all()
            assert (np.array(family.bodies_hi_m) <= grid.covers_hi_m).all()


def _stated_padding_cells(scene, family, grid) -> tuple[float, float]:
    """The padding (cells) each solver states for its grid: at least its margin, at most one cell
    of rounding more (the domain grids of FLIP and smoke pad only by rounding up to whole cells)."""
    if grid.name == "mpm nodes":
        margin = GRID_MARGIN_CELLS
    elif grid.name in ("flip cells", "smoke cells"):
        margin = 0.0
    elif grid.name == "cloth collider sdf":  # xpbd.make_cloth_model: 4 cells plus the cloth's thickness
        cloth = next(b for b in scene.bodies if not isinstance(b, RigidBody))
        margin = 4 + scene.materials[cloth.material].thickness_m / grid.dx_m
    else:  # rigid sdf: rigid.make_rigid_model pads sdf_margin_m + 2 cells; the family chooses sdf_margin_m
        domain_dx = float(np.max(np.subtract(scene.domain_hi_m, scene.domain_lo_m))) / PRESETS["draft"].grid_cells
        sdf_margin_m = {"xpbd": 0.02, "flip": 2 * domain_dx, "smoke": 2 * domain_dx}[family.name]
        margin = sdf_margin_m / grid.dx_m + 2
    return margin, margin + 1


@pytest.mark.parametrize("name", sorted(SCENES))
def test_field_bytes_agree_with_taichi_and_with_the_grid_and_point_counts(name):
    report, created = built(name)
    n_fields = sum(f.n_fields for f in report.families)
    # every field tree created while the world was built holds only the fields the walk found
    assert created == report.taichi_tree_bytes
    assert 0 <= report.taichi_tree_bytes - report.field_bytes <= ALIGNMENT_BYTES * n_fields
    for family in report.families:
        assert family.points > 0
        assert family.point_field_bytes % family.points == 0
        assert family.point_field_bytes >= MIN_POINT_BYTES * family.points
        assert family.grid_field_bytes >= MIN_CELL_BYTES * family.grid_cells
        assert family.point_field_bytes + family.grid_field_bytes <= family.field_bytes
        if family.grid_cells:
            assert family.grid_cells == (family.grids[0].stored_nodes or int(np.prod(family.grids[0].shape)))
        collider = family.collider_grid
        shape = np.array(family.grids[0].shape) if family.grids and family.grids[0].serves != "rigid body" else None
        if family.name == "mpm":  # sdf, normal and friction on every MPM node
            assert collider["nodes"] == family.grid_cells and collider["bytes"] == 20 * collider["nodes"]
        elif family.name in ("flip", "smoke"):  # the colliders' sdf on the cells' corners
            assert collider["nodes"] == int(np.prod(shape + 1)) and collider["bytes"] == 4 * collider["nodes"]
        elif shape is not None:  # cloth with bounded colliders: its own grid, stored in 4^3-node blocks near them
            stored = family.grids[0].stored_nodes
            blocks = int(np.prod(-(-shape // 4)))
            assert collider["nodes"] == stored == family.grid_cells and stored % 64 == 0 and stored <= 64 * (blocks + 1)
            assert collider["bytes"] == 20 * stored + 4 * blocks
        else:  # cloth without bounded colliders: a one-node placeholder
            assert collider["nodes"] == 1


def test_the_report_is_what_an_env_reset_builds():
    """allocation() builds the same world, field for field, as gym.make(...).reset() (and no more)."""
    env = gym.make("PhysGaia/SingleFlag-v0", quality="draft", width=16, height=18, cameras=("train_0",))
    try:
        env.reset(seed=0)
        from_env = world_allocation(env.unwrapped.world).as_dict()
    finally:
        env.close()
    report = built("SingleFlag")[0].as_dict()
    for entry in (from_env, report):
        entry.pop("peak_rss_mb")
        entry.pop("taichi_tree_bytes")  # the env's tree also holds the renderer's fields
    assert from_env == report


def test_cli_prints_the_report_and_json(capsys, monkeypatch):
    """``physgaia allocation`` prints the report (text or one JSON line); the world is the one
    built above (building is what the other tests check)."""
    import physgaia_env.allocation as module

    monkeypatch.setattr(module, "allocation", lambda name, quality: built(name)[0] if quality == "draft" else None)
    assert main(["allocation", "PhysGaia/SingleFlag-v0", "--quality", "draft"]) == 0
    out = capsys.readouterr().out
    shape = "x".join(map(str, built("SingleFlag")[0].family("xpbd").grids[0].shape))
    assert "SingleFlag at draft: solvers xpbd" in out and f"grid cloth collider sdf: {shape}," in out
    assert "static colliders' sdf" in out and "peak RSS" in out
    assert main(["allocation", "SingleFlag", "--quality", "draft", "--json"]) == 0
    row = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert row["solvers"] == ["xpbd"] and row["families"][0]["points"] == built("SingleFlag")[0].family("xpbd").points
    assert row["families"][0]["grids"][0]["padding_cells"] == built("SingleFlag")[0].family("xpbd").grids[0].padding_cells
    assert main(["allocation", "NoSuchScene"]) == 2
    assert "unknown scene 'NoSuchScene'" in capsys.readouterr().err
