"""`physgaia evaluate`, prediction files, and recording parameter-inference splits."""

from __future__ import annotations

import json

import numpy as np
import pytest

from physgaia_env.cli import main
from physgaia_env.data import Episode
from physgaia_env.data.generation import generate, plan
from physgaia_env.tasks import InferenceTask, episode_spec
from physgaia_env.tasks.prediction_files import (
    PredictionFileError,
    read_forecast,
    read_parameters,
    write_forecast,
    write_parameters,
)


@pytest.mark.parametrize("suffix", [".npz", ".h5"])
def test_prediction_files_round_trip(tmp_path, suffix):
    positions = np.random.default_rng(0).normal(size=(48, 7, 3)).astype(np.float32)
    path = write_forecast(tmp_path / f"f{suffix}", positions, model="mine", protocol="state-context/1", scored_frames=range(12, 60))
    back = read_forecast(path)
    np.testing.assert_array_equal(back["positions"], positions)
    assert back["model"] == "mine" and back["protocol"] == "state-context/1"
    assert back["scored_frames"].tolist() == list(range(12, 60))
    params = {"honey": {"shear_viscosity_pa_s": 0.3}, "pancake": {"youngs_modulus_pa": 9e4, "poissons_ratio": 0.2}}
    assert read_parameters(write_parameters(tmp_path / f"p{suffix}", params, model="m")) == {"params": params, "model": "m"}
    assert not list(tmp_path.glob(".*partial"))


def test_bad_prediction_files_raise_clear_errors(tmp_path):
    with pytest.raises(PredictionFileError, match="no such prediction file"):
        read_forecast(tmp_path / "missing.npz")
    with pytest.raises(PredictionFileError, match="unknown prediction file type '.txt'"):
        read_forecast(tmp_path / "x.txt")
    corrupt = tmp_path / "corrupt.npz"
    corrupt.write_bytes(b"PK\x03\x04 not really a zip")
    with pytest.raises(PredictionFileError, match="cannot read it as NPZ"):
        read_forecast(corrupt)
    np.savez(tmp_path / "nopos.npz", points=np.zeros((2, 2, 3)))
    with pytest.raises(PredictionFileError, match="no 'positions' array"):
        read_forecast(tmp_path / "nopos.npz")
    np.savez(tmp_path / "ints.npz", positions=np.zeros((2, 2, 3), np.int32))
    with pytest.raises(PredictionFileError, match="must be floating point"):
        read_forecast(tmp_path / "ints.npz")
    np.savez(tmp_path / "badkey.npz", **{"jelly/youngs_modulus_pa": 1e5})
    with pytest.raises(PredictionFileError, match="params/<material>/<parameter>"):
        read_parameters(tmp_path / "badkey.npz")


def test_evaluate_forecast_writes_versioned_json_and_plot(tmp_path, capsys):
    from physgaia_env.tasks import ForecastTask
    from physgaia_env.tasks.baselines import static

    task = ForecastTask.simulate("BouncingBalls", seed=0)
    pred = static().predict(task.context())
    write_forecast(tmp_path / "static.npz", pred, model="static", protocol="state-context/1")
    assert main(["evaluate", "forecast", str(tmp_path / "static.npz"), "--scene", "BouncingBalls", "--seed", "0",
                 "--out", str(tmp_path / "results")]) == 0
    record = json.loads((tmp_path / "results" / "static.json").read_text())
    assert record["protocol"]["id"] == "state-context/1" and record["metric_version"] == "1.0"
    assert record["model"] == "static"
    assert record["metrics"]["td_m"] == pytest.approx(task.score(pred).score.td_m)
    assert [t["relative"] for t in record["metrics"]["thresholds"]] == [0.01, 0.02, 0.04, 0.08, 0.16]
    assert (tmp_path / "results" / "static_outliers.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "TD" in capsys.readouterr().out

    write_forecast(tmp_path / "short.npz", pred[:-1])
    assert main(["evaluate", "forecast", str(tmp_path / "short.npz"), "--scene", "BouncingBalls", "--seed", "0"]) == 2
    assert "scores 48 frames" in capsys.readouterr().err
    assert main(["evaluate", "forecast", str(tmp_path / "static.npz"), "--scene", "BouncingBalls", "--seed", "0",
                 "--protocol", "image-context/1"]) == 2
    assert "made for protocol 'state-context/1'" in capsys.readouterr().err
    assert main(["evaluate", "forecast", str(tmp_path / "static.npz"), "--scene", "BouncingBalls"]) == 2
    assert "--scene needs --seed" in capsys.readouterr().err


def test_evaluate_parameters_scores_against_the_split_episode(tmp_path, capsys):
    truth = episode_spec("BouncingBalls", "test", 1).params
    write_parameters(tmp_path / "exact.h5", truth, model="exact")
    assert main(["evaluate", "parameters", str(tmp_path / "exact.h5"), "--scene", "BouncingBalls", "--split", "test",
                 "--index", "1"]) == 0
    record = json.loads((tmp_path / "exact.json").read_text())
    assert record["task"] == "parameter-inference" and record["split"] == "test"
    assert record["metrics"]["overall"] == {"log10_relative": 0.0, "absolute": 0.0}
    write_parameters(tmp_path / "typo.npz", {"ball": {"youngs_modulus": 1e5, "poissons_ratio": 0.4}})
    assert main(["evaluate", "parameters", str(tmp_path / "typo.npz"), "--scene", "BouncingBalls", "--split", "test",
                 "--index", "1"]) == 2
    assert "youngs_modulus" in capsys.readouterr().err


def test_generate_split_records_prior_parameters_and_keeps_plain_settings(tmp_path):
    plain = plan("BouncingBalls", episodes=1, seed=3, quality="draft", out=tmp_path, width=16, height=16, cameras=None,
                 observations=("rgb",), frames=2, policy="zero")[0]
    assert "split" not in plain.settings() and plain.seed == 3
    paths = generate("BouncingBalls", episodes=1, seed=2, quality="draft", out=tmp_path, width=16, height=16,
                     cameras=["train_0"], frames=2, workers=0, progress=False, split="ood")
    spec = episode_spec("BouncingBalls", "ood", 2)
    assert paths[0].name == f"BouncingBalls_draft_seed{spec.seed:06d}.h5"
    with Episode(paths[0]) as episode:
        assert episode.seed == spec.seed
        for name, value in spec.params["ball"].items():
            assert episode.parameters["ball"][name] == pytest.approx(value)
        assert episode.metadata["generator"]["split"] == "ood"
    with pytest.raises(ValueError, match="observes frames 0..47"):
        InferenceTask.from_episode(paths[0])


def test_image_context_gives_training_views_and_cameras_but_no_particles(tmp_path):
    from physgaia_env.tasks import ForecastTask

    (path,) = generate("BouncingBalls", episodes=1, seed=0, quality="draft", out=tmp_path, width=16, height=16,
                       cameras=["train_0", "test_1"], frames=60, workers=0, progress=False)
    task = ForecastTask.from_episode(path, "image-context/1")
    context = task.context()
    assert context.positions_m is None and context.body_id is None
    assert sorted(context.images) == ["train_0"] and context.images["train_0"].shape == (12, 16, 16, 3)
    assert sorted(context.cameras) == sorted(Episode(path).camera_names)
    assert len(context.cameras["test_1"]) == 12 and len(context.scored_cameras["test_1"]) == 48
    state = ForecastTask.from_episode(path, "state-context/1")
    np.testing.assert_array_equal(state.ground_truth(), task.ground_truth())
    assert state.context().positions_m.shape[0] == 12


def test_evaluate_reports_a_failed_reference_simulation_with_exit_code_1(tmp_path, monkeypatch, capsys):
    from physgaia_env.tasks import ForecastTask
    from physgaia_env.world import SimulationError

    def diverge(*args, **kwargs):
        raise SimulationError("BouncingBalls frame 7: particle velocities are not finite (likely cause: ...)")

    write_forecast(tmp_path / "p.npz", np.zeros((48, 4, 3), np.float32), model="m", protocol="state-context/1")
    monkeypatch.setattr(ForecastTask, "simulate", diverge)
    assert main(["evaluate", "forecast", str(tmp_path / "p.npz"), "--scene", "BouncingBalls", "--seed", "0"]) == 1
    assert "simulated ground truth failed: BouncingBalls frame 7" in capsys.readouterr().err
    assert not (tmp_path / "p.json").exists()


@pytest.mark.parametrize("name", ["../../escaped", "sub/name", "/tmp/abs", "..", ".", "", "a\\b"])
def test_evaluate_refuses_output_names_that_leave_the_out_folder(tmp_path, capsys, name):
    write_forecast(tmp_path / "p.npz", np.zeros((48, 4, 3), np.float32))
    out = tmp_path / "deep" / "out"
    with pytest.raises(SystemExit) as exit_info:
        main(["evaluate", "forecast", str(tmp_path / "p.npz"), "--scene", "BouncingBalls", "--seed", "0",
              "--out", str(out), "--name", name])
    assert exit_info.value.code == 2
    assert f"argument --name: {name!r} is not a plain file name" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["p.npz"]


# ------------------------------------------------------------------------------ ground truth from files: verified, named
@pytest.fixture(scope="module")
def truth_episode(tmp_path_factory):
    """A 60-frame BouncingBalls episode (enough for state-context/1 and state-observed/1), one tiny camera."""
    (path,) = generate("BouncingBalls", episodes=1, seed=0, quality="draft", out=tmp_path_factory.mktemp("truth"), width=16,
                       height=18, cameras=["train_0"], frames=60, workers=0, progress=False)
    return path


def _forecast_file(tmp_path, episode_path):
    with Episode(episode_path) as episode:
        pred = episode.positions()[12:60]
    return write_forecast(tmp_path / "pred.npz", pred, model="copy", protocol="state-context/1")


def test_evaluate_records_the_checksum_of_the_ground_truth_it_read(truth_episode, tmp_path):
    pred = _forecast_file(tmp_path, truth_episode)
    assert main(["evaluate", "forecast", str(pred), "--ground-truth", str(truth_episode), "--out", str(tmp_path)]) == 0
    record = json.dumps(json.loads((tmp_path / "pred.json").read_text()))
    with Episode(truth_episode, verify="data") as episode:
        digest = episode.verify_dataset("particles/positions")
    assert digest in record


def test_evaluate_refuses_tampered_ground_truth_naming_file_and_dataset(truth_episode, tmp_path, capsys):
    import shutil

    import h5py

    tampered = tmp_path / "tampered.h5"
    shutil.copy(truth_episode, tampered)
    pred = _forecast_file(tmp_path, truth_episode)
    with h5py.File(tampered, "r+") as f:  # the audit's case: frames 30-39 shifted, checksum left as it was
        f["particles/positions"][30:40] += np.float32(0.05)
    assert main(["evaluate", "forecast", str(pred), "--ground-truth", str(tampered), "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert f"{tampered}: dataset /particles/positions does not match its SHA-256" in err and "Traceback" not in err
    assert not (tmp_path / "pred.json").exists()

    edited = tmp_path / "edited.h5"
    shutil.copy(truth_episode, edited)
    with h5py.File(edited, "r+") as f:  # the true parameters of the episode, edited
        f.attrs["parameters_json"] = f.attrs["parameters_json"].replace("100000.0", "1000000.0")
    write_parameters(tmp_path / "params.npz", episode_spec("BouncingBalls", "test", 0).params, model="m")
    assert main(["evaluate", "parameters", str(tmp_path / "params.npz"), "--episode", str(edited)]) == 2
    assert f"{edited}: metadata checksum mismatch" in capsys.readouterr().err


def test_evaluate_names_the_file_for_every_kind_of_damage(truth_episode, tmp_path, capsys):
    import shutil

    import h5py

    pred = _forecast_file(tmp_path, truth_episode)

    def remove(name):
        def damage(path):
            with h5py.File(path, "r+") as f:
                del f[name]
        return damage

    def truncate(path):
        path.write_bytes(path.read_bytes()[:5000])

    def corrupt_chunk(path):
        with h5py.File(path) as f:
            chunk = f["particles/positions"].id.get_chunk_info(20)
        with open(path, "r+b") as handle:
            handle.seek(chunk.byte_offset)
            handle.write(b"\x00" * chunk.size)

    for name, damage in [("positions", remove("particles/positions")), ("count", remove("particles/count")),
                         ("cameras", remove("cameras")), ("truncated", truncate), ("chunk", corrupt_chunk)]:
        broken = tmp_path / f"{name}.h5"
        shutil.copy(truth_episode, broken)
        damage(broken)
        code = main(["evaluate", "forecast", str(pred), "--ground-truth", str(broken), "--out", str(tmp_path)])
        err = capsys.readouterr().err
        assert code in (1, 2) and str(broken) in err, (name, err)
