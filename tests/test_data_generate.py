"""`physgaia generate`: resumable episodes, interrupted runs, the Ray extra, and the CLI wiring."""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
import types

import pytest
from conftest import start_in_own_session

from physgaia_env.data import Episode, GenerationError, generate, validate
from physgaia_env.data.cli import add_subcommands, main

SETTINGS = dict(quality="draft", width=32, height=36, frames=3, workers=0, progress=False)


def test_generate_records_episodes_and_resumes(tmp_path):
    options = dict(observations=("rgb", "depth", "mask"), policy="random", **SETTINGS)
    first = generate("JellyParty", episodes=2, seed=5, out=tmp_path, **options)
    assert [p.name for p in first] == ["JellyParty_draft_seed000005.h5", "JellyParty_draft_seed000006.h5"]
    for path in first:
        assert validate(path).ok
        with Episode(path) as episode:
            assert len(episode) == 3 and episode.seed == int(path.stem[-6:])
            assert episode.metadata["generator"]["frames"] == 3 and episode.metadata["generator"]["policy"] == "random"
            assert episode.image_kinds == ("rgb", "depth", "mask") and abs(episode.actions).max() > 0
    stamps = [p.stat().st_mtime_ns for p in first]
    paths = generate("JellyParty", episodes=3, seed=5, out=tmp_path, **options)
    assert [p.stat().st_mtime_ns for p in paths[:2]] == stamps  # finished episodes were skipped
    assert validate(paths[2]).ok
    with pytest.raises(GenerationError, match="other settings"):
        generate("JellyParty", episodes=1, seed=5, out=tmp_path, **{**options, "policy": "zero"})


def test_interrupted_generation_leaves_only_complete_files(tmp_path):
    episodes = 8  # ~2 s each: far more than the interrupt can miss, even when Taichi delays the signal
    command = [sys.executable, "-m", "physgaia_env.data.cli", "generate", "JellyParty", "--episodes", str(episodes),
               "--frames", "40", "--quality", "draft", "--width", "32", "--height", "36", "--workers", "1", "--quiet",
               "--out", str(tmp_path)]
    process = start_in_own_session(command)
    deadline = time.monotonic() + 240
    while not list(tmp_path.glob("*.h5")) and process.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert process.poll() is None, process.stdout.read().decode()
    time.sleep(0.3)  # well inside the next episode
    os.killpg(process.pid, signal.SIGINT)  # Ctrl-C reaches the whole process group
    output = process.communicate(timeout=120)[0].decode()
    assert process.returncode == 130, output
    assert output.rstrip().endswith("generate: interrupted"), output
    finished = sorted(tmp_path.glob("*.h5"))
    assert 1 <= len(finished) < episodes
    assert all(validate(path).ok for path in finished)
    assert [p.name for p in tmp_path.iterdir() if p.suffix != ".h5"] == []  # no partial file left behind


class _FakeRay(types.ModuleType):
    """Just enough of Ray's task API to run the ray executor's control flow in this process."""

    class exceptions:  # noqa: N801 (mirrors ray.exceptions)
        class RayError(Exception):
            pass

    def __init__(self):
        super().__init__("ray")
        self.started = False

    def is_initialized(self):
        return self.started

    def init(self):
        self.started = True

    def remote(self, **options):
        def decorate(function):
            def submit(*args):
                try:
                    return ("ok", function(*args))
                except Exception as error:
                    return ("error", error)

            return types.SimpleNamespace(remote=submit)

        return decorate

    def wait(self, refs, num_returns):
        return refs[:num_returns], refs[num_returns:]

    def get(self, ref):
        status, value = ref
        if status == "error":
            raise self.exceptions.RayError(value)
        return value

    def cancel(self, ref):
        pass


def test_ray_executor_runs_one_task_per_episode(tmp_path, monkeypatch):
    fake = _FakeRay()
    monkeypatch.setitem(sys.modules, "ray", fake)
    options = dict(observations=("rgb", "depth", "mask"), policy="random", **SETTINGS)
    paths = generate("JellyParty", episodes=2, out=tmp_path, executor="ray", **options)
    assert fake.started and all(validate(path).ok for path in paths)


def test_ray_executor_without_ray_names_the_extra(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)
    with pytest.raises(GenerationError, match=r'pip install "physgaia-env\[ray\]"'):
        generate("JellyParty", episodes=1, out=tmp_path, executor="ray", **SETTINGS)


def test_cli_subcommands(tmp_path, capsys):
    parser = argparse.ArgumentParser(prog="physgaia")
    add_subcommands(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["generate", "PhysGaia/JellyParty-v0", "--episodes", "2", "--out", str(tmp_path), "--observations", "rgb", "mask"])
    assert args.func.__name__ == "generate_command" and args.observations == ["rgb", "mask"] and args.executor == "process"
    assert main(["generate", "NoSuchScene", "--episodes", "1", "--out", str(tmp_path)]) == 2
    assert main(["generate", "JellyParty", "--episodes", "1", "--frames", "9999", "--out", str(tmp_path)]) == 2
    assert "frames must be in" in capsys.readouterr().err
    assert main(["generate", "JellyParty", "--episodes", "1", "--frames", "3", "--quality", "draft", "--width", "32", "--height", "36",
                 "--observations", "mask", "depth", "rgb", "--policy", "random", "--workers", "0", "--quiet", "--out", str(tmp_path)]) == 0
    assert main(["validate", str(tmp_path)]) == 0
    assert "OK" in capsys.readouterr().out
    (tmp_path / "foreign.h5").write_text("text")
    assert main(["validate", str(tmp_path)]) == 1
    assert "not an HDF5 file" in capsys.readouterr().out
    episode = next(tmp_path.glob("JellyParty*.h5"))
    assert main(["export", str(episode), str(tmp_path / "release")]) == 0
    assert main(["import", str(tmp_path / "release"), str(tmp_path / "back.h5")]) == 0
    assert validate(tmp_path / "back.h5").ok


def test_a_quality_budget_is_resolved_once_from_the_stored_study_and_kept_in_the_settings(tmp_path, monkeypatch, capsys):
    from physgaia_env.data import generation

    options = dict(episodes=2, seed=0, out=tmp_path, width=16, height=18, cameras=None, observations=("rgb",), frames=2,
                   policy="zero")
    tasks = generation.plan("JellyParty", quality={"max_error": 1.0}, **options)
    # every preset meets a budget of the whole extent: the cheapest, draft, names the files
    assert [t.quality for t in tasks] == ["draft", "draft"] and all("_draft_seed" in t.path for t in tasks)
    assert json.loads(tasks[0].settings()["quality_budget"]) == {"max_error": 1.0}  # the env records why it ran draft
    assert "quality_budget" not in generation.plan("JellyParty", quality="draft", **options)[0].settings()
    with pytest.raises(ValueError, match="relax the budget"):
        generation.plan("JellyParty", quality={"max_seconds_per_frame": 1e-9}, **options)
    seen = {}
    monkeypatch.setattr(generation, "generate", lambda scene, **kwargs: seen.update(kwargs) or [])
    assert main(["generate", "JellyParty", "--episodes", "1", "--max-error", "0.05", "--out", str(tmp_path)]) == 0
    assert seen["quality"] == {"max_error": 0.05}
    assert main(["generate", "JellyParty", "--episodes", "1", "--out", str(tmp_path)]) == 0
    assert seen["quality"] == "default"
    assert main(["generate", "JellyParty", "--episodes", "1", "--max-error", "0.05", "--quality", "draft", "--out", str(tmp_path)]) == 2
    assert "not both" in capsys.readouterr().err


def test_standalone_help():
    result = subprocess.run([sys.executable, "-m", "physgaia_env.data.cli", "--help"], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0 and all(name in result.stdout for name in ("generate", "validate", "export", "import"))
