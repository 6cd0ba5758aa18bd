"""benchmarks/bench_identifiability.py: the objective landscape reproduces the observation at the truth, and its table."""

import importlib.util
from pathlib import Path

import pytest


@pytest.fixture(scope="module")
def bench():
    path = Path(__file__).parents[1] / "benchmarks" / "bench_identifiability.py"
    spec = importlib.util.spec_from_file_location("bench_identifiability", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_episode_seed_reproduces_the_observation_at_the_truth_and_the_search_seed_does_not(bench):
    """SingleFlag's one parameter at 1x and 2x its truth: with the episode's seed (its gusts) the
    objective is exactly 0 at the truth (the simulator is deterministic) and positive beside it;
    with the search's seed the gusts differ and it is positive at the truth too."""
    row = bench.landscape("SingleFlag", "test", [1.0, 2.0])
    (key, parameter), = row["parameters"].items()
    assert key == "flag.bend_stiffness_nm" and parameter["objective_bodies"] == ["flag"]
    episode, search = parameter["objective_m"]["episode"], parameter["objective_m"]["search"]
    assert episode[0] == 0.0 and episode[1] > 0.005
    assert search[0] > 0.005 and search[1] > 0.005
    assert row["seeds"]["episode"] == 200_000 and row["seeds"]["search"] != 200_000


def test_markdown_has_a_row_per_parameter_and_seed(bench):
    board = {"scenes": {"SingleFlag": {"ood": {
        "quality": "draft", "observed_frames": 48, "factors": [0.5, 1.0], "seeds": {"episode": 300000, "search": 987654},
        "parameters": {"flag.bend_stiffness_nm": {"true": 7e-4, "objective_m": {"episode": [0.05, 0.0],
                                                                                "search": [0.06, 0.065]}}}}}}}
    table = bench.markdown(board).splitlines()
    assert table[0] == "**SingleFlag, ood episode** (objective TD in cm; 48 frames, draft)"
    assert table[2] == "| parameter | seed | x0.5 | x1 |"
    assert table[4] == "| flag.bend_stiffness_nm (true 0.0007) | episode (300000) | 5.00 | 0.00 |"
    assert table[5] == "| flag.bend_stiffness_nm (true 0.0007) | search (987654) | 6.00 | 6.50 |"
