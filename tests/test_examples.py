"""The scripts in examples/ run end to end (with fewer frames) and save their PNG."""

import importlib.util
from pathlib import Path

import imageio.v3 as iio
import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def load_example(name):
    spec = importlib.util.spec_from_file_location(f"example_{name}", EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("name", ["quickstart", "custom_scene", "custom_cloth_scene"])
def test_example_runs_and_saves_png(name, tmp_path, capsys):
    path = load_example(name).main(["--frames", "3", "--out", str(tmp_path)])
    assert path.parent == tmp_path
    assert iio.imread(path).shape == (180, 160, 3)
    assert capsys.readouterr().out


def test_evaluate_forecaster_example_scores_and_plots(tmp_path, capsys):
    path = load_example("evaluate_forecaster").main(["--scene", "BouncingBalls", "--out", str(tmp_path)])
    assert iio.imread(path).ndim == 3 and (tmp_path / "damped-velocity.json").exists()
    out = capsys.readouterr().out
    assert "oracle" in out and "damped-velocity" in out
