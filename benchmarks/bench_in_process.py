"""The second env of a process: after another scene (with and without `restart_taichi`), and at another image size.

Taichi's kernel-cache keys count the fields a process allocated before (`physgaia_env.runtime`),
so a scene made second in a process misses the kernels a fresh process cached for it. Every case
runs in a fresh Python process, all on one cache folder of their own that the first two runs fill
with each scene made alone (as a user who ran each scene once would have); the figure is the last
env's make + reset + one step, in seconds.

    python benchmarks/bench_in_process.py [--first JellyParty] [--second Cereal] [--quality draft]

Cases, after that warm-up: ``alone`` (the second scene in a fresh process again), ``after-other``
(the first scene, closed, then the second), ``after-other-restarted`` (the same with
``restart_taichi()`` between them), ``other-size`` (the second scene at 32 x 36, closed, then at
16 x 18), each run twice (the second run: a rerun of the same script).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile

CHILD = """
import sys, time
import gymnasium as gym, numpy as np, physgaia_env
from physgaia_env.runtime import restart_taichi
gym.register_envs(physgaia_env)
quality, steps = sys.argv[1], sys.argv[2:]

def make_run_close(scene, width, height):
    start = time.perf_counter()
    env = gym.make(f"PhysGaia/{scene}-v0", quality=quality, width=width, height=height)
    env.reset(seed=0)
    env.step(np.zeros(env.action_space.shape))
    env.close()
    return time.perf_counter() - start

seconds = None
for step in steps:
    if step == "restart":
        restart_taichi()
    else:
        scene, width, height = step.split(":")
        seconds = make_run_close(scene, int(width), int(height))
print(seconds)
"""


def cases(first: str, second: str) -> dict[str, list[str]]:
    small, big = f"{second}:16:18", f"{second}:32:36"
    return {
        "alone": [small],
        "after-other": [f"{first}:16:18", small],
        "after-other-restarted": [f"{first}:16:18", "restart", small],
        "other-size": [big, small],
    }


def run_case(steps: list[str], quality: str, cache: str) -> float:
    env = {**os.environ, "PHYSGAIA_KERNEL_CACHE": cache}
    out = subprocess.run([sys.executable, "-c", CHILD, quality, *steps], capture_output=True, text=True, env=env, check=False)
    if out.returncode != 0:
        raise RuntimeError(f"case {steps} failed:\n{out.stderr[-3000:]}")
    return float(out.stdout.split()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--first", default="JellyParty")
    parser.add_argument("--second", default="Cereal")
    parser.add_argument("--quality", default="draft")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as cache:
        for scene in (args.first, args.second):
            run_case([f"{scene}:16:18"], args.quality, cache)  # each scene alone fills the cache
        print("| case | first run (s) | rerun (s) |\n|---|---|---|")
        for name, steps in cases(args.first, args.second).items():
            first, rerun = (run_case(steps, args.quality, cache) for _ in range(2))
            print(f"| {name} | {first:.1f} | {rerun:.1f} |", flush=True)


if __name__ == "__main__":
    main()
