"""What every registered scene allocates at each preset, each built in its own process.

For each scene and preset a fresh Python process runs ``physgaia allocation SCENE --quality Q
--json`` (it builds the scene's World as an env's first reset does, without rendering or
stepping), so its peak resident memory is that scene's alone (Taichi never frees a field).
Building at reference allocates only; it does not step.

    python benchmarks/bench_allocation.py [--scenes Cow Basin] [--presets draft default]
    python benchmarks/bench_allocation.py --markdown   # the README table from the stored results

Rows are merged into ``benchmarks/results/allocation.json`` (written atomically after each
row, with the load average when it was measured); a rerun replaces its own rows.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import subprocess
import sys
import time

from physgaia_env.atomic import write_atomic
from physgaia_env.scenes import SCENES

RESULTS = pathlib.Path(__file__).parent / "results" / "allocation.json"
PRESET_NAMES = ("draft", "default", "reference")


def measure(scene: str, quality: str) -> dict:
    """One scene's allocation at `quality`, from a fresh process."""
    command = [sys.executable, "-m", "physgaia_env.cli", "allocation", scene, "--quality", quality, "--json"]
    start = time.perf_counter()
    out = subprocess.run(command, capture_output=True, text=True)
    if out.returncode != 0:
        tail = "\n".join(out.stderr.strip().splitlines()[-3:])
        raise RuntimeError(f"{scene} ({quality}): building its world failed in the child process:\n{tail}")
    row = json.loads(out.stdout.strip().splitlines()[-1])
    row["build_s"] = time.perf_counter() - start
    return row


def save(row: dict) -> None:
    """Merge one row into `RESULTS` under ``scene/quality``."""
    data = json.loads(RESULTS.read_text()) if RESULTS.exists() else {}
    key = f"{row['scene']}/{row['quality']}"
    data[key] = {**row, "load_average": list(os.getloadavg()), "cpu_count": os.cpu_count(),
                 "measured_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    RESULTS.parent.mkdir(exist_ok=True)
    write_atomic(RESULTS, (json.dumps(dict(sorted(data.items())), indent=1) + "\n").encode())


def markdown(data: dict) -> str:
    """One row per scene: its solvers, main grid, points (particles, particle rows, cloth vertices or
    smoke tracer rows), Taichi field MB and peak RSS MB per preset."""
    presets = [p for p in PRESET_NAMES if any(key.endswith(f"/{p}") for key in data)]
    per = " / ".join(presets)
    lines = [f"| scene | solvers | grid ({per}) | points ({per}) | Taichi fields MB ({per}) | "
             f"peak RSS MB ({per}) |", "|---|---|---|---|---|---|"]
    for scene in SCENES:
        rows = [data.get(f"{scene}/{p}") for p in presets]
        if not any(rows):
            continue

        def cells(fn) -> str:
            return " / ".join("-" if row is None else fn(row) for row in rows)

        first = next(row for row in rows if row)
        lines.append(f"| {scene} | {', '.join(first['solvers'])} | {cells(_grid)} | "
                     f"{cells(lambda r: str(sum(f['points'] for f in r['families'])))} | "
                     f"{cells(lambda r: _mb(r['field_bytes']))} | {cells(lambda r: str(round(r['peak_rss_mb'])))} |")
    return "\n".join(lines)


def _grid(row: dict) -> str:
    """The first grid of the first family: a simulation grid, or the cloth's collider grid ("sdf")."""
    grids = row["families"][0]["grids"]
    if not grids:
        return "none"
    shape = "x".join(str(n) for n in grids[0]["shape"])
    return shape if grids[0]["serves"] == "domain" else f"sdf {shape}"


def _mb(size: int) -> str:
    return f"{size / 1e6:.1f}" if size < 1e8 else f"{size / 1e6:.0f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", nargs="+", default=list(SCENES), choices=list(SCENES), metavar="SCENE")
    parser.add_argument("--presets", nargs="+", default=list(PRESET_NAMES), choices=PRESET_NAMES)
    parser.add_argument("--markdown", action="store_true", help="print the README table from the stored results and exit")
    args = parser.parse_args()
    if args.markdown:
        if not RESULTS.exists():
            sys.exit(f"no results at {RESULTS}: run `python benchmarks/bench_allocation.py` first")
        print(markdown(json.loads(RESULTS.read_text())))
        return
    for scene in args.scenes:
        for quality in args.presets:
            row = measure(scene, quality)
            save(row)
            print(f"{scene:14s} {quality:9s} fields {row['field_bytes'] / 1e6:8.1f} MB  peak RSS {row['peak_rss_mb']:7.0f} MB"
                  f"  ({row['build_s']:.0f} s)", flush=True)


if __name__ == "__main__":
    main()
