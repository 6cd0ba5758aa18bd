"""The on-disk particle-layout cache: a hit equals sampling bit for bit, bad entries are resampled."""

from __future__ import annotations

import dataclasses
import os

import numpy as np
import pytest

from physgaia_env.quality import get_preset
from physgaia_env.scenes import load_scene
from physgaia_env.solvers import layout_cache, mpm_scene

FIELDS = ("lattice_m", "body_id", "material_id", "actuator_id", "colors")


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("PHYSGAIA_LAYOUT_CACHE", str(tmp_path))
    return tmp_path


def assert_same_layout(a, b):
    for name in FIELDS:
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype and x.shape == y.shape
        np.testing.assert_array_equal(x, y)
    assert a.body_slices == b.body_slices and a.spacing_m == b.spacing_m


def entries(folder):
    return sorted(folder.glob("*.npz"))


def forbid_sampling(monkeypatch):
    def fail(*args, **kwargs):
        raise AssertionError("sampled although the layout is cached")

    monkeypatch.setattr(mpm_scene, "sample_volume", fail)


def test_hit_equals_miss_bit_for_bit(cache, monkeypatch):
    scene, preset = load_scene("Cow", {"scale": 0.4}), get_preset("draft")  # colour and part functions
    miss = mpm_scene.particle_layout(scene, preset)
    assert len(entries(cache)) == 1
    forbid_sampling(monkeypatch)
    hit = mpm_scene.particle_layout(load_scene("Cow", {"scale": 0.4}), preset)  # a fresh build: same key
    assert_same_layout(hit, miss)
    assert (hit.actuator_id >= 0).any() and not hit.lattice_m.flags.writeable


def test_collider_grid_hit_equals_miss_bit_for_bit(cache, monkeypatch):
    scene, preset = load_scene("BouncingBalls"), get_preset("draft")  # ground and a glass bowl
    origin, dx, shape = mpm_scene.grid_geometry(scene, preset)
    miss = mpm_scene.collider_fields(scene, origin, dx, shape)

    def fail(*args, **kwargs):
        raise AssertionError("sampled although the collider grid is cached")

    monkeypatch.setattr(layout_cache, "grid_sdf", fail)
    hit = mpm_scene.collider_fields(load_scene("BouncingBalls"), origin, dx, shape)
    for a, b in zip(hit, miss):
        assert a.dtype == b.dtype == np.float32
        np.testing.assert_array_equal(a, b)
    other = load_scene("BouncingBalls", {"bowl_radius_m": 0.4})
    with pytest.raises(AssertionError, match="sampled"):
        mpm_scene.collider_fields(other, origin, dx, shape)  # another bowl: another key


def test_rigid_body_grid_hit_equals_miss_bit_for_bit(cache, monkeypatch):
    """A rigid body's body-frame sdf grid (`make_rigid_model`) comes from the cache once sampled."""
    from physgaia_env.geometry import Box, Transformed
    from physgaia_env.materials import RigidMaterial
    from physgaia_env.scene import RigidBody
    from physgaia_env.solvers.rigid import make_rigid_model

    def model(half=0.1):
        body = RigidBody("box", Transformed(Box((half, 0.05, 0.08)), translation=(0.0, 0.5, 0.0)), "wood")
        return make_rigid_model([body], {"wood": RigidMaterial(density_kg_m3=300.0, friction=0.3)}, (), (0.0, -9.81, 0.0),
                                timestep_s=0.002)

    miss = model()
    assert len(entries(cache)) == 1

    def fail(*args, **kwargs):
        raise AssertionError("sampled although the body's grid is cached")

    monkeypatch.setattr(layout_cache, "grid_sdf", fail)
    hit = model()
    for a, b in zip(hit.sdf_m + hit.sdf_normal, miss.sdf_m + miss.sdf_normal):
        assert a.dtype == b.dtype == np.float32
        np.testing.assert_array_equal(a, b)
    with pytest.raises(AssertionError, match="sampled"):
        model(half=0.12)  # another box: another key


def test_corrupt_entry_is_ignored_and_rewritten(cache, make_block_scene, monkeypatch):
    scene, preset = make_block_scene(), get_preset("draft")
    reference = mpm_scene.particle_layout(scene, preset)
    (entry,) = entries(cache)
    for damaged in (b"not a zip file", entry.read_bytes()[:100]):
        entry.write_bytes(damaged)
        assert_same_layout(mpm_scene.particle_layout(scene, preset), reference)
    forbid_sampling(monkeypatch)
    assert_same_layout(mpm_scene.particle_layout(scene, preset), reference)  # rewritten: a hit again
    assert [p.name for p in cache.iterdir()] == [entry.name]  # no temporary file left behind


def test_entry_under_the_wrong_key_or_with_bad_arrays_is_ignored(cache, make_block_scene):
    preset = get_preset("draft")
    small, large = make_block_scene(half_extent_m=0.08), make_block_scene(half_extent_m=0.1)
    reference = mpm_scene.particle_layout(small, preset)
    (small_entry,) = entries(cache)
    mpm_scene.particle_layout(large, preset)
    (large_entry,) = [p for p in entries(cache) if p != small_entry]
    large_entry.write_bytes(small_entry.read_bytes())  # a stale file under another key
    assert len(mpm_scene.particle_layout(large, preset).lattice_m) > len(reference.lattice_m)
    key = small_entry.stem
    arrays = layout_cache.load(key)
    arrays["body_counts"] = arrays["body_counts"] + 1  # inconsistent with the particle count
    layout_cache.store(key, arrays)
    assert_same_layout(mpm_scene.particle_layout(small, preset), reference)


def test_key_changes_with_geometry_and_quality(cache, make_block_scene):
    scene = make_block_scene()
    moved = dataclasses.replace(scene, bodies=(dataclasses.replace(scene.bodies[0], color=(0.1, 0.2, 0.3)),))
    for variant, preset in ((scene, "draft"), (scene, "default"), (make_block_scene(half_extent_m=0.11), "draft"), (moved, "draft")):
        mpm_scene.particle_layout(variant, get_preset(preset))
    assert len(entries(cache)) == 4
    assert layout_cache.key_of(("x", lambda p: p + 1)) != layout_cache.key_of(("x", lambda p: p + 2))


def test_function_without_faithful_description_is_not_cached(cache, make_block_scene):
    anchor = object()  # repr is an address: it cannot key an entry
    scene = make_block_scene()
    body = dataclasses.replace(scene.bodies[0], color_fn=lambda points: np.full((len(points), 3), 0.5 if anchor else 0.0))
    layout = mpm_scene.particle_layout(dataclasses.replace(scene, bodies=(body,)), get_preset("draft"))
    assert np.all(layout.colors == 0.5) and entries(cache) == []


def test_cache_folder_follows_the_environment(monkeypatch, tmp_path):
    monkeypatch.delenv("PHYSGAIA_LAYOUT_CACHE", raising=False)
    monkeypatch.setenv("PHYSGAIA_KERNEL_CACHE", str(tmp_path / "kernels"))
    assert layout_cache.cache_dir() == tmp_path / "kernels" / "physgaia-layouts"
    monkeypatch.setenv("PHYSGAIA_LAYOUT_CACHE", str(tmp_path / "layouts"))
    assert layout_cache.cache_dir() == tmp_path / "layouts"
    monkeypatch.delenv("PHYSGAIA_LAYOUT_CACHE")
    monkeypatch.delenv("PHYSGAIA_KERNEL_CACHE")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert layout_cache.cache_dir() == tmp_path / "xdg" / "physgaia-env" / "layouts"


def test_unwritable_folder_still_gives_the_layout(monkeypatch, tmp_path, make_block_scene):
    blocker = tmp_path / "file"
    blocker.write_text("a file where the folder should be")
    monkeypatch.setenv("PHYSGAIA_LAYOUT_CACHE", str(blocker / "layouts"))
    assert len(mpm_scene.particle_layout(make_block_scene(), get_preset("draft")).lattice_m) > 0


def test_cache_is_pruned_to_its_size_cap_least_recently_used_first(cache, monkeypatch):
    megabyte = {"a": np.zeros(2**18, np.float32)}  # 1 MiB of payload per entry
    for i, key in enumerate(["k0", "k1", "k2"]):
        layout_cache.store(key, megabyte)
        os.utime(cache / f"{key}.npz", (1000.0 + i, 1000.0 + i))  # k0 oldest
    assert layout_cache.load("k0") is not None  # a hit makes k0 the most recently used
    monkeypatch.setenv("PHYSGAIA_LAYOUT_CACHE_MAX_MB", "2.5")
    layout_cache.store("k3", megabyte)
    assert [p.stem for p in entries(cache)] == ["k0", "k3"]  # k1, k2 were least recently used
    monkeypatch.setenv("PHYSGAIA_LAYOUT_CACHE_MAX_MB", "0")
    layout_cache.store("k4", megabyte)
    assert [p.stem for p in entries(cache)] == ["k4"]  # the entry just written always stays
    monkeypatch.setenv("PHYSGAIA_LAYOUT_CACHE_MAX_MB", "lots")
    with pytest.raises(ValueError, match="PHYSGAIA_LAYOUT_CACHE_MAX_MB must be a finite number of megabytes >= 0, got 'lots'"):
        layout_cache.store("k5", megabyte)
    assert [p.stem for p in entries(cache)] == ["k4"]  # nothing written under a bad setting
    for bad in ("inf", "nan", "-1"):
        monkeypatch.setenv("PHYSGAIA_LAYOUT_CACHE_MAX_MB", bad)
        with pytest.raises(ValueError, match="PHYSGAIA_LAYOUT_CACHE_MAX_MB must be a finite number of megabytes >= 0"):
            layout_cache.store("k5", megabyte)


def test_pruning_never_deletes_files_the_cache_did_not_write(cache, monkeypatch):
    mine = {"results.npz": {"loss": np.arange(2**18, dtype=np.float32)}, "0" * 64 + ".npz": {"_key": np.array("other")}}
    for name, arrays in mine.items():
        np.savez(cache / name, **arrays)
    (cache / "notes.npz").write_text("not even a zip")
    layout_cache.store("k0", {"a": np.zeros(2**18, np.float32)})
    monkeypatch.setenv("PHYSGAIA_LAYOUT_CACHE_MAX_MB", "0")
    layout_cache.store("k1", {"a": np.zeros(2**18, np.float32)})
    assert sorted(p.name for p in entries(cache)) == sorted([*mine, "notes.npz", "k1.npz"])  # only k0 was pruned
    np.testing.assert_array_equal(np.load(cache / "results.npz")["loss"], np.arange(2**18, dtype=np.float32))


def test_a_kernel_cache_lock_left_by_a_killed_process_is_removed_and_a_fresh_one_kept(tmp_path):
    """A killed process can leave Taichi's ``ticache.lock`` behind; every later process would
    then recompile all its kernels (`physgaia_env.runtime`). Older than the threshold: removed."""
    import os
    import time

    from physgaia_env import runtime

    lock = tmp_path / "ticache.lock"
    lock.touch()
    assert not runtime.clear_stale_cache_lock(str(tmp_path)) and lock.exists()  # a live lock is a process's
    old = time.time() - runtime.STALE_CACHE_LOCK_S - 5
    os.utime(lock, (old, old))
    with pytest.warns(RuntimeWarning, match="left 6[0-9] s ago by a process killed while holding it"):
        assert runtime.clear_stale_cache_lock(str(tmp_path))
    assert not lock.exists()
    assert not runtime.clear_stale_cache_lock(str(tmp_path))  # none there: nothing to do


def test_kernel_debug_info_is_one_line_for_this_package_and_full_for_other_files(tmp_path):
    """`runtime.lighten_kernel_debug_info`: this package's (and Taichi's) kernels get a one-line
    source excerpt per syntax node; a kernel defined elsewhere keeps Taichi's caret-marked one."""
    import ast
    import types

    from taichi.lang.ast.ast_transformer_utils import ASTTransformerContext

    from physgaia_env import runtime

    runtime.ensure_taichi()  # applies it (idempotent: a second call changes nothing)
    assert getattr(ASTTransformerContext.get_pos_info, "_physgaia_light", False)
    assert not runtime.lighten_kernel_debug_info()

    def context(file):
        ctx = types.SimpleNamespace(file=file, lineno_offset=9, indent=0, src=["    y = x + 1.0"],
                                    func=types.SimpleNamespace(func=types.SimpleNamespace(__name__="k")))
        node = ast.parse("y = x + 1.0").body[0]
        node.col_offset, node.end_col_offset = 4, 15
        return ASTTransformerContext.get_pos_info(ctx, node)

    ours = context(runtime.__file__)
    assert ours == f'File "{runtime.__file__}", line 10, in k:\n    y = x + 1.0\n'
    theirs = context(str(tmp_path / "user_kernels.py"))
    assert "^" in theirs and theirs.startswith(f'File "{tmp_path / "user_kernels.py"}", line 10, in k:')


def test_kernel_cache_cap_reaches_taichi_and_taichis_own_setting_wins(tmp_path):
    """Taichi's default 100 MB cap evicts the kernels of scenes not made for a while at every exit
    (`physgaia_env.runtime`): the package's cap (1 GiB, or ``PHYSGAIA_KERNEL_CACHE_MAX_MB``) is what
    Taichi runs with, unless ``TI_OFFLINE_CACHE_MAX_SIZE_OF_FILES`` is set."""
    import subprocess
    import sys

    probe = ("from physgaia_env import runtime; import taichi as ti; runtime.ensure_taichi('cpu'); "
             "print(ti.lang.impl.current_cfg().offline_cache_max_size_of_files)")

    def cap(**env):
        environ = {k: v for k, v in os.environ.items()
                   if k not in ("PHYSGAIA_KERNEL_CACHE_MAX_MB", "TI_OFFLINE_CACHE_MAX_SIZE_OF_FILES")}
        environ.update(env, PHYSGAIA_KERNEL_CACHE=str(tmp_path))
        done = subprocess.run([sys.executable, "-c", probe], env=environ, capture_output=True, text=True, timeout=120)
        assert done.returncode == 0, done.stderr
        return int(done.stdout.split()[-1])

    assert cap() == 1024 * 2**20
    assert cap(PHYSGAIA_KERNEL_CACHE_MAX_MB="64") == 64 * 2**20
    assert cap(PHYSGAIA_KERNEL_CACHE_MAX_MB="64", TI_OFFLINE_CACHE_MAX_SIZE_OF_FILES="5000") == 5000


@pytest.mark.parametrize("bad", ["lots", "nan", "0", "0.5", "4096"])
def test_a_bad_kernel_cache_cap_is_refused_with_its_range(monkeypatch, bad):
    from physgaia_env import runtime

    monkeypatch.delenv("TI_OFFLINE_CACHE_MAX_SIZE_OF_FILES", raising=False)
    monkeypatch.setenv("PHYSGAIA_KERNEL_CACHE_MAX_MB", bad)
    with pytest.raises(ValueError, match=r"PHYSGAIA_KERNEL_CACHE_MAX_MB must be a finite number of megabytes in 1 \.\. 2047 "
                                         r"\(Taichi keeps the cap in a 32-bit count of bytes\), got"):
        runtime.kernel_cache_max_bytes()


def test_the_caps_read_megabytes_alike(monkeypatch):
    """Both caches' settings take the same numbers ("2.5" MB is 2.5 MiB of bytes for either)."""
    from physgaia_env import runtime

    monkeypatch.delenv("TI_OFFLINE_CACHE_MAX_SIZE_OF_FILES", raising=False)
    monkeypatch.setenv("PHYSGAIA_KERNEL_CACHE_MAX_MB", "2.5")
    monkeypatch.setenv("PHYSGAIA_LAYOUT_CACHE_MAX_MB", "2.5")
    assert runtime.kernel_cache_max_bytes() == layout_cache.max_bytes() == int(2.5 * 2**20)


def test_kernel_sources_are_read_once_for_this_package_and_each_time_for_other_files(tmp_path):
    """`runtime.memoise_kernel_sources`: Taichi reads a function's source at every call site that
    inlines it; for this package's functions it is read once (the same lines, a fresh list each
    time), while a user's file is read again, so an edited user kernel is seen."""
    import importlib.util
    import inspect
    import linecache

    from taichi.lang import kernel_impl

    from physgaia_env import runtime

    runtime.ensure_taichi()
    assert not runtime.memoise_kernel_sources()  # applied once
    function = runtime.check_arch
    first, again = kernel_impl.getsourcelines(function), kernel_impl.getsourcelines(function)
    assert first == again and first[0] is not again[0]
    assert first == inspect.getsourcelines(function)
    assert kernel_impl.getsourcefile(function) == inspect.getsourcefile(function)
    assert kernel_impl.textwrap.fill("\tx = 1  ", tabsize=4, width=9999) == "    x = 1"

    user = tmp_path / "user_module.py"
    user.write_text("def k():\n    return 1\n")
    spec = importlib.util.spec_from_file_location("user_module", user)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert kernel_impl.getsourcelines(module.k)[0][1] == "    return 1\n"
    user.write_text("def k():\n    return 2\n")
    linecache.checkcache(str(user))
    assert kernel_impl.getsourcelines(module.k)[0][1] == "    return 2\n"


def test_liquid_initial_particles_hit_equals_miss_bit_for_bit(cache, monkeypatch):
    """The FLIP pool's particles (a lattice in the liquid's shape, clear of the bowl and the
    cereal pieces) come from the cache once sampled; another water level is another key."""
    from physgaia_env.solvers.liquid_family import LiquidFamily

    preset = get_preset("draft")
    miss = LiquidFamily(load_scene("Cereal"), preset).solver.model.birth_position_m

    def fail(*args, **kwargs):
        raise AssertionError("sampled although the pool is cached")

    monkeypatch.setattr(LiquidFamily, "_outside_solids", fail)
    hit = LiquidFamily(load_scene("Cereal"), preset).solver.model.birth_position_m
    assert hit.dtype == miss.dtype == np.float32 and len(hit) > 1000
    np.testing.assert_array_equal(hit, miss)
    with pytest.raises(AssertionError, match="sampled"):
        LiquidFamily(load_scene("Cereal", {"water_level_above_centre_m": 0.04}), preset)


def test_ship_waterline_hit_equals_miss(cache, monkeypatch):
    """The Ship's waterline (a root solve over the hull's volume) comes from the cache once solved."""
    from physgaia_env.geometry.ship import ShipHull

    miss = load_scene("Ship").bodies[1].shape.translation

    def fail(*args, **kwargs):
        raise AssertionError("solved although the waterline is cached")

    monkeypatch.setattr(ShipHull, "volume_below", fail)
    assert load_scene("Ship").bodies[1].shape.translation == miss
    with pytest.raises(AssertionError, match="solved"):
        load_scene("Ship", {"ship_density_kg_m3": 350.0})
