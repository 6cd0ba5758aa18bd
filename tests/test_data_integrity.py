"""Integrity of episode files: the metadata checksum, verification on read, and errors that name the file."""

from __future__ import annotations

import json
import shutil
import warnings

import h5py
import numpy as np
import pytest

from physgaia_env.data import Episode, EpisodeFormatError, validate
from physgaia_env.data.torch_datasets import MultiViewFrameDataset, TrajectoryWindowDataset, compute_normalization
from physgaia_env.data.writer import EpisodeHeader, EpisodeWriter, FrameData
from physgaia_env.render.camera import Camera

N, T = 64, 10


def _write(path) -> None:
    """A small simulated-looking episode: parameters, two bodies, velocities, rgb and masks."""
    header = EpisodeHeader(
        scene="Synthetic", source="simulation", seed=3, quality="draft", fps_hz=24.0, body_names=("a", "b"),
        material_names=("jelly",), parameters={"jelly": {"youngs_modulus_pa": 8e4, "poissons_ratio": 0.45}},
    )
    camera = Camera.from_look_at("train_0", (0.0, 1.0, 3.0), (0.0, 0.0, 0.0), 40.0, 8, 6)
    rng = np.random.default_rng(0)
    start = rng.uniform(-0.1, 0.1, (N, 3)).astype(np.float32)
    with EpisodeWriter(path, header) as writer:
        for t in range(T):
            writer.add_frame(FrameData(
                index=t, time_s=t / 24.0, cameras={"train_0": camera},
                images={"rgb": {"train_0": np.full((6, 8, 3), t, np.uint8)}, "mask": {"train_0": np.zeros((6, 8), np.int32)}},
                positions=start + np.float32(0.01 * t), body_id=np.repeat(np.arange(2, dtype=np.int32), N // 2),
                material_id=np.zeros(N, np.int32), velocities=np.full((N, 3), 0.24, np.float32),
            ))


@pytest.fixture(scope="module")
def original(tmp_path_factory):
    path = tmp_path_factory.mktemp("integrity") / "episode.h5"
    _write(path)
    return path


@pytest.fixture
def copy(original, tmp_path):
    def make(name="copy.h5"):
        target = tmp_path / name
        shutil.copy(original, target)
        return target

    return make


def test_a_fresh_file_verifies(original):
    episode = Episode(original, verify="data")
    assert episode.metadata_verified and validate(original).ok
    assert episode.verify_dataset("particles/positions") == episode.checksum("particles/positions")


# ------------------------------------------------------------------------------ the metadata checksum
@pytest.mark.parametrize("name, value", [
    ("parameters_json", json.dumps({"jelly": {"youngs_modulus_pa": 1e6, "poissons_ratio": 0.45}})),
    ("seed", 4),
    ("fps_hz", 30.0),
    ("body_names", ["b", "a"]),
])
def test_edited_root_attributes_fail_validation_and_reading(copy, name, value):
    path = copy()
    with h5py.File(path, "r+") as f:
        f.attrs[name] = value
    assert any("metadata checksum mismatch" in problem for problem in validate(path).problems), validate(path).summary()
    with pytest.raises(EpisodeFormatError, match=f"{path}.*metadata checksum mismatch"):
        Episode(path)
    assert Episode(path, verify="none").attributes[name] is not None  # salvage stays possible


def test_an_edited_group_attribute_is_covered_too(copy):
    path = copy()
    with h5py.File(path, "r+") as f:
        f["parameters/jelly"].attrs["youngs_modulus_pa"] = 1e6
    with pytest.raises(EpisodeFormatError, match="metadata checksum mismatch"):
        Episode(path)


def test_schema_1_0_files_read_as_unverified_and_1_1_files_need_the_checksum(copy):
    old = copy("old.h5")
    with h5py.File(old, "r+") as f:
        del f.attrs["metadata_sha256"]
        f.attrs["schema_version"] = "1.0"
    report = validate(old)
    assert report.ok and any("unverified" in note for note in report.notes) and "unverified" in report.summary()
    with pytest.warns(UserWarning, match="unverified"):
        episode = Episode(old)
    assert episode.metadata_verified is False and len(episode) == T

    stripped = copy("stripped.h5")
    with h5py.File(stripped, "r+") as f:
        del f.attrs["metadata_sha256"]
    assert any("metadata_sha256" in problem for problem in validate(stripped).problems)
    with pytest.raises(EpisodeFormatError, match="metadata checksum"):
        Episode(stripped)


# ------------------------------------------------------------------------------ corruptions: named errors, never raw h5py ones
def _delete(name):
    def damage(f):
        del f[name]
    return damage


def _short_positions(f):
    f["particles/positions"].resize(T - 7, axis=0)


def _wrong_dtype_id(f):
    del f["particles/id"]
    f["particles/id"] = np.zeros(N - 1, np.int64)


CORRUPTIONS = {
    "no positions": _delete("particles/positions"),
    "no times": _delete("frames/time_s"),
    "no counts": _delete("particles/count"),
    "no body ids": _delete("particles/body_id"),
    "no cameras": _delete("cameras"),
    "no intrinsics": _delete("cameras/train_0/intrinsics"),
    "short positions": _short_positions,
    "short ids": _wrong_dtype_id,
}


def _read_everything(episode: Episode) -> None:
    len(episode), episode.time_s, episode.frame_indices, episode.parameters, episode.body_names
    episode.positions(), episode.positions(3), episode.positions_block(0, 5), episode.velocities(2)
    episode.body_id, episode.material_id, episode.particle_ids, episode.particle_counts
    episode.cameras(1), episode.rgb("train_0", 2), episode.mask("train_0", 2), episode.telemetry


@pytest.mark.parametrize("kind", sorted(CORRUPTIONS))
def test_damaged_files_give_errors_naming_the_file(copy, kind):
    path = copy()
    with h5py.File(path, "r+") as f:
        CORRUPTIONS[kind](f)
    with pytest.raises(EpisodeFormatError, match=str(path)):  # caught when opening, by the structure check
        _read_everything(Episode(path))
    if kind != "short ids":  # a shape is only checked by verification; reading a short array itself succeeds
        with pytest.raises(EpisodeFormatError, match=str(path)):  # without it, by the accessor that trips over it
            _read_everything(Episode(path, verify="none"))
    assert not validate(path).ok


def test_a_corrupt_chunk_is_named_with_file_and_dataset(copy, original):
    path = copy()
    with h5py.File(original) as f:
        chunk = f["particles/positions"].id.get_chunk_info(4)
    with open(path, "r+b") as handle:
        handle.seek(chunk.byte_offset)
        handle.write(b"\xff" * chunk.size)
    episode = Episode(path)  # metadata and shapes are intact
    with pytest.raises(EpisodeFormatError, match=f"{path}: dataset /particles/positions cannot be read"):
        episode.positions()


def test_a_truncated_file_is_named(copy):
    path = copy()
    data = path.read_bytes()
    path.write_bytes(data[: len(data) * 2 // 3])
    with pytest.raises(EpisodeFormatError, match=str(path)):
        _read_everything(Episode(path))


def test_verify_data_catches_changed_values_on_first_read(copy):
    path = copy()
    with h5py.File(path, "r+") as f:
        f["particles/positions"][5, 0] = [1.0, 2.0, 3.0]
    assert Episode(path).positions(5)[0].tolist() == [1.0, 2.0, 3.0]  # the cheap default does not read data
    with pytest.raises(EpisodeFormatError, match=f"{path}: dataset /particles/positions does not match its SHA-256"):
        Episode(path, verify="data").positions(0)
    with pytest.raises(ValueError, match="verify must be one of"):
        Episode(path, verify="yes")


# ------------------------------------------------------------------------------ torch datasets
def test_torch_datasets_refuse_damaged_files_by_name(copy):
    short = copy("short.h5")
    with h5py.File(short, "r+") as f:
        _short_positions(f)
    with pytest.raises(EpisodeFormatError, match=f"{short}.*particles/positions has shape"):
        TrajectoryWindowDataset([short], input_frames=2, output_frames=2)  # was: windows with (0, 64, 3) targets
    tampered = copy("tampered.h5")
    with h5py.File(tampered, "r+") as f:
        f["particles/positions"][6] += 1.0
    dataset = TrajectoryWindowDataset([tampered], input_frames=2, output_frames=2, verify="data")
    with pytest.raises(EpisodeFormatError, match="does not match its SHA-256"):
        dataset[0]
    with pytest.raises(EpisodeFormatError, match=str(tampered)):
        compute_normalization([tampered])
    edited = copy("edited.h5")
    with h5py.File(edited, "r+") as f:
        f.attrs["fps_hz"] = 48.0
    for make in (lambda: TrajectoryWindowDataset([edited]), lambda: MultiViewFrameDataset([edited])):
        with pytest.raises(EpisodeFormatError, match=f"{edited}.*metadata checksum mismatch"):
            make()


def test_intact_files_pass_every_torch_check(original):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        window = TrajectoryWindowDataset([original], input_frames=2, output_frames=2, verify="data")[0]
    assert window["target_positions"].shape == (2, N, 3)
    assert compute_normalization([original]).samples > 0
