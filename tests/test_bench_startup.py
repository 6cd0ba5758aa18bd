"""benchmarks/bench_startup.py --against: both checkouts on caches of their own, warm starts interleaved."""

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).parents[1] / "benchmarks" / "bench_startup.py"


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("bench_startup", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_comparison_fills_each_cache_once_then_interleaves_warm_starts(bench, monkeypatch, tmp_path):
    calls, rows = [], {}

    def measure(scene, quality, cache, source=None):
        calls.append((source, cache))
        return {"make_s": 0.5, "reset_s": 1.0 if source == tmp_path else 2.0, "first_step_s": 0.0}

    monkeypatch.setattr(bench, "measure", measure)
    monkeypatch.setattr(bench, "save", lambda key, row: rows.update({key: row}))
    bench.compare(["Ice"], "draft", 2, tmp_path)
    here = SCRIPT.resolve().parents[1]
    assert [source for source, _ in calls] == [tmp_path, here] * 3  # cold, then two warm rounds
    caches = {source: {cache for s, cache in calls if s == source} for source in (tmp_path, here)}
    assert all(len(c) == 1 for c in caches.values()) and caches[tmp_path] != caches[here]
    row = rows["Ice/draft/interleaved"]
    assert row["make_reset_s"] == {"against": [1.5, 1.5], "this": [2.5, 2.5]} and row["rounds"] == 2


def test_against_a_folder_without_the_package_is_refused(tmp_path):
    done = subprocess.run([sys.executable, str(SCRIPT), "--against", str(tmp_path)], capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and "no physgaia_env package" in done.stderr
