"""Episode files: RecordEpisode -> Episode round trip, validate, and clear errors for bad files."""

from __future__ import annotations

import pickle
import re
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest

from physgaia_env.data import Episode, EpisodeFormatError, schema, validate
from physgaia_env.data.writer import EpisodeHeader, EpisodeWriter, FrameData, partial_path
from physgaia_env.env import PhysGaiaEnv
from physgaia_env.render.camera import Camera
from physgaia_env.wrappers.recording import RecordEpisode

WIDTH, HEIGHT, STEPS, SEED = 32, 36, 3, 7
DOCS = Path(__file__).resolve().parents[1] / "docs" / "dataset.md"


@pytest.fixture(scope="module")
def env():
    return PhysGaiaEnv("JellyParty", quality="draft", width=WIDTH, height=HEIGHT, observations=("rgb", "depth", "mask"))


@pytest.fixture(scope="module")
def recorded(env, tmp_path_factory):
    """One tiny episode recorded through the wrapper, with everything the env returned."""
    recorder = RecordEpisode(env, tmp_path_factory.mktemp("episodes"), metadata={"purpose": "test"})
    obs, info = recorder.reset(seed=SEED)
    frames, actions = [(obs, info)], []
    for step in range(STEPS):
        action = np.full(recorder.action_space.shape, 0.25 * (step + 1), np.float32)
        obs, _, _, _, info = recorder.step(action)
        frames.append((obs, info))
        actions.append(action)
    path = recorder.finish()
    return path, frames, np.stack(actions)


def test_round_trip_reproduces_what_the_env_returned(recorded):
    path, frames, actions = recorded
    episode = Episode(path)
    first_info = frames[0][1]
    assert len(episode) == len(frames) == STEPS + 1
    assert (episode.scene, episode.seed, episode.quality, episode.source) == ("JellyParty", SEED, "draft", "simulation")
    assert episode.parameters == first_info["parameters"]
    assert episode.body_names == first_info["body_names"] and episode.material_names == first_info["material_names"]
    assert episode.metadata["purpose"] == "test" and episode.metadata["recorder"]["width"] == WIDTH
    assert episode.solver_settings["grid_cells"] == 32 and episode.solver_settings["quality"] == "draft"
    assert episode.attributes["end_reason"] == "stopped"
    np.testing.assert_array_equal(episode.actions, actions)
    for frame, (obs, info) in enumerate(frames):
        for kind in ("rgb", "depth", "mask"):
            for camera, image in obs[kind].items():
                np.testing.assert_array_equal(episode.image(kind, camera, frame), image)
        np.testing.assert_array_equal(episode.positions(frame), info["positions"])
        np.testing.assert_array_equal(episode.velocities(frame), info["velocities"])
        assert episode.time_s[frame] == info["time_s"] and episode.frame_indices[frame] == info["frame"]
        cameras = episode.cameras(frame)
        assert list(cameras) == list(info["cameras"])
        for name, camera in cameras.items():
            assert isinstance(camera, Camera)
            np.testing.assert_array_equal(camera.world_to_camera, info["cameras"][name]["world_to_camera"])
            np.testing.assert_array_equal(camera.intrinsics, info["cameras"][name]["intrinsics"])
            np.testing.assert_allclose(camera.camera_to_world_opengl, info["cameras"][name]["camera_to_world_opengl"])
    np.testing.assert_array_equal(episode.body_id, first_info["body_id"])
    np.testing.assert_array_equal(episode.material_id, first_info["material_id"])
    np.testing.assert_array_equal(episode.particle_ids, np.arange(episode.n_particles))
    for step, (_, info) in enumerate(frames[1:]):
        for key, value in info["telemetry"].items():
            np.testing.assert_array_equal(episode.telemetry[key][step], value)
    assert episode.positions().shape == (STEPS + 1, episode.n_particles, 3)


def test_bodies_colliders_and_units_are_stored(recorded):
    path, _, _ = recorded
    episode = Episode(path)
    vertices, faces = episode.mesh("jelly_0")
    assert vertices.shape[1] == 3 and faces.max() < len(vertices)
    ground = episode.body("ground")
    assert ground["kind"] == "collider" and np.allclose(ground["plane_normal"], (0, 1, 0)) and episode.mesh("ground") is None
    assert episode.particle_color.shape == (episode.n_particles, 3)
    with h5py.File(path) as f:
        assert f["parameters/jelly"].attrs["youngs_modulus_pa"] == episode.parameters["jelly"]["youngs_modulus_pa"]
        assert f["particles/positions"].attrs["unit"] == "m" and f["telemetry/kinetic_energy_j"].attrs["unit"] == "J"
        assert f["cameras/train_0"].attrs["convention"] == "opencv_world_to_camera"
        assert f["images/rgb/train_0"].chunks == (1, HEIGHT, WIDTH, 3) and f["images/rgb/train_0"].compression == "gzip"


def test_recorded_file_validates(recorded):
    report = validate(recorded[0])
    assert report.ok, report.summary()
    assert report.datasets_checked > 40 and "OK" in report.summary()


def test_episode_is_lazy_and_picklable(recorded):
    episode = Episode(recorded[0])
    clone = pickle.loads(pickle.dumps(episode))
    np.testing.assert_array_equal(clone.rgb("test_2", 2), episode.rgb("test_2", 2))
    with pytest.raises(KeyError, match="cameras"):
        episode.rgb("train_9", 0)
    with pytest.raises(IndexError, match=r"\[0, 4\)"):
        episode.rgb("train_0", 4)


def test_wrapper_discards_the_episode_when_the_env_raises(env, tmp_path):
    recorder = RecordEpisode(env, tmp_path)
    recorder.reset(seed=0)
    with pytest.raises(ValueError, match="action must have shape"):
        recorder.step(np.zeros(99))
    assert list(tmp_path.iterdir()) == []


def test_docs_describe_every_schema_field():
    text = DOCS.read_text(encoding="utf-8")
    missing = [f.path for f in schema.FIELDS if f"`{f.path}`" not in text]
    assert not missing, f"docs/dataset.md lacks {missing}"
    assert f"`{schema.SCHEMA_VERSION}`" in text


# ------------------------------------------------------------------------------ bad files
def test_truncated_file_gives_a_clear_error(recorded, tmp_path):
    data = recorded[0].read_bytes()
    truncated = tmp_path / "truncated.h5"
    truncated.write_bytes(data[: len(data) // 2])
    with pytest.raises(EpisodeFormatError, match="truncated or corrupt"):
        Episode(truncated)
    report = validate(truncated)
    assert not report.ok and "truncated or corrupt" in report.summary()


def test_modified_and_corrupted_data_fail_validation(recorded, tmp_path):
    modified = tmp_path / "modified.h5"
    shutil.copy(recorded[0], modified)
    with h5py.File(modified, "r+") as f:
        f["particles/positions"][1, 0] = [9.0, 9.0, 9.0]
    assert any("particles/positions: SHA-256 mismatch" in p for p in validate(modified).problems)

    corrupted = tmp_path / "corrupted.h5"
    shutil.copy(recorded[0], corrupted)
    with h5py.File(recorded[0]) as f:
        chunk = f["images/rgb/train_0"].id.get_chunk_info(1)
    with open(corrupted, "r+b") as handle:
        handle.seek(chunk.byte_offset + chunk.size // 2)
        handle.write(b"\xff" * 16)
    report = validate(corrupted)
    assert any("images/rgb/train_0" in p or "truncated or corrupt" in p for p in report.problems), report.summary()


def test_foreign_and_unfinished_files_are_named_as_such(recorded, tmp_path):
    text = tmp_path / "notes.h5"
    text.write_text("not hdf5")
    with pytest.raises(EpisodeFormatError, match="not an HDF5 file"):
        Episode(text)
    foreign = tmp_path / "foreign.h5"
    with h5py.File(foreign, "w") as f:
        f["data"] = np.arange(3)
    with pytest.raises(EpisodeFormatError, match="not a PhysGaia-Env episode"):
        Episode(foreign)
    unfinished = tmp_path / "unfinished.h5"
    shutil.copy(recorded[0], unfinished)
    with h5py.File(unfinished, "r+") as f:
        f.attrs["complete"] = False
    assert "not completed" in validate(unfinished).summary()
    assert "no such file" in validate(tmp_path / "missing.h5").summary()


def test_schema_violations_are_listed(recorded, tmp_path):
    broken = tmp_path / "broken.h5"
    shutil.copy(recorded[0], broken)
    with h5py.File(broken, "r+") as f:
        del f["particles/body_id"]
        f["extra"] = np.zeros(2)
    summary = validate(broken).summary()
    assert "missing required dataset /particles/body_id" in summary and "unexpected dataset /extra" in summary


# ------------------------------------------------------------------------------ writer
def _camera(name: str) -> Camera:
    return Camera.from_look_at(name, (0.0, 1.0, 3.0), (0.0, 0.0, 0.0), 40.0, 8, 6)


def _header(**changes) -> EpisodeHeader:
    values = dict(scene="Synthetic", source="physgaia_release", seed=None, quality="release", fps_hz=24.0, body_names=("smoke",))
    return EpisodeHeader(**{**values, **changes})


def _frame(t: int, n: int) -> FrameData:
    positions = np.arange(3 * n, dtype=np.float32).reshape(n, 3) + t
    return FrameData(
        index=t, time_s=t / 24.0, cameras={"train_0": _camera("train_0")}, images={"rgb": {"train_0": np.full((6, 8, 3), t, np.uint8)}},
        positions=positions, body_id=np.zeros(n, np.int32), material_id=np.full(n, -1, np.int32),
    )


def test_growing_particle_counts_round_trip(tmp_path):
    path = tmp_path / "smoke.h5"
    counts = (0, 2, 5, 5)
    with EpisodeWriter(path, _header()) as writer:
        for t, n in enumerate(counts):
            writer.add_frame(_frame(t, n))
    episode = Episode(path)
    np.testing.assert_array_equal(episode.particle_counts, counts)
    for t, n in enumerate(counts):
        np.testing.assert_array_equal(episode.positions(t), _frame(t, n).positions)
    everything = episode.positions()
    assert everything.shape == (4, 5, 3) and np.isnan(everything[1, 2:]).all() and np.isnan(everything[0]).all()
    assert episode.parameters == {} and episode.seed is None and episode.telemetry == {} and episode.actions is None
    assert validate(path).ok, validate(path).summary()


def test_writer_leaves_no_file_when_interrupted(tmp_path):
    path = tmp_path / "episode.h5"
    with pytest.raises(KeyboardInterrupt):
        with EpisodeWriter(path, _header()) as writer:
            writer.add_frame(_frame(0, 3))
            assert partial_path(path).exists() and not path.exists()
            raise KeyboardInterrupt
    assert list(tmp_path.iterdir()) == []


def test_writer_rejects_inconsistent_frames(tmp_path):
    writer = EpisodeWriter(tmp_path / "episode.h5", _header())
    writer.add_frame(_frame(0, 3))
    with pytest.raises(ValueError, match=re.escape("rows never disappear")):
        writer.add_frame(_frame(1, 2))
    assert list(tmp_path.iterdir()) == []  # a failed frame aborts the whole file
