"""Growing point sets in the env (a tiny fake world stands in for the FLIP solver): info["alive"] and point tracks."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from physgaia_env.data import Episode, validate
from physgaia_env.env import PhysGaiaEnv
from physgaia_env.render.tracks import query_points, track_points
from physgaia_env.snapshot import POINT_LIQUID, Snapshot
from physgaia_env.wrappers.recording import RecordEpisode

from test_point_tracks import camera

N_ROWS = 6
BIRTHS = (2, 4, 6)  # rows alive at frames 0, 1, 2: two born per frame


class FakeWorld:
    """The World interface the env reads, with a point set that grows by two rows a frame (birth order)."""

    def __init__(self, grow: bool = True):
        self.grow, self.frame, self.n_particles = grow, 0, N_ROWS

    def reset(self, scene, seed):
        self.frame = 0

    def advance(self, action):
        self.frame += 1

    def telemetry(self):
        return {}

    def family(self, name):  # what the recorder and the point tracks read of the solver
        return SimpleNamespace(solver=SimpleNamespace(dx=0.05, model=SimpleNamespace(spacing_m=0.025)))

    def snapshot(self) -> Snapshot:
        positions = np.zeros((N_ROWS, 3), np.float32)
        positions[:, 0] = np.linspace(-0.05, 0.05, N_ROWS)
        positions[:, 1] = 0.3
        alive = np.arange(N_ROWS) < BIRTHS[min(self.frame, len(BIRTHS) - 1)]
        return Snapshot(
            positions_m=positions, velocities_m_s=np.zeros_like(positions), body_id=np.zeros(N_ROWS, np.int32),
            material_id=np.zeros(N_ROWS, np.int32), colors=np.ones((N_ROWS, 3), np.float32), radius_m=0.01,
            point_kind=np.full(N_ROWS, POINT_LIQUID, np.uint8), alive=alive if self.grow else None,
        )


class FakeRenderer:
    def render(self, snapshot, cameras, kinds):
        return {kind: {name: np.zeros((cam.height, cam.width) + ((3,) if kind == "rgb" else ()), np.float32)
                       for name, cam in cameras.items()} for kind in kinds}


def fake_env(grow: bool = True, point_tracks=None) -> PhysGaiaEnv:
    env = PhysGaiaEnv("Ice", quality="draft", width=16, height=18, cameras="test_1", point_tracks=point_tracks)
    env._parts = (FakeWorld(grow), FakeRenderer())  # no Taichi: the env reads only this interface
    return env


def test_info_carries_alive_only_for_a_growing_point_set():
    env = fake_env()
    _, info = env.reset(seed=0)
    assert info["alive"].dtype == np.bool_ and info["alive"].tolist() == [True, True, False, False, False, False]
    _, _, _, _, info = env.step(np.zeros(env.action_space.shape))
    assert info["alive"].sum() == 4 and info["point_kind"].tolist() == [POINT_LIQUID] * N_ROWS
    _, info = fake_env(grow=False).reset(seed=0)
    assert "alive" not in info  # fixed point sets: info as before


def test_full_track_set_keeps_ids_and_counts_as_points_are_born():
    env = fake_env(point_tracks="all")
    _, info = env.reset(seed=0)
    seen = []
    for _ in BIRTHS:
        tracks = info["tracks"]["test_1"]
        np.testing.assert_array_equal(tracks["ids"], np.arange(N_ROWS))  # ids are rows: stable while points are added
        assert tracks["uv_px"].shape == (N_ROWS, 2) and tracks["visible"].shape == (N_ROWS,)
        unborn = ~info["alive"]
        assert not tracks["visible"][unborn].any() and np.isnan(tracks["uv_px"][unborn]).all()
        assert np.isfinite(tracks["uv_px"][~unborn]).all()
        seen.append(int(tracks["visible"].sum()))
        _, _, _, _, info = env.step(np.zeros(env.action_space.shape))
    assert seen == list(BIRTHS)  # every born point is in view (nothing drawn in front of it)


def test_a_sampled_query_set_is_drawn_among_the_points_alive_at_the_query_frame():
    env = fake_env(point_tracks=3)
    _, info = env.reset(seed=0)
    np.testing.assert_array_equal(info["tracks"]["test_1"]["ids"], [0, 1])  # only 2 alive at reset: all of them
    alive = np.array([True, False, True, True, False, True, False, True])
    for seed in range(5):
        ids = query_points(8, 3, seed, 0, alive)
        assert len(ids) == 3 and alive[ids].all() and (np.diff(ids) > 0).all()
    np.testing.assert_array_equal(query_points(8, 3, 2, 1, np.ones(8, bool)), query_points(8, 3, 2, 1))  # all alive: same draw
    with pytest.raises(ValueError, match="one entry per point"):
        query_points(8, 3, 0, 0, np.ones(5, bool))


def test_a_row_that_is_not_alive_is_not_visible():
    points = np.array([[0.0, 0.0, 0.5], [0.0, 0.0, 0.5]])
    tracks = track_points(points, camera(), np.zeros((48, 64)), 0.02, alive=np.array([True, False]))
    assert tracks.visible.tolist() == [True, False] and np.isnan(tracks.uv_px[1]).all() and np.isfinite(tracks.uv_px[0]).all()
    with pytest.raises(ValueError, match="alive must be a boolean array"):
        track_points(points, camera(), np.zeros((48, 64)), 0.02, alive=np.array([1, 0]))


def test_the_recorder_stores_the_mask_and_the_tracks_of_a_growing_set(tmp_path):
    recorder = RecordEpisode(fake_env(point_tracks="all"), tmp_path)
    recorder.reset(seed=0)
    for _ in BIRTHS[1:]:
        recorder.step(np.zeros(recorder.action_space.shape))
    episode = Episode(recorder.finish(), verify="data")
    assert validate(episode.path).ok, validate(episode.path).summary()
    expected = np.arange(N_ROWS)[None, :] < np.array(BIRTHS)[:, None]
    np.testing.assert_array_equal(episode.alive(), expected)
    np.testing.assert_array_equal(episode.tracks("test_1")["visible"], expected)
    np.testing.assert_array_equal(episode.point_kind, [POINT_LIQUID] * N_ROWS)
