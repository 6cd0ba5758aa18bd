"""What Taichi itself costs a warm start: import, init, and the first launch of cached kernels.

A scene's warm `gym.make` + `reset` pays, before any of its own work, for importing and
initialising Taichi and, for every kernel the first observation needs, Taichi's front end (it
turns the kernel's Python into IR again in every process) and loading the cached kernel (Taichi
1.7 stores its LLVM IR as text and compiles it to machine code at the first launch in each
process). This script measures that floor on trivial kernels, with no work of ours in them:
``--kernels`` kernels of one parallel loop each, and one kernel of ``--kernels`` loops, each in a
fresh process on a kernel cache filled by one run before (so warm, as `bench_startup.py`'s warm
column). The per-kernel and per-loop costs follow from the two:

    per loop   = (one kernel of K loops) / K
    per kernel = (K one-loop kernels - one kernel of K loops) / (K - 1)

    python benchmarks/bench_taichi_floor.py [--kernels 20] [--repeats 3]
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

CHILD = r"""
import importlib, json, sys, time
t0 = time.perf_counter()
import taichi as ti
t1 = time.perf_counter()
ti.init(arch=ti.cpu, offline_cache=True, offline_cache_file_path=sys.argv[1], log_level=ti.WARN)
t2 = time.perf_counter()
import taichi.lang.kernel_impl as kernel_impl
front_end = [0.0]
materialize = kernel_impl.Kernel.materialize
def timed(self, *args, **kwargs):
    start = time.perf_counter()
    try:
        return materialize(self, *args, **kwargs)
    finally:
        front_end[0] += time.perf_counter() - start
kernel_impl.Kernel.materialize = timed
sys.path.insert(0, sys.argv[2])
module = importlib.import_module(sys.argv[3])
t3 = time.perf_counter()
for kernel in module.KERNELS:
    kernel(1.0)
t4 = time.perf_counter()
print(json.dumps({"import_s": t1 - t0, "init_s": t2 - t1, "first_launches_s": t4 - t3, "front_end_s": front_end[0]}))
"""


def kernel_module(kernels: int, loops: int) -> str:
    """Source of a module of `kernels` kernels, each of `loops` parallel loops over one small field."""
    lines = ["import taichi as ti", "", "field = ti.field(ti.f32, shape=1000)", ""]
    for k in range(kernels):
        lines += ["@ti.kernel", f"def k{k}(a: ti.f32):"]
        lines += [f"    for i in field:\n        field[i] += a * {k + 1}.0 + {loop}.0" for loop in range(loops)]
        lines.append("")
    lines.append(f"KERNELS = [{', '.join(f'k{k}' for k in range(kernels))}]")
    return "\n".join(lines) + "\n"


def measure(kernels: int, loops: int, folder: Path, repeats: int) -> dict:
    """Median of `repeats` warm runs (after one that fills the cache) of the module of `kernels` x `loops`."""
    name = f"floor_{kernels}x{loops}"
    (folder / f"{name}.py").write_text(kernel_module(kernels, loops))
    command = [sys.executable, "-c", CHILD, str(folder / "cache"), str(folder), name]
    runs = []
    for _ in range(repeats + 1):
        done = subprocess.run(command, capture_output=True, text=True, check=True)
        runs.append(json.loads(done.stdout.strip().splitlines()[-1]))
    warm = runs[1:]
    return {key: statistics.median(run[key] for run in warm) for key in warm[0]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--kernels", type=int, default=20)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    if args.kernels < 2:
        parser.error("--kernels must be at least 2")
    with tempfile.TemporaryDirectory() as tmp:
        many = measure(args.kernels, 1, Path(tmp), args.repeats)
        one = measure(1, args.kernels, Path(tmp), args.repeats)
    per_loop = one["first_launches_s"] / args.kernels
    per_kernel = (many["first_launches_s"] - one["first_launches_s"]) / (args.kernels - 1)
    print(f"import taichi {many['import_s']:.2f} s, ti.init {many['init_s']:.2f} s")
    print(f"{args.kernels} one-loop kernels: first launches {many['first_launches_s']:.3f} s "
          f"(front end {many['front_end_s']:.3f} s)")
    print(f"one kernel of {args.kernels} loops: first launch {one['first_launches_s']:.3f} s "
          f"(front end {one['front_end_s']:.3f} s)")
    print(f"per parallel loop {1000 * per_loop:.1f} ms, per kernel beyond its loops {1000 * per_kernel:.1f} ms")


if __name__ == "__main__":
    main()
