"""`gym.make` + `reset` time, cold (empty Taichi kernel cache) and warm (cache filled).

Each measurement runs in a fresh Python process, as a user's script would; "cold" points
``PHYSGAIA_KERNEL_CACHE`` at an empty folder (which also holds the particle-layout cache, so both
are empty), "warm" reuses the folder the cold run filled.

    python benchmarks/bench_startup.py [--scenes JellyParty Cow] [--quality default]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile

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


def measure(scene: str, quality: str, cache: str) -> dict:
    env = {**os.environ, "PHYSGAIA_KERNEL_CACHE": cache}
    env.pop("PHYSGAIA_LAYOUT_CACHE", None)  # layouts go next to the kernels, into the same folder
    out = subprocess.run([sys.executable, "-c", CHILD, scene, quality], env=env, capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", nargs="+", default=["JellyParty", "BouncingBalls", "Cow", "Pancake"])
    parser.add_argument("--quality", default="default")
    args = parser.parse_args()
    print(f"{'scene':<14} {'cache':<5} {'make+reset s':>12} {'make s':>7} {'reset s':>8} {'1st step s':>10}")
    for scene in args.scenes:
        with tempfile.TemporaryDirectory() as cache:
            for label in ("cold", "warm"):
                t = measure(scene, args.quality, cache)
                total = t["make_s"] + t["reset_s"]
                print(f"{scene:<14} {label:<5} {total:12.2f} {t['make_s']:7.2f} {t['reset_s']:8.2f} {t['first_step_s']:10.2f}")


if __name__ == "__main__":
    main()
