"""The speed-accuracy study (`physgaia_env.tradeoff`) for every registered scene, merged into one file.

Each scene runs at draft and default (and reference where it is the finest) against its finest
run, with the short horizon `HORIZONS` gives it (frames recorded after ``start`` untimed ones),
seeds 0 and 1 (the second is the sampling floor), every preset in its own subprocess (peak RSS),
rendering timed at 160 x 180 on every rig camera. The finest run is ``reference`` on every
scene in `HORIZONS` (``--finest`` overrides it; a scene's JSON says which). The smoke scenes' finest is reference, run
once (seed 0, `FINEST_ONCE`): their rows also give the density L1 error. After each scene the
merged study is written (atomically) to ``benchmarks/results/tradeoff.json``, to the package's
stored study ``physgaia_env/studies/tradeoff.json`` (what ``quality={"max_error": ...}`` reads),
and the Pareto plot to ``benchmarks/results/tradeoff.png``; a rerun of some scenes keeps the others.

    python benchmarks/bench_tradeoff.py [--scenes JellyParty Flags ...] [--frames N] [--finest reference]
    python benchmarks/bench_tradeoff.py --markdown     # the README table of benchmarks/results/tradeoff.json
"""

from __future__ import annotations

import argparse
import fcntl
import json
import pathlib
import sys
import tempfile

import physgaia_env
from physgaia_env import tradeoff

ROOT = pathlib.Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results" / "tradeoff.json"
PLOT = ROOT / "benchmarks" / "results" / "tradeoff.png"
SHIPPED = ROOT / "physgaia_env" / "studies" / "tradeoff.json"

#: scene: (frames, start, finest). Lucy and Basin start at frame 24, as their contacts begin; the
#: others from reset. Scenes not listed get DEFAULT_HORIZON.
HORIZONS = {
    "JellyParty": (8, 0, "reference"),
    "BouncingBalls": (24, 0, "reference"),
    "Flags": (12, 0, "reference"),
    "SingleFlag": (12, 0, "reference"),
    "Tube": (12, 0, "reference"),
    "Lucy": (8, 24, "reference"),
    "Basin": (8, 24, "reference"),
    "Cow": (4, 0, "reference"),  # about 127 s a frame on one thread
    "Pancake": (4, 0, "reference"),  # about 77 s a frame
    "Ice": (4, 6, "reference"),  # about 10 s a frame on two threads
    "Ship": (2, 0, "reference"),  # its reference: about 13 s a frame on one thread
    "Cereal": (3, 0, "reference"),  # about 15 s a frame
    "Hanok": (1, 1, "reference"),  # its pours begin after reset: no point exists at frame 0; about 99 s a frame
    # smoke against reference (128 cells, 30 - 90 s a frame here): a quarter second of plume once it has risen
    "SingleSmoke": (6, 8, "reference"),
    "Pisa": (6, 8, "reference"),
    "BoxSmoke": (6, 12, "reference"),
    "Falling": (6, 4, "reference"),
}
#: Scenes whose finest run, when it is reference, is made once (seed 0): the smoke. Their finest row
#: then has no sampling floor of its own; every coarser preset still runs both seeds.
FINEST_ONCE = {"SingleSmoke", "Pisa", "BoxSmoke", "Falling"}
DEFAULT_HORIZON = (4, 0, "default")
LADDER = ("draft", "default", "reference")


def merge(scene: str, result: dict) -> dict:
    """Add one scene's study to the merged file and write it, the shipped copy and the plot
    (under a lock: several runs of this script may share the file)."""
    RESULTS.parent.mkdir(exist_ok=True)
    with open(pathlib.Path(tempfile.gettempdir()) / "physgaia_bench_tradeoff.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        return _merge(scene, result)


def _merge(scene: str, result: dict) -> dict:
    data = json.loads(RESULTS.read_text()) if RESULTS.exists() else {"study_version": tradeoff.STUDY_VERSION, "scenes": {}}
    data["study_version"] = tradeoff.STUDY_VERSION
    data["scenes"][scene] = result
    data["scenes_without_rows"] = sorted(set(physgaia_env.SCENES) - set(data["scenes"]))
    for path in (RESULTS, SHIPPED):
        tradeoff.write_json(data, path)
    tradeoff.plot(data["scenes"], PLOT)
    return data


def _solver_note(row: dict, finest: bool) -> str:
    """The row's headline solver measure (module docstring of `physgaia_env.tradeoff`); the density
    error is left out of the finest row (0 by construction)."""
    parts = []
    for family, measures in row["solver"].items():
        if "volume_change_max" in measures:
            parts.append(f"max abs(J-1) {100 * measures['volume_change_max']:.1f} %")
        if "mean_strain_mean" in measures:
            parts.append(f"strain {100 * measures['mean_strain_mean']:.2f} %")
        if "volume_error_max_abs" in measures:
            parts.append(f"volume {100 * measures['volume_error_max_abs']:.1f} %")
    density = row["error"].get("density_l1_relative")
    if density is not None and not finest:
        parts.append(f"density L1 {100 * density['mean']:.1f} % (max {100 * density['max']:.1f})")
    return ", ".join(parts)


def _percent(floor: dict | None, key: str, digits: int) -> str:
    """A floor's error in % of the extent; '-' for a finest run made once (no floor of its own)."""
    if floor is None:
        return "-"
    value = floor[key]["mean"] if isinstance(floor[key], dict) else floor[key]
    return f"{100 * value:.{digits}f}"


def markdown(data: dict) -> str:
    """The README table of the merged study: errors in % of the extent, against each scene's finest run."""
    lines = ["| scene (finest, frames) | preset | grids, cloth vertices | sim s / frame | peak RSS (MB) | COM error % (mean / max) "
             "| COM floor % | TD % | TD floor % | rigid rotation error (deg, mean) | solver |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    order = list(physgaia_env.SCENES)
    for scene, study in sorted(data["scenes"].items(), key=lambda item: order.index(item[0]) if item[0] in order else len(order)):
        for name, row in tradeoff.ordered_rows(study):
            error, floor = row["error"], row["floor"]
            grid = tradeoff.grid_label(row) + (f", {row['cloth_vertices']} cloth vertices" if row["cloth_vertices"] else "")
            com = error["body_com_error_fraction"]
            rotation = "-" if error["orientation_error_deg"] is None else f"{error['orientation_error_deg']['mean']:.2f}"
            lines.append(
                f"| {scene} ({study['finest']}, {study['frames']} from {study['start']}) | {name} | {grid} | "
                f"{row['sim_s_per_frame']:.3g} | {row['peak_rss_mb']:.0f} | {100 * com['mean']:.3f} / {100 * com['max']:.3f} | "
                f"{_percent(floor, 'body_com_error_fraction', 3)} | {100 * error['td_fraction']:.2f} | "
                f"{_percent(floor, 'td_fraction', 2)} | {rotation} | {_solver_note(row, name == study['finest'])} |"
            )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", nargs="+", default=list(physgaia_env.SCENES), choices=list(physgaia_env.SCENES))
    parser.add_argument("--frames", type=int, help="override every scene's frames")
    parser.add_argument("--finest", choices=["default", "reference", "study"], help="override every scene's finest preset")
    parser.add_argument("--markdown", action="store_true", help="print the README table of the stored results and exit")
    args = parser.parse_args()
    if args.markdown:
        print(markdown(json.loads(RESULTS.read_text())))
        return
    data = None
    for scene in args.scenes:
        frames, start, finest = HORIZONS.get(scene, DEFAULT_HORIZON)
        frames, finest = args.frames or frames, args.finest or finest
        presets = LADDER[: LADDER.index(finest) + 1] if finest in LADDER else list(LADDER)
        print(f"{scene}: presets {presets}, finest {finest!r}, {frames} frames from frame {start}", file=sys.stderr, flush=True)
        try:
            result = tradeoff.study(scene, presets, finest=finest, frames=frames, start=start, seeds=(0, 1), isolate=True,
                                    finest_seeds=(0,) if scene in FINEST_ONCE and finest == "reference" else None, progress=lambda line: print(line, file=sys.stderr, flush=True))
        except (RuntimeError, ValueError) as error:  # one scene's failure is reported, the others still run
            print(f"{scene}: study failed: {error}", file=sys.stderr, flush=True)
            continue
        data = merge(scene, result)
        print(tradeoff.table({scene: result}), flush=True)
    if data is not None:
        print(f"scenes without rows: {data['scenes_without_rows']}")


if __name__ == "__main__":
    main()
