"""benchmarks/bench_oracle.py: one simulation per (frames, seed, parameters), failures kept as rows, the table."""

import importlib.util
from pathlib import Path

import pytest

from physgaia_env.scenes import load_scene


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("bench_oracle", Path(__file__).parents[1] / "benchmarks" / "bench_oracle.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


class CountingSimulator:
    def __init__(self):
        self.base_scene = load_scene("JellyParty")
        self.preset = "draft"
        self.calls = []

    def run(self, frames, *, seed, params=None):
        self.calls.append((frames, seed, params))
        return object()


def test_a_run_asked_for_twice_is_simulated_once(bench):
    simulator = bench.ReusedRuns(CountingSimulator())
    truth_1 = simulator.run(60, seed=1)  # test seed 1's ground truth
    oracle_0 = simulator.run(60, seed=1, params=simulator.simulator.base_scene.parameters())  # seed 0's oracle
    assert oracle_0 is truth_1 and simulator.simulations == 1
    material = sorted(simulator.simulator.base_scene.materials)[0]
    simulator.run(60, seed=2)
    simulator.run(60, seed=1, params={material: {"youngs_modulus_pa": 2e5}})
    simulator.run(30, seed=1)
    assert simulator.simulations == 4  # another seed, other parameters, another length: new runs


def test_a_failed_scene_is_a_row_with_its_error(bench):
    row = bench._run_one("NoSuchScene", "draft", [0, 1], timeout_s=300)
    assert row["quality"] == "draft" and "unknown PhysGaia scene 'NoSuchScene'" in row["not_run"]


def test_the_table_shows_the_ratio_and_why_a_row_is_missing(bench):
    row = {"points": 1892, "ratio_td": 0.5, "oracle": {"td_m": 0.01, "auop_mean": 30.0}, "static": {"td_m": 0.02, "auop_mean": 50.0}}
    failed = {"quality": "default", "not_run": "failed (exit 1): SimulationDivergedError: frame 39: extreme state; likely cause: ..."}
    board = {"scenes": {"JellyParty": {"draft": row, "default": failed,
                                       "reference": {"quality": "reference", "not_run": "exceeded the 60 s budget"}}}}
    table = bench.markdown(board).splitlines()
    assert table[2] == "| JellyParty | draft | 1,892 | 1.00 | 2.00 | 0.50 | 30.0 | 50.0 |"
    assert "not run: failed (exit 1): SimulationDivergedError: frame 39: extreme state |" in table[3]  # up to the first "; "
    assert "not run: exceeded the 60 s budget" in table[4]
