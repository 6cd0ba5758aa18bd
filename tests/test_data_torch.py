"""PyTorch datasets: trajectory windows, normalisation on the train split, multi-view frames, workers."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from physgaia_env.data import Episode, generate
from physgaia_env.data.torch_datasets import (
    HISTORY_FRAMES,
    MultiViewFrameDataset,
    NormalizationStats,
    TrajectoryWindowDataset,
    compute_normalization,
    split_episodes,
)

FRAMES = 6


@pytest.fixture(scope="module")
def paths(tmp_path_factory):
    return generate("JellyParty", episodes=2, out=tmp_path_factory.mktemp("episodes"), quality="draft", width=32, height=36,
                    frames=FRAMES, workers=0, progress=False)


def test_windows_hold_positions_and_finite_differences(paths):
    dataset = TrajectoryWindowDataset(paths, input_frames=2, output_frames=2)
    assert len(dataset) == 2 * (FRAMES - HISTORY_FRAMES - 4 + 1)
    sample = dataset[1]
    episode = Episode(paths[int(sample["episode"])])
    start, dt = int(sample["start"]), 1.0 / episode.fps_hz
    x = episode.positions()[start - 2 : start + 4].astype(np.float64)
    v = np.diff(x, axis=0) / dt
    a = np.diff(v, axis=0) / dt
    np.testing.assert_allclose(sample["positions"].numpy(), x[2:4], rtol=1e-6)
    np.testing.assert_allclose(sample["target_positions"].numpy(), x[4:6], rtol=1e-6)
    np.testing.assert_allclose(sample["velocities"].numpy(), v[1:3], rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(sample["target_velocities"].numpy(), v[3:5], rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(sample["target_accelerations"].numpy(), a[2:4], rtol=1e-3, atol=1e-2)
    assert sample["material_features"].shape == (episode.n_particles, len(dataset.feature_names))
    assert dataset.feature_names[0] == "material=jelly" and torch.all(sample["material_features"][:, 0] == 1)
    column = dataset.feature_names.index("youngs_modulus_pa")
    assert sample["material_features"][0, column] == pytest.approx(np.log10(1 + episode.parameters["jelly"]["youngs_modulus_pa"]))
    np.testing.assert_allclose(sample["time_s"].numpy(), episode.time_s[start : start + 4])


def test_subsampling_noise_and_determinism(paths):
    clean = TrajectoryWindowDataset(paths, input_frames=2, particles=100, seed=3)
    noisy = TrajectoryWindowDataset(paths, input_frames=2, particles=100, seed=3, noise_std_m=1e-3)
    a, b = clean[0], noisy[0]
    assert a["positions"].shape == (2, 100, 3) and torch.equal(a["particle_index"], b["particle_index"])
    assert torch.equal(a["particle_index"], clean[1]["particle_index"])  # same rows for every window of an episode
    assert not torch.equal(a["positions"], b["positions"]) and torch.equal(a["target_positions"], b["target_positions"])
    assert float((a["positions"] - b["positions"]).std()) == pytest.approx(1e-3, rel=0.2)
    assert all(torch.equal(b[k], noisy[0][k]) for k in b)  # a function of the index
    noisy.set_epoch(1)
    assert not torch.equal(noisy[0]["positions"], b["positions"])
    with pytest.raises(ValueError, match="fewer than particles"):
        TrajectoryWindowDataset(paths, input_frames=2, particles=10**6)[0]
    with pytest.raises(ValueError, match="frames a window needs"):
        TrajectoryWindowDataset(paths, input_frames=FRAMES)


def test_normalisation_uses_the_train_split_only(paths, tmp_path):
    split = split_episodes(paths, fractions=(0.5, 0.5, 0.0), seed=0)
    assert sorted(split["train"] + split["val"]) == sorted(paths) and not split["test"]
    stats = compute_normalization(split["train"])
    assert stats.episodes == tuple(p.name for p in split["train"])
    stats.save(tmp_path / "stats.json")
    assert NormalizationStats.load(tmp_path / "stats.json", train_paths=split["train"]) == stats
    with pytest.raises(ValueError, match="another training split"):
        NormalizationStats.load(tmp_path / "stats.json", train_paths=split["val"])
    raw = TrajectoryWindowDataset(split["val"], input_frames=2)[0]
    normalised = TrajectoryWindowDataset(split["val"], input_frames=2, normalization=stats)[0]
    t = stats.tensors()
    torch.testing.assert_close(normalised["velocities"], (raw["velocities"] - t["velocity_mean"]) / t["velocity_std"])
    torch.testing.assert_close(normalised["target_accelerations"], (raw["target_accelerations"] - t["acceleration_mean"]) / t["acceleration_std"])
    torch.testing.assert_close(normalised["positions"], raw["positions"])


def test_multiview_frames(paths):
    dataset = MultiViewFrameDataset(paths, split="test")
    assert len(dataset) == 2 * 2 * FRAMES  # episodes x test cameras x frames
    sample = dataset[FRAMES + 2]  # episode 0, test_2, frame 2
    episode = Episode(paths[0])
    assert sample["camera"] == "test_2" and int(sample["frame"]) == 2
    torch.testing.assert_close(sample["rgb"], torch.from_numpy(episode.rgb("test_2", 2)).permute(2, 0, 1).float() / 255)
    camera = episode.camera("test_2", 2)
    torch.testing.assert_close(sample["world_to_camera"], torch.tensor(camera.world_to_camera, dtype=torch.float32))
    assert float(sample["time"]) == pytest.approx(2 / (FRAMES - 1))
    assert len(MultiViewFrameDataset(paths, cameras=["train_0"])) == 2 * FRAMES


def _batches(dataset, workers):
    loader = DataLoader(dataset, batch_size=3, shuffle=True, num_workers=workers, generator=torch.Generator().manual_seed(0))
    return list(loader)


def _equal(a, b) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) if torch.is_tensor(a[k]) else a[k] == b[k] for k in a)


@pytest.mark.parametrize("kind", ["windows", "frames"])
def test_two_workers_yield_the_same_batches_as_none(paths, kind):
    if kind == "windows":
        dataset = TrajectoryWindowDataset(paths, input_frames=2, particles=64, noise_std_m=1e-3)
    else:
        dataset = MultiViewFrameDataset(paths, kinds=("rgb",))
    serial, parallel = _batches(dataset, 0), _batches(dataset, 2)
    assert len(serial) == len(parallel) > 1
    assert all(_equal(a, b) for a, b in zip(serial, parallel))
