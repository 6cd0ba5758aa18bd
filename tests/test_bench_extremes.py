"""The machinery of benchmarks/bench_extremes.py: one real case that must run and one that must be
refused, each in its own subprocess, classified (ran / refused, finite, substeps from the
telemetry); a flipped expectation, a non-finite state and an unexpected error class are
mismatches; a case past its timeout is killed and reported as a hang instead of waited for."""

from __future__ import annotations

import dataclasses
import importlib.util
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

SCRIPT = Path(__file__).parents[1] / "benchmarks" / "bench_extremes.py"


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("bench_extremes", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its dataclasses look their module up
    spec.loader.exec_module(module)
    return module


def case(bench, case_id: str, **changes):
    (found,) = [c for c in bench.CASES if c.id == case_id]
    return dataclasses.replace(found, **changes)


@pytest.fixture(scope="module")
def two_rows(bench):
    """The cheapest case that must run (an undamped flag, one frame) and one that must be refused
    (a 1e6 Pa s jelly: refused before its first substep), run at once."""
    cases = [case(bench, "cloth/damping_ratio=0", frames=1), case(bench, "mpm/shear = bulk viscosity_pa_s=1e6", frames=1)]
    with ThreadPoolExecutor(2) as pool:
        return cases, list(pool.map(bench.run_case, cases))


def test_a_case_that_must_run_is_classified_ran_with_its_substeps(two_rows):
    (ran_case, _), (row, _) = two_rows
    assert ran_case.expect == "run"
    assert row["outcome"] == "ran" and row["completed"] and row["finite"] and row["mismatch"] == ""
    assert row["frames_done"] == 1 and row["error"] is None
    assert len(row["substeps_per_frame"]) == 1 and row["max_substeps_per_frame"] >= 1


def test_a_case_that_must_be_refused_is_classified_refused_with_its_error(two_rows):
    (_, refused_case), (_, row) = two_rows
    assert refused_case.expect == "refuse" and refused_case.error == "SimulationLimitError"
    assert row["outcome"] == "refused" and not row["completed"] and row["mismatch"] == ""
    assert row["error"]["class"] == "SimulationLimitError" and row["error"]["frame"] == 1
    assert "substeps per frame" in row["error"]["first_line"] and row["substeps_per_frame"] == []


def test_contradicted_expectations_and_bad_results_are_mismatches(bench, two_rows):
    (ran_case, refused_case), (ran, refused) = two_rows
    child_ran = {"frames_done": 1, "substeps": ran["substeps_per_frame"], "frame_wall_s": [1.0], "finite": True, "error": None}
    child_refused = {**child_ran, "substeps": [], "error": refused["error"]}
    flipped = bench.classify(dataclasses.replace(ran_case, expect="refuse", error="SimulationLimitError"), child_ran,
                             timed_out=False, returncode=0)
    assert flipped["outcome"] == "ran" and "expected a refusal" in flipped["mismatch"]
    assert "expected to run" in bench.classify(dataclasses.replace(refused_case, expect="run"), child_refused,
                                                timed_out=False, returncode=0)["mismatch"]
    other = bench.classify(dataclasses.replace(refused_case, error="SimulationDivergedError"), child_refused,
                           timed_out=False, returncode=0)
    assert "expected SimulationDivergedError" in other["mismatch"]
    nan = bench.classify(ran_case, {**child_ran, "finite": False}, timed_out=False, returncode=0)
    assert nan["outcome"] == "non-finite" and nan["mismatch"]
    raw = bench.classify(refused_case, {**child_refused, "error": {**refused["error"], "class": "IndexError"}},
                         timed_out=False, returncode=0)
    assert raw["outcome"] == "crashed" and "not one of the clear errors" in raw["mismatch"]
    died = bench.classify(ran_case, None, timed_out=False, returncode=-9, stderr_tail="Killed")
    assert died["outcome"] == "crashed" and "without a result" in died["mismatch"]


@pytest.fixture(scope="module")
def hang(bench):
    """A case given 1 s (it needs ten frames of 214 substeps after its start: far longer), and the wait."""
    started = time.perf_counter()
    row = bench.run_case(case(bench, "mpm/youngs_modulus_pa=1e7 (nu 0.3)"), timeout_s=1.0)
    return row, time.perf_counter() - started


def test_a_case_past_its_timeout_is_killed_and_reported_as_a_hang(hang):
    row, waited = hang
    assert row["outcome"] == "hang" and row["mismatch"].startswith("no result within 1 s")
    assert not row["completed"] and row["error"] is None
    assert waited < 10.0  # killed at the timeout, not waited for (the case itself takes tens of seconds)


def test_the_markdown_table_has_one_line_per_row(bench, two_rows, hang):
    rows = [*two_rows[1], hang[0]]
    data = {"rows": rows, "preset": {"name": "draft"}, "measured_utc": "2026-01-01T00:00:00Z",
            "load_average_before": [1.0, 1.0, 1.0], "cpu_count": 2}
    table = bench.markdown(data).splitlines()
    assert table[0].startswith("| Solver |") and len([line for line in table if line.startswith("| ")]) == 1 + len(rows)
    assert "`SimulationLimitError`" in table[3] and "| hang **MISMATCH: no result within 1 s" in table[4]
