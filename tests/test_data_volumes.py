"""Smoke in episodes: density volumes (schema 1.5), smoke tracers in the release layout, and scoring growing tracers.

The episodes are synthetic (written with `EpisodeWriter`, no smoke solver): a smoke body whose
tracers are born from two sources (each owning a block of rows, so row order is not birth
order across sources), one tracer leaving the domain, after the surface points of a falling
rigid ball; the density is a Gaussian puff rising through a small grid. One test records a
real (MPM) env made with ``volumes=True`` to check the env -> info -> recorder path.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shutil

import h5py
import numpy as np
import pytest

from physgaia_env.data import Episode, EpisodeFormatError, export_release, import_release, validate
from physgaia_env.data import generation
from physgaia_env.data.checksums import metadata_digest
from physgaia_env.data.cli import add_subcommands
from physgaia_env.data.writer import BodyRecord, EpisodeHeader, EpisodeWriter, FrameData
from physgaia_env.env import PhysGaiaEnv
from physgaia_env.render.camera import Camera
from physgaia_env.snapshot import POINT_RIGID_SURFACE, POINT_SMOKE_TRACER, SmokeVolume, Snapshot
from physgaia_env.tasks.metrics import DEFAULT_THRESHOLDS, score_trajectories, trajectory_distance
from physgaia_env.tasks.protocols import FORECAST_PROTOCOLS
from physgaia_env.wrappers.recording import RecordEpisode

T = 5
GRID = (6, 5, 4)
ORIGIN = np.array([-0.3, 0.0, -0.2])
CELL = 0.1
CAMERAS = ("train_0", "test_1", "test_2")
N_BALL = 3
SOURCE = 4  # rows per smoke source; source A owns rows N_BALL .. N_BALL + 3, source B the next 4
N = N_BALL + 2 * SOURCE
KINDS = np.array([POINT_RIGID_SURFACE] * N_BALL + [POINT_SMOKE_TRACER] * (2 * SOURCE), np.uint8)
BODY_ID = np.array([0] * N_BALL + [1] * (2 * SOURCE), np.int32)
LEAVER = N_BALL + 1  # a tracer of source A that leaves the domain at frame 3


def tracer_alive(t: int) -> np.ndarray:
    """Source A emits one tracer a frame from frame 0, source B one a frame from frame 1."""
    alive = np.zeros(N, bool)
    alive[:N_BALL] = True
    alive[N_BALL : N_BALL + min(t + 1, SOURCE)] = True
    alive[N_BALL + SOURCE : N_BALL + SOURCE + min(max(t, 0), SOURCE)] = True
    if t >= 3:
        alive[LEAVER] = False
    return alive


def positions_at(t: int) -> np.ndarray:
    rows = np.arange(N, dtype=np.float32)
    x = np.stack([0.01 * rows, 0.5 - 0.02 * t + 0 * rows, 0 * rows], axis=1).astype(np.float32)
    x[N_BALL:, 1] = 0.05 * t + 0.001 * rows[N_BALL:]  # tracers rise (unborn ones would hold their source: fine for the test)
    return x


def density_at(t: int) -> np.ndarray:
    """A Gaussian puff rising through the grid, exactly zero beyond 2 cells, with irregular low bits (bit-exactness)."""
    i, j, k = np.meshgrid(*(np.arange(n) + 0.5 for n in GRID), indexing="ij")
    r2 = (i - GRID[0] / 2) ** 2 + (j - 1.0 - 0.5 * t) ** 2 + (k - GRID[2] / 2) ** 2
    density = np.exp(-r2 / 2) * (1 + 1e-3 * np.sin(7.3 * i + 3.1 * j * k + t))
    density[r2 > 4] = 0.0
    return density.astype(np.float32)


def volumes_at(t: int) -> dict:
    return {"smoke": {"density": density_at(t), "origin_m": ORIGIN, "cell_m": CELL}}


def header(**changes) -> EpisodeHeader:
    values = dict(
        scene="Puff", source="simulation", seed=1, quality="draft", fps_hz=24.0, body_names=("ball", "smoke", "ground"),
        material_names=("air",),
        bodies=(BodyRecord("ball", "body"), BodyRecord("smoke", "body"),
                BodyRecord("ground", "collider", {"plane_normal": np.array([0.0, 1.0, 0.0]), "plane_offset_m": 0.0})),
    )
    return EpisodeHeader(**{**values, **changes})


def frame(t: int, **changes) -> FrameData:
    cameras = {name: Camera.from_look_at(name, (0.3 * k, 1.0, 3.0), (0.0, 0.5, 0.0), 40.0, 8, 6) for k, name in enumerate(CAMERAS)}
    values = dict(
        index=t, time_s=t / 24.0, cameras=cameras, images={"rgb": {name: np.full((6, 8, 3), 10 * t + k, np.uint8) for k, name in enumerate(CAMERAS)}},
        positions=positions_at(t), body_id=BODY_ID, material_id=np.zeros(N, np.int32), point_kind=KINDS, alive=tracer_alive(t),
        volumes=volumes_at(t),
    )
    return FrameData(**{**values, **changes})


def write(path, frames=None, **header_changes):
    with EpisodeWriter(path, header(**header_changes)) as writer:
        for data in frames if frames is not None else [frame(t) for t in range(T)]:
            writer.add_frame(data)
    return path


@pytest.fixture(scope="module")
def smoky(tmp_path_factory):
    return write(tmp_path_factory.mktemp("smoke") / "puff.h5")


def restamp(path, change) -> None:
    """Apply `change` to the open file and re-stamp the metadata checksum (consistent, wrong in one place)."""
    with h5py.File(path, "r+") as f:
        change(f)
        f.attrs["metadata_sha256"] = metadata_digest(f)


# ------------------------------------------------------------------------------ 1. volumes in episodes
def test_volumes_round_trip_bit_exact_with_their_grid_and_checksum(smoky):
    report = validate(smoky)
    assert report.ok, report.summary()
    episode = Episode(smoky, verify="data")
    assert episode.schema_version == "1.5" and episode.volume_bodies == ("smoke",)
    for t in range(T):
        density = episode.volume("smoke", t)
        assert density.dtype == np.float32 and density.shape == GRID
        assert density.tobytes() == density_at(t).tobytes()
    grid = episode.volume_grid("smoke")
    np.testing.assert_array_equal(grid["origin_m"], ORIGIN)
    assert grid["cell_m"] == CELL and grid["shape"] == GRID
    assert episode.verify_dataset("volumes/smoke/density") == episode.checksum("volumes/smoke/density")
    with h5py.File(smoky) as f:
        dataset = f["volumes/smoke/density"]
        assert dataset.chunks == (1, *GRID) and dataset.compression == "gzip" and dataset.shuffle
        assert f["volumes/smoke"].attrs["body_id"] == 1 and dataset.attrs["unit"] == "1"
    with pytest.raises(KeyError, match=r"no smoke volume for 'ball'.*volumes=True"):
        episode.volume("ball", 0)


def test_volumes_are_off_by_default(tmp_path):
    for volumes in (None, {}):
        path = write(tmp_path / f"plain_{volumes is None}.h5", [frame(t, volumes=volumes) for t in range(2)])
        with h5py.File(path) as f:
            assert "volumes" not in f
        episode = Episode(path, verify="data")
        assert episode.volume_bodies == ()
        assert validate(path).ok, validate(path).summary()


@pytest.mark.parametrize("change, message", [
    (lambda v: {"smoke": {**v["smoke"], "density": -v["smoke"]["density"] - 1}}, "cells that are NaN, inf or negative"),
    (lambda v: {"smoke": {**v["smoke"], "density": np.full(GRID, np.nan, np.float32)}}, "cells that are NaN, inf or negative"),
    (lambda v: {"smoke": {**v["smoke"], "density": np.zeros(GRID, np.int32)}}, "must be floats"),
    (lambda v: {"smoke": {**v["smoke"], "density": np.zeros((6, 5), np.float32)}}, r"3-D grid.*\(6, 5\)"),
    (lambda v: {"smoke": {**v["smoke"], "density": np.zeros((6, 5, 3), np.float32)}}, "the grid is fixed for an episode"),
    (lambda v: {"smoke": {**v["smoke"], "origin_m": ORIGIN + 0.1}}, "the grid is fixed for an episode"),
    (lambda v: {"smoke": {**v["smoke"], "cell_m": -1.0}}, "cell_m must be a positive cell size"),
    (lambda v: {"smoke": {"density": v["smoke"]["density"]}}, "must be a dict with density"),
    (lambda v: {"fog": v["smoke"]}, "'fog' is not a body of this episode"),
    (lambda v: None, "volumes must be given in every frame or in none"),
])
def test_the_writer_refuses_bad_volumes_and_leaves_no_file(tmp_path, change, message):
    with pytest.raises(ValueError, match=message):
        write(tmp_path / "bad.h5", [frame(0), frame(1, volumes=change(volumes_at(1)))])
    assert not list(tmp_path.glob("*.h5")) and not list(tmp_path.glob(".*partial"))


def _chunk(path, frame_index):
    with h5py.File(path) as f:
        info = f["volumes/smoke/density"].id.get_chunk_info_by_coord((frame_index, 0, 0, 0))
    return info.byte_offset, info.size


def test_corrupt_or_truncated_volumes_are_clear_errors_naming_the_file_and_the_fix(smoky, tmp_path):
    flipped = shutil.copy(smoky, tmp_path / "flipped.h5")
    offset, size = _chunk(flipped, 2)
    with open(flipped, "r+b") as handle:  # invert the middle third of frame 2's compressed chunk
        handle.seek(offset + size // 3)
        middle = handle.read(size // 3)
        handle.seek(offset + size // 3)
        handle.write(bytes(255 - b for b in middle))
    with pytest.raises(EpisodeFormatError, match=r"flipped.h5: dataset /volumes/smoke/density (cannot be read|does not match its SHA-256)"):
        Episode(flipped, verify="data").volume("smoke", 2)
    summary = validate(flipped).summary()
    assert "INVALID" in summary and ("SHA-256 mismatch" in summary or "truncated or corrupt" in summary), summary

    short = shutil.copy(smoky, tmp_path / "short.h5")
    restamp(short, lambda f: f["volumes/smoke/density"].resize(T - 1, axis=0))
    with pytest.raises(EpisodeFormatError, match=r"short.h5: dataset /volumes/smoke/density has shape \(4, 6, 5, 4\).*Regenerate"):
        Episode(short)
    with pytest.raises(EpisodeFormatError, match=r"short.h5: /volumes/smoke/density must be a float32 dataset of shape \(5, X, Y, Z\).*regenerate"):
        Episode(short, verify="none").volume("smoke", 0)
    assert "has shape (4, 6, 5, 4)" in validate(short).summary()

    negative = shutil.copy(smoky, tmp_path / "negative.h5")
    with h5py.File(negative, "r+") as f:
        f["volumes/smoke/density"][1, 0, 0, 0] = -0.5
    summary = validate(negative).summary()
    assert "negative smoke density in 1 cells" in summary and "volumes/smoke/density: SHA-256 mismatch" in summary
    with pytest.raises(EpisodeFormatError, match="negative.h5: dataset /volumes/smoke/density does not match its SHA-256"):
        Episode(negative, verify="data").volume("smoke", 1)

    no_grid = shutil.copy(smoky, tmp_path / "no_grid.h5")
    restamp(no_grid, lambda f: (f["volumes/smoke"].attrs.__delitem__("origin_m"), f["volumes/smoke"].attrs.__setitem__("cell_m", -1.0)))
    with pytest.raises(EpisodeFormatError, match=r"no_grid.h5: missing required attribute /volumes/smoke@origin_m.*cell_m must be a positive"):
        Episode(no_grid)
    assert "missing required attribute /volumes/smoke@origin_m" in validate(no_grid).summary()


def test_a_schema_1_4_file_reads_without_volumes(tmp_path):
    path = write(tmp_path / "old.h5", [frame(t, volumes=None) for t in range(2)])
    restamp(path, lambda f: f.attrs.__setitem__("schema_version", "1.4"))
    episode = Episode(path, verify="data")
    assert episode.schema_version == "1.4" and episode.volume_bodies == ()
    assert validate(path).ok, validate(path).summary()


def test_bytes_per_frame_of_a_64_cubed_plume_and_of_a_dense_random_field(tmp_path):
    """The figures quoted in `physgaia_env.data.schema` (gzip level 4, the writer's default): a plume compresses about
    40x, a dense random field hardly at all (lossless float32)."""
    grid, raw = (64, 64, 64), 64**3 * 4
    centres = np.arange(64) + 0.5
    i, j, k = np.meshgrid(centres, centres, centres, indexing="ij")

    def plume(t: int, sigma: float = 6.0) -> np.ndarray:
        """A Gaussian puff of 6 cells' sigma rising 2 cells a frame, exactly zero beyond 3 sigma (9 % of the cells)."""
        r2 = (i - 32) ** 2 + (j - 16 - 2 * t) ** 2 + (k - 32) ** 2
        return np.where(r2 <= (3 * sigma) ** 2, np.exp(-r2 / (2 * sigma**2)), 0.0).astype(np.float32)

    rng = np.random.default_rng(0)
    fields = {"plume": [plume(t) for t in range(4)], "dense": [rng.random(grid, dtype=np.float32) for _ in range(4)]}
    per_frame = {}
    for name, densities in fields.items():
        frames = [frame(t, volumes={"smoke": {"density": d, "origin_m": ORIGIN, "cell_m": CELL}})
                  for t, d in enumerate(densities)]
        path = write(tmp_path / f"{name}.h5", frames)
        with h5py.File(path) as f:
            per_frame[name] = f["volumes/smoke/density"].id.get_storage_size() / len(densities)
        assert Episode(path).volume("smoke", 3).tobytes() == densities[3].tobytes()
    print(f"bytes per frame of a 64^3 volume (raw {raw}): {per_frame}")
    assert per_frame["plume"] < raw / 20
    assert 0.7 * raw < per_frame["dense"] <= raw * 1.01


def test_the_env_option_is_checked_stored_and_shaped_like_info(make_block_scene):
    scene = make_block_scene()
    with pytest.raises(ValueError, match=r"volumes must be True .* or False, got 'yes'"):
        PhysGaiaEnv(scene, quality="draft", width=16, height=18, volumes="yes")
    env = PhysGaiaEnv(scene, quality="draft", width=16, height=18)
    assert env.volumes is False and env._init_args["volumes"] is False
    env = PhysGaiaEnv(scene, quality="draft", width=16, height=18, volumes=True)
    assert env._init_args["volumes"] is True
    density = density_at(0)
    snapshot = Snapshot(positions_m=np.zeros((1, 3), np.float32), velocities_m_s=np.zeros((1, 3), np.float32),
                        body_id=np.zeros(1, np.int32), material_id=np.zeros(1, np.int32), colors=np.zeros((1, 3), np.float32),
                        radius_m=0.01, volumes=(SmokeVolume(0, density, ORIGIN, CELL, (1.0, 1.0, 1.0), 10.0),))
    volumes = env._volumes(snapshot)
    assert list(volumes) == ["block"] and volumes["block"]["cell_m"] == CELL
    np.testing.assert_array_equal(volumes["block"]["origin_m"], ORIGIN)
    assert volumes["block"]["density"].dtype == np.float32 and volumes["block"]["density"].tobytes() == density.tobytes()
    assert volumes["block"]["density"] is not density  # a copy: infos kept across steps stay as they were
    assert env._volumes(dataclasses.replace(snapshot, volumes=())) == {}


def test_a_recorded_env_with_volumes_stores_what_info_gave(make_block_scene, tmp_path):
    env = PhysGaiaEnv(make_block_scene(), quality="draft", width=16, height=18, cameras=("train_0",), volumes=True)
    recorder = RecordEpisode(env, tmp_path)
    _, info = recorder.reset(seed=0)
    assert info["volumes"] == {}  # a scene without smoke: empty, not absent
    recorder.step(np.zeros(recorder.action_space.shape, np.float32))
    plain = recorder.finish()
    with h5py.File(plain) as f:
        assert "volumes" not in f
    world = env.world
    original = world.snapshot

    def smoky_snapshot():
        snap = original()
        return dataclasses.replace(snap, volumes=(SmokeVolume(0, density_at(world.frame), ORIGIN, CELL, (1.0, 1.0, 1.0), 10.0),))

    world.snapshot = smoky_snapshot
    try:
        infos = [recorder.reset(seed=1)[1]]
        for _ in range(2):
            infos.append(recorder.step(np.zeros(recorder.action_space.shape, np.float32))[4])
        path = recorder.finish()
    finally:
        del world.snapshot
        recorder.close()
    assert validate(path).ok, validate(path).summary()
    episode = Episode(path, verify="data")
    assert episode.volume_bodies == ("block",)
    for t, info in enumerate(infos):
        assert episode.volume("block", t).tobytes() == info["volumes"]["block"]["density"].tobytes() == density_at(t).tobytes()
    assert episode.volume_grid("block")["cell_m"] == CELL


def test_generation_records_volumes_only_when_asked(tmp_path, monkeypatch):
    options = dict(episodes=1, seed=0, quality="draft", out=tmp_path, width=16, height=18, cameras=None, observations=("rgb",),
                   frames=2, policy="zero")
    plain, = generation.plan("JellyParty", **options)
    assert "volumes" not in plain.settings() and not plain.volumes  # old settings records stay valid
    asked, = generation.plan("JellyParty", volumes=True, **options)
    assert asked.settings()["volumes"] is True
    with pytest.raises(ValueError, match="volumes must be True or False"):
        generation.plan("JellyParty", volumes="yes", **options)
    parser = argparse.ArgumentParser(prog="physgaia")
    add_subcommands(parser.add_subparsers(dest="command", required=True))
    seen = {}
    monkeypatch.setattr(generation, "generate", lambda scene, **kwargs: seen.update(kwargs) or [])
    for flags, expected in (([], False), (["--volumes"], True)):
        args = parser.parse_args(["generate", "JellyParty", "--episodes", "1", "--out", str(tmp_path), *flags])
        assert args.func(args) == 0 and seen["volumes"] is expected


# ------------------------------------------------------------------------------ 2. smoke tracers in the release layout
def birth_order() -> list[int]:
    """Tracer rows in order of birth (row order among those born at the same frame)."""
    born, order = np.zeros(N, bool), []
    for t in range(T):
        new = np.flatnonzero(tracer_alive(t) & ~born & (KINDS == POINT_SMOKE_TRACER))
        order += new.tolist()
        born[new] = True
    return order


def test_smoke_tracers_export_as_the_release_writes_smoke_and_import_back(smoky, tmp_path):
    release = export_release(smoky, tmp_path / "puff")
    order = birth_order()
    assert order[:3] == [N_BALL, N_BALL + 1, N_BALL + SOURCE]  # the sources' blocks interleave: row order is not birth order
    previous = []
    for t in range(T):
        entries = json.loads((release / f"particles/smoke/particles_frame_{t + 1:04d}.json").read_text())
        ids = [e["id"] for e in entries]
        rows = [order[i] for i in ids]
        assert rows == [r for r in order if tracer_alive(t)[r]]  # the tracers alive now, in birth order
        np.testing.assert_array_equal(np.array([e["position"] for e in entries], np.float32), positions_at(t)[rows])
        if t < 3:  # nobody has died yet: ids are the list indices, and the list only grows at its end
            assert ids == list(range(len(ids))) and ids[: len(previous)] == previous
        else:  # the tracer that left is dropped from the list; every other keeps its id
            assert ids == [i for i in range(len(ids) + 1) if i != order.index(LEAVER)]
        previous = ids
    ball = json.loads((release / "particles/ball/particles_frame_0001.json").read_text())
    assert [e["id"] for e in ball] == list(range(N_BALL))  # other bodies keep their canonical ids

    imported = Episode(import_release(release, tmp_path / "back.h5"), verify="data")
    assert validate(imported.path).ok, validate(imported.path).summary()
    assert imported.has_alive and sorted(imported.particle_ids.tolist()) == list(range(N))  # canonical ids restored
    original = Episode(smoky)
    for t in range(T):
        alive = imported.alive(t)
        rows = imported.particle_ids[: len(alive)][alive]
        assert sorted(rows.tolist()) == np.flatnonzero(tracer_alive(t)).tolist(), t
        np.testing.assert_array_equal(imported.positions(t)[alive], original.positions(t)[rows])
    np.testing.assert_array_equal(imported.point_kind, KINDS[imported.particle_ids])
    assert imported.volume_bodies == ("smoke",) and imported.volume_grid("smoke")["cell_m"] == CELL  # the sidecar keeps them
    np.testing.assert_array_equal(imported.volume_grid("smoke")["origin_m"], ORIGIN)
    for t in range(T):
        assert imported.volume("smoke", t).tobytes() == density_at(t).tobytes()


def test_a_release_smoke_folder_goes_through_import_and_export_unchanged(tmp_path):
    from test_data_release import _write_release

    folder = tmp_path / "smoke_box"
    _write_release(folder, {"smoke": (2, 4, 6)})
    episode = Episode(import_release(folder, tmp_path / "smoke.h5"))
    again = export_release(episode, tmp_path / "again")
    for frame_number in (1, 2, 3):
        name = f"particles/smoke/particles_frame_{frame_number:04d}.json"
        assert json.loads((again / name).read_text()) == json.loads((folder / name).read_text())


# ------------------------------------------------------------------------------ 3. scoring a growing tracer set
def growing_tracers() -> tuple[np.ndarray, np.ndarray]:
    """Scored frames of 6 tracers: rows 0, 1 alive at the first scored frame, 2, 3 born at frame 1, 4, 5 at frame 2,
    row 1 leaving at frame 2. Row r sits at x = r and rises 0.1 m a frame; rows that do not exist are NaN (an import)."""
    alive = np.zeros((4, 6), bool)
    alive[:, 0] = True
    alive[:2, 1] = True
    alive[1:, 2:4] = True
    alive[2:, 4:] = True
    t, r = np.meshgrid(np.arange(4), np.arange(6), indexing="ij")
    gt = np.stack([r, 0.1 * t, 0 * t], axis=-1).astype(np.float64)
    return np.where(alive[..., None], gt, np.nan), alive


def test_tracers_alive_at_the_first_scored_frame_are_scored_each_while_alive():
    assert "alive at the first scored frame" in FORECAST_PROTOCOLS["state-context/1"].scored_points
    gt, alive = growing_tracers()
    exact = np.nan_to_num(gt[:, :2], nan=100.0)  # rows 0 and 1; after row 1 leaves the prediction may be anywhere
    score = score_trajectories(exact, gt, gt_alive=alive)
    assert score.td_m == 0.0 and score.auop_mean == 0.0 and score.n_gt == 2  # the tracers born later are not scored
    assert score.extent_m == pytest.approx(1.0)  # the bounding box of the tracers alive at the first scored frame
    off = exact.copy()
    off[:, 0, 2] += 0.05  # row 0 off by 5 cm at every frame it is alive (all 4), row 1 exact while it lives (2)
    assert trajectory_distance(off, gt, gt_alive=alive) == pytest.approx(4 * 0.05 / 6)


def test_predictions_for_tracers_that_appear_later_are_matched_to_the_tracers_alive_at_the_first_scored_frame():
    gt, alive = growing_tracers()
    birth = np.where(alive[..., None], gt, np.array([1.0, 0.0, 0.0]) * np.arange(6)[None, :, None] + [0.0, 0.1, 0.0]
                     * np.arange(4)[:, None, None])  # a prediction for every row: the later ones start at their birth place
    score = score_trajectories(birth, gt, gt_alive=alive)
    # rows 2..5 (x = 2..5 at the first scored frame) match row 1 (x = 1), scored only while row 1 lives (frames 0, 1):
    # distances 1, 2, 3, 4 twice each, over 4 (row 0) + 2 (row 1) + 4 * 2 scored entries
    assert score.td_m == pytest.approx(2 * (1 + 2 + 3 + 4) / 14)
    for threshold in DEFAULT_THRESHOLDS:  # 1 m or more beyond every threshold (the extent is 1 m): 4 of 6 are outliers
        np.testing.assert_allclose(score.outlier_curve[threshold], 100 * 4 / 6)
    unborn = birth.copy()
    unborn[0, 2:] = np.nan  # no position before birth: a prediction must place every point it holds at every frame
    with pytest.raises(ValueError, match=r"pred contains 12 non-finite values.*frame 0"):
        score_trajectories(unborn, gt, gt_alive=alive)


def test_a_recorded_tracer_set_scores_zero_against_itself(smoky):
    positions, alive = Episode(smoky).trajectories(1, T)  # scored frames 1 .. 4
    tracers = np.flatnonzero(Episode(smoky).point_kind == POINT_SMOKE_TRACER)
    gt, gt_alive = positions[:, tracers], alive[:, tracers]
    first = np.flatnonzero(gt_alive[0])
    score = score_trajectories(gt[:, first], gt, gt_alive=gt_alive)
    assert score.td_m == 0.0 and score.auop_mean == 0.0 and score.n_gt == len(first) == int(tracer_alive(1)[tracers].sum())
