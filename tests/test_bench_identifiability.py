"""benchmarks/bench_identifiability.py: the objective landscape reproduces the observation at the truth, and its table."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest


@pytest.fixture(scope="module")
def bench():
    path = Path(__file__).parents[1] / "benchmarks" / "bench_identifiability.py"
    spec = importlib.util.spec_from_file_location("bench_identifiability", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_episode_seed_reproduces_the_observation_at_the_truth_and_the_search_seed_does_not(bench):
    """SingleFlag's one parameter at its truth and a tenth of its band above: with the episode's seed
    (its gusts) the objective is exactly 0 at the truth (the simulator is deterministic) and positive
    beside it; with the search's seed the gusts differ and it is positive at the truth too. An offset
    past the band's end is not simulated."""
    row = bench.landscape("SingleFlag", "test", [0.0, 0.1, 2.0])
    (key, parameter), = row["parameters"].items()
    assert key == "flag.bend_stiffness_nm" and parameter["objective_bodies"] == ["flag"]
    true = parameter["true"]
    assert parameter["values"][0] == true and parameter["values"][2] is None
    assert parameter["values"][1] == pytest.approx(true * 10 ** (0.1 * np.log10(0.0008 / 1.25e-5)), rel=1e-9)
    episode, search = parameter["objective_m"]["episode"], parameter["objective_m"]["search"]
    assert episode[0] == 0.0 and episode[1] > 0.005 and episode[2] is None
    assert search[0] > 0.005 and search[1] > 0.005
    assert row["seeds"]["episode"] == 200_000 and row["seeds"]["search"] != 200_000


def test_markdown_has_a_row_per_parameter_and_seed_and_marks_what_diverged(bench):
    board = {"scenes": {"SingleFlag": {"ood": {
        "quality": "draft", "observed_frames": 48, "offsets": [-0.5, 0.0, 0.1], "seeds": {"episode": 300000, "search": 987654},
        "parameters": {"flag.bend_stiffness_nm": {"true": 7e-4, "objective_m": {"episode": [None, 0.0, 0.05],
                                                                                "search": [None, 0.06, None]},
                                                      "diverged": {"search": [0.1]}}}}}}}
    table = bench.markdown(board).splitlines()
    assert table[0].startswith("**SingleFlag, ood episode** (objective TD in cm") and "48 frames, draft" in table[0]
    assert table[2] == "| parameter | seed | -0.5 | 0 | +0.1 |"
    assert table[4] == "| flag.bend_stiffness_nm (true 0.0007) | episode (300000) | - | 0.00 | 5.00 |"
    assert table[5] == "| flag.bend_stiffness_nm (true 0.0007) | search (987654) | - | 6.00 | diverged |"


def test_summary_gives_the_truth_near_and_far_means_and_where_the_search_is_lowest(bench):
    board = {"scenes": {"Basin": {"test": {
        "offsets": [-0.25, -0.02, 0.0, 0.02], "seeds": {"episode": 200000},
        "parameters": {"box.density_kg_m3": {"objective_m": {"episode": [0.20, 0.10, 0.0, 0.14]}}}}},
        "JellyParty": {"ood": {
            "offsets": [-0.25, -0.02, 0.0, 0.02, 0.25], "seeds": {"episode": 300000, "search": 987654},
            "parameters": {"jelly.poissons_ratio": {"objective_m": {"episode": [0.02, 0.001, 0.0, 0.003, None],
                                                                    "search": [0.03, 0.012, 0.01, 0.016, None]}}}}}}}
    lines = bench.summary(board).splitlines()
    assert lines[2] == "| Basin | test | box.density_kg_m3 | 12.00 / 20.00 | - |"
    assert lines[3] == "| JellyParty | ood | jelly.poissons_ratio | 0.20 / 2.00 | 1.00 / 1.40 / 3.00, 0 |"
