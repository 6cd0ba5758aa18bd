"""The ``physgaia`` command line: listing, a short run's files, and its error exits."""

import json
import subprocess
import sys

import imageio.v3 as iio
import numpy as np
import pytest

from physgaia_env import ENV_IDS
from physgaia_env import cli
from physgaia_env.cli import main

TINY = ["--quality", "draft", "--width", "16", "--height", "16", "--cameras", "train_0"]


def test_list_names_every_registered_id(capsys):
    assert main(["list"]) == 0
    out = capsys.readouterr().out
    for env_id in ENV_IDS:
        assert env_id in out
    assert "falling_jelly" in out and "elastic" in out


def test_list_imports_no_taichi():
    code = "import sys; from physgaia_env.cli import main; main(['list']); assert 'taichi' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True, capture_output=True)


def test_run_writes_frames_video_and_trajectories(tmp_path, capsys):
    cameras = ["train_0", "test_1"]
    argv = ["run", "PhysGaia/JellyParty-v0", "--frames", "2", "--out", str(tmp_path), "--quality", "draft"]
    argv += ["--width", "48", "--height", "54", "--seed", "3", "--cameras", *cameras]
    argv += ["--params", json.dumps({"jelly": {"youngs_modulus_pa": 9e4}})]
    assert main(argv) == 0
    for camera in cameras:
        for frame in range(2):
            assert iio.imread(tmp_path / camera / f"frame_{frame:04d}.png").shape == (54, 48, 3)
    video = iio.imread(tmp_path / "preview.mp4")
    assert video.shape == (2, 54, 96, 3)
    data = np.load(tmp_path / "trajectories.npz")
    positions = data["positions"]
    assert positions.dtype == np.float32 and positions.shape[:1] == (2,) and positions.shape[2] == 3
    assert data["body_id"].shape == data["material_id"].shape == positions.shape[1:2]
    assert list(data["camera_names"]) == cameras
    assert data["intrinsics"].shape == (2, 2, 3, 3) and data["world_to_camera"].shape == (2, 2, 4, 4)
    assert json.loads(str(data["parameters"]))["jelly"]["youngs_modulus_pa"] == 9e4
    assert float(data["fps"]) == 24.0 and int(data["seed"]) == 3
    assert not list(tmp_path.rglob(".*")), "temporary files left behind"
    assert "train_0" in capsys.readouterr().err


@pytest.mark.parametrize(
    "argv, message",
    [
        (["run", "Jello", "--frames", "2"], "JellyParty"),
        (["run", "JellyParty", "--frames", "2", "--params", "{jelly: 1}"], "not valid JSON"),
        (["run", "JellyParty", "--frames", "2", "--params", '{"jelly": 2}'], "JSON object of objects"),
        (["run", "JellyParty", "--frames", "2", "--params", '{"gum": {}}', *TINY], "its materials: ['jelly']"),
        (["run", "JellyParty", "--frames", "0", *TINY], "--frames must be in [1, 120]"),
        (["run", "JellyParty", "--frames", "2", "--quality", "draft", "--cameras", "train_9"], "not in this scene's rig"),
    ],
)
def test_usage_errors_exit_2_with_one_line(argv, message, tmp_path, capsys):
    assert main([*argv, "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1
    assert not (tmp_path / "out").exists()


def test_run_as_a_module_a_subcommand_usage_error_still_exits_2_with_one_line(tmp_path):
    """`python -m physgaia_env.cli`: the tradeoff subcommand raises the package's UsageError, which
    the entry point catches (it once escaped as a traceback: the module ran twice, two classes)."""
    out = subprocess.run([sys.executable, "-m", "physgaia_env.cli", "tradeoff", "Jello", "--out", str(tmp_path / "t")],
                         capture_output=True, text=True)
    assert out.returncode == 2, out.stderr
    assert "unknown scene 'Jello'" in out.stderr and "Traceback" not in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1


def test_simulation_error_exits_1(tmp_path, capsys):
    stiff = json.dumps({"jelly": {"youngs_modulus_pa": 1e12}})
    assert main(["run", "JellyParty", "--frames", "3", "--out", str(tmp_path), "--params", stiff, *TINY]) == 1
    assert "simulation failed" in capsys.readouterr().err
    assert not (tmp_path / "preview.mp4").exists() and not list(tmp_path.rglob(".*"))


def test_interrupted_run_leaves_no_half_file(tmp_path, monkeypatch, capsys):
    record_frame = cli.TrajectoryRecorder.add

    def interrupt_at_frame_1(self, frame, info):
        if frame == 1:
            raise KeyboardInterrupt
        record_frame(self, frame, info)

    monkeypatch.setattr(cli.TrajectoryRecorder, "add", interrupt_at_frame_1)
    assert main(["run", "JellyParty", "--frames", "3", "--out", str(tmp_path), *TINY]) == 130
    assert "interrupted" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.rglob("*") if p.is_file()) == ["frame_0000.png", "frame_0001.png"]
