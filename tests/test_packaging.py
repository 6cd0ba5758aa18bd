"""The built wheel (not the editable install CI uses) holds every module and data file and runs a scene.

The wheel is built from a copy of the sources and installed with ``--no-deps`` into a fresh
virtual environment whose only other entry on ``sys.path`` is this environment's
site-packages (a plain path: its ``.pth`` files, the editable install's finder among them, are
not processed), so the package can only come from the wheel.
"""

from __future__ import annotations

import json
import shutil
import site
import subprocess
import sys
import sysconfig
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SOURCES = {"physgaia_env": "physgaia_env", "physgaia_env.tasks": "tasks", "physgaia_env.wrappers": "wrappers"}

CHECK = """
import importlib, json, pkgutil, sys
import numpy as np, gymnasium as gym
import physgaia_env
modules = sorted(m.name for m in pkgutil.walk_packages(physgaia_env.__path__, "physgaia_env."))
for name in modules:
    importlib.import_module(name)
gym.register_envs(physgaia_env)
env = gym.make("PhysGaia/JellyParty-v0", quality="draft", width=16, height=18, cameras=["train_0"])
env.reset(seed=0)
*_, info = env.step(np.zeros(3))
env.close()
print(json.dumps({"file": physgaia_env.__file__, "modules": modules, "frame": info["frame"],
                  "finite": bool(np.isfinite(info["positions"]).all())}))
"""


def expected_files() -> tuple[set[str], set[str]]:
    """Installed module names and data-file paths (relative to site-packages) of the source tree."""
    modules, data = set(), set()
    for package, folder in SOURCES.items():
        base = ROOT / folder
        for path in base.rglob("*"):
            if not path.is_file() or "__pycache__" in path.parts:
                continue
            relative = path.relative_to(base)
            installed = Path(*package.split("."), relative)
            if path.suffix == ".py":
                parts = installed.with_suffix("").parts
                modules.add(".".join(parts[:-1] if parts[-1] == "__init__" else parts))
            else:
                data.add(installed.as_posix())
    return modules, data


def test_wheel_installs_every_module_and_runs_a_scene(tmp_path):
    source = tmp_path / "src"
    source.mkdir()
    for name in ("pyproject.toml", "setup.py", "README.md"):
        shutil.copy2(ROOT / name, source / name)
    for folder in SOURCES.values():
        shutil.copytree(ROOT / folder, source / folder, ignore=shutil.ignore_patterns("__pycache__"))
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "-q"]
    # as a user would: `pip wheel .` (an isolated build environment with setuptools, like `pip install -e .`)
    subprocess.run(
        pip + ["wheel", "--no-deps", "-w", str(tmp_path / "dist"), str(source)],
        check=True, capture_output=True, text=True, timeout=300,
    )
    (wheel,) = (tmp_path / "dist").glob("*.whl")

    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=120)
    python = venv / "bin" / "python"
    fresh_site = Path(
        subprocess.run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                       check=True, capture_output=True, text=True).stdout.strip()
    )
    ours = [p for p in site.getsitepackages() + [sysconfig.get_paths()["purelib"]] if Path(p).is_dir()]
    (fresh_site / "project_dependencies.pth").write_text("\n".join(dict.fromkeys(ours)) + "\n")
    subprocess.run([str(python), "-m", "pip", "--disable-pip-version-check", "-q", "install", "--no-deps",
                    "--no-index", str(wheel)], check=True, capture_output=True, text=True, timeout=300, cwd=tmp_path)

    modules, data = expected_files()
    installed = {p.relative_to(fresh_site).as_posix() for p in (fresh_site / "physgaia_env").rglob("*") if p.is_file()}
    assert data <= installed, f"data files missing from the wheel: {sorted(data - installed)}"
    assert (venv / "bin" / "physgaia").is_file()

    out = subprocess.run([str(python), "-c", CHECK], capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-4000:]
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert Path(result["file"]).is_relative_to(fresh_site)  # the wheel's copy, not the source tree
    assert set(result["modules"]) | {"physgaia_env"} == modules
    assert result["frame"] == 1 and result["finite"]
