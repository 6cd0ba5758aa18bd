"""`gym.make` + `reset` time, cold (empty Taichi kernel cache) and warm (cache filled).

Each measurement runs in a fresh Python process, as a user's script would; "cold" points
``PHYSGAIA_KERNEL_CACHE`` at an empty folder (which also holds the particle-layout cache, so both
are empty), "warm" reuses the folder the cold run filled. The warm start is measured
``--warm-repeats`` times (default 3) and its median recorded with the range: on this shared
machine one run in a few takes twice as long as the others. Each row also records the share of CPU
time the hypervisor gave to other machines while it was measured (``steal`` in ``/proc/stat``,
Linux only): at 50 % steal every figure here doubles.

    python benchmarks/bench_startup.py [--scenes JellyParty Cow] [--quality default] [--warm-repeats 3]

``--against CHECKOUT`` compares this source tree with another one (a checkout whose
``physgaia_env`` imports from its root, e.g. ``git worktree add ../before HEAD~3``): each gets a
cache folder of its own, filled by one cold run, and then ``--warm-repeats`` rounds each measure
one warm start of both, interleaved, so that both see the same minutes of this machine.

Every row is also merged into ``benchmarks/results/startup.json`` (written atomically) with the
load average when it was measured.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import subprocess
import sys
import tempfile
import time

import numpy as np

from physgaia_env.atomic import write_atomic

RESULTS = pathlib.Path(__file__).parent / "results" / "startup.json"

CHILD = r"""
import json, sys, time
t0 = time.perf_counter()
import gymnasium as gym, physgaia_env
gym.register_envs(physgaia_env)
env = gym.make(f"PhysGaia/{sys.argv[1]}-v0", quality=sys.argv[2])
t1 = time.perf_counter()
env.reset(seed=0)
t2 = time.perf_counter()
env.step(env.action_space.sample() * 0)
t3 = time.perf_counter()
print(json.dumps({"make_s": t1 - t0, "reset_s": t2 - t1, "first_step_s": t3 - t2}))
"""


def measure(scene: str, quality: str, cache: str, source: pathlib.Path | None = None) -> dict:
    """make, reset and first-step seconds of one fresh process; `source`: the checkout it imports (default: this one)."""
    env = {**os.environ, "PHYSGAIA_KERNEL_CACHE": cache}
    env.pop("PHYSGAIA_LAYOUT_CACHE", None)  # layouts go next to the kernels, into the same folder
    if source is not None:  # ``python -c`` puts the working folder first on sys.path
        env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(source), env.get("PYTHONPATH")]))
    out = subprocess.run([sys.executable, "-c", CHILD, scene, quality], env=env, capture_output=True, text=True,
                         cwd=source)
    if out.returncode != 0:
        tail = "\n".join(out.stderr.strip().splitlines()[-3:])
        raise RuntimeError(f"{scene} ({quality}): make, reset or the first step failed in the child process:\n{tail}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def cpu_ticks() -> tuple[int, int] | None:
    """(steal, total) CPU ticks since boot from ``/proc/stat``; None where it is not available."""
    try:
        with open("/proc/stat") as stat:
            fields = [int(v) for v in stat.readline().split()[1:]]
    except (OSError, ValueError):
        return None
    return (fields[7] if len(fields) > 7 else 0), sum(fields[:8])


def steal_share(start: tuple[int, int] | None, end: tuple[int, int] | None) -> float | None:
    if start is None or end is None or end[1] <= start[1]:
        return None
    return (end[0] - start[0]) / (end[1] - start[1])


def save(key: str, row: dict) -> None:
    """Merge one row into `RESULTS` (a rerun replaces its rows, keeps the others)."""
    data = json.loads(RESULTS.read_text()) if RESULTS.exists() else {}
    data[key] = {**row, "load_average": list(os.getloadavg()), "measured_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    RESULTS.parent.mkdir(exist_ok=True)
    write_atomic(RESULTS, (json.dumps(data, indent=1, sort_keys=True) + "\n").encode())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", nargs="+", default=["JellyParty", "BouncingBalls", "Cow", "Pancake"])
    parser.add_argument("--quality", default="default")
    parser.add_argument("--warm-repeats", type=int, default=3, help="warm starts measured (the median is recorded)")
    parser.add_argument("--against", type=pathlib.Path, help="another checkout, measured interleaved with this one")
    args = parser.parse_args()
    if args.warm_repeats < 1:
        parser.error(f"--warm-repeats must be at least 1, got {args.warm_repeats}")
    if args.against is not None and not (args.against / "physgaia_env" / "__init__.py").is_file():
        parser.error(f"--against {args.against}: no physgaia_env package at the root of that folder")
    load = os.getloadavg()
    print(f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} (1, 5, 15 min) at start")
    if args.against is not None:
        compare(args.scenes, args.quality, args.warm_repeats, args.against.resolve())
        return
    print(f"{'scene':<14} {'cache':<5} {'make+reset s':>12} {'make s':>7} {'reset s':>8} {'1st step s':>10} {'range s':>11} {'steal':>7}")
    for scene in args.scenes:
        with tempfile.TemporaryDirectory() as cache:
            start = cpu_ticks()
            runs = {"cold": [measure(scene, args.quality, cache)]}
            runs["warm"] = [measure(scene, args.quality, cache) for _ in range(args.warm_repeats)]
            steal = steal_share(start, cpu_ticks())
            for label, measured in runs.items():
                totals = [t["make_s"] + t["reset_s"] for t in measured]
                t = measured[int(np.argsort(totals)[len(totals) // 2])]  # the median run (the upper one of an even count)
                total = t["make_s"] + t["reset_s"]
                spread = f"{min(totals):.2f}-{max(totals):.2f}" if len(totals) > 1 else ""
                stolen = "" if steal is None else f"{100 * steal:.0f} %"
                print(f"{scene:<14} {label:<5} {total:12.2f} {t['make_s']:7.2f} {t['reset_s']:8.2f} {t['first_step_s']:10.2f} "
                      f"{spread:>11} {stolen:>7}", flush=True)
                save(f"{scene}/{args.quality}/{label}", {**t, "make_reset_s": total, "runs": len(measured),
                                                         "make_reset_s_range": [min(totals), max(totals)],
                                                         "cpu_steal_share": steal})


def commit_of(folder: pathlib.Path) -> str | None:
    out = subprocess.run(["git", "-C", str(folder), "rev-parse", "--short", "HEAD"], capture_output=True, text=True)
    return out.stdout.strip() or None


def compare(scenes: list[str], quality: str, rounds: int, against: pathlib.Path) -> None:
    """Warm make + reset of `against` and of this checkout, interleaved (module docstring)."""
    here = pathlib.Path(__file__).resolve().parents[1]
    trees = {"against": against, "this": here}
    print(f"{'scene':<14} {'against: median (range) s':>27} {'this: median (range) s':>24} {'steal':>7}")
    for scene in scenes:
        with tempfile.TemporaryDirectory() as cache_a, tempfile.TemporaryDirectory() as cache_b:
            caches = {"against": cache_a, "this": cache_b}
            for name, tree in trees.items():
                measure(scene, quality, caches[name], tree)  # cold: fills this tree's caches
            start = cpu_ticks()
            totals = {name: [] for name in trees}
            for _ in range(rounds):
                for name, tree in trees.items():
                    t = measure(scene, quality, caches[name], tree)
                    totals[name].append(t["make_s"] + t["reset_s"])
            steal = steal_share(start, cpu_ticks())
        cells = [f"{np.median(v):.2f} ({min(v):.2f}-{max(v):.2f})" for v in totals.values()]
        stolen = "" if steal is None else f"{100 * steal:.0f} %"
        print(f"{scene:<14} {cells[0]:>27} {cells[1]:>24} {stolen:>7}", flush=True)
        save(f"{scene}/{quality}/interleaved", {"make_reset_s": totals, "rounds": rounds, "cpu_steal_share": steal,
                                                "commits": {name: commit_of(tree) for name, tree in trees.items()}})


if __name__ == "__main__":
    main()
