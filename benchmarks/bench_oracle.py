"""The forecasting oracle beside the static baseline, for every registered scene and preset.

The oracle (`physgaia_env.tasks.forecast_oracle`: the same scene from another particle
sampling, or other wind gusts) is the benchmark's floor; the static baseline
(`physgaia_env.tasks.baselines.static`) is what standing still scores. Where the oracle is not
well below static, a forecast is scored mostly against sampling noise. This script measures
both with the leaderboard's protocol (``state-context/1``, ground truth simulated render-free
by `physgaia_env.tasks.Simulator`, test seeds 0 and 1, oracle seed = test seed + 1, scores the
mean over the test seeds) at each preset, and their ratio oracle TD / static TD.

Each (scene, preset) runs in its own subprocess (a fresh Taichi runtime, its own peak memory);
its row is merged into ``--out`` (JSON, written atomically) as soon as it finishes, so an
interrupted run keeps what it finished and a rerun skips rows already there (``--force``
recomputes them). A run that exceeds ``--timeout-s`` or fails is recorded with its reason.
Within a row, a simulation the tasks ask for twice (the seed-1 run is test seed 1's ground
truth and test seed 0's oracle) is simulated once.

    python benchmarks/bench_oracle.py                                   # every scene at draft
    python benchmarks/bench_oracle.py --presets default --scenes Cow Pancake
    python benchmarks/bench_oracle.py --markdown                        # the README table of the file
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from physgaia_env.scenes import SCENES
from physgaia_env.tasks.results import save_json

RESULTS = Path(__file__).resolve().parent / "results" / "oracle.json"
PRESETS = ("draft", "default", "reference")
#: Run order of the default ``--scenes``: cheapest first (README seconds per frame), so a run
#: cut short by its budget has the most rows.
CHEAP_FIRST = ("SingleFlag", "Tube", "Flags", "Lucy", "BouncingBalls", "JellyParty", "Basin", "Pancake", "Cow",
               "SingleSmoke", "BoxSmoke", "Pisa", "Falling", "Ice", "Ship", "Cereal", "Hanok")


class ReusedRuns:
    """A `Simulator` that simulates each (frames, seed, parameters) once and returns the stored run after.

    Only `run` and `preset` are used by `ForecastTask.simulate` and `forecast_oracle`."""

    def __init__(self, simulator):
        self.simulator = simulator
        self.preset = simulator.preset
        self.simulations = 0
        self._runs: dict[tuple, object] = {}

    def run(self, frames: int, *, seed: int | None, params=None):
        scene = self.simulator.base_scene.with_parameters(params)
        key = (frames, seed, json.dumps(scene.parameters(), sort_keys=True))
        if key not in self._runs:
            self._runs[key] = self.simulator.run(frames, seed=seed, params=params)
            self.simulations += 1
        return self._runs[key]


def measure(scene: str, preset: str, seeds: list[int]) -> dict:
    """The oracle and static rows of one scene at one preset (the leaderboard's protocol)."""
    from physgaia_env.tasks import ForecastTask, Simulator, forecast_oracle
    from physgaia_env.tasks.baselines import static

    t0 = time.perf_counter()
    simulator = ReusedRuns(Simulator(scene, preset))
    tasks = [ForecastTask.simulate(scene, seed=s, simulator=simulator) for s in seeds]
    results = {
        "oracle": [forecast_oracle(task, simulator=simulator) for task in tasks],
        "static": [task.evaluate(static()) for task in tasks],
    }
    rows = {
        model: {
            "td_m": float(np.mean([r.score.td_m for r in rs])),
            "auop_mean": float(np.mean([r.score.auop_mean for r in rs])),
            "td_m_per_seed": [float(r.score.td_m) for r in rs],
            "auop_mean_per_seed": [float(r.score.auop_mean) for r in rs],
        }
        for model, rs in results.items()
    }
    return {
        "protocol": tasks[0].protocol.id,
        "quality": preset,
        "seeds": list(seeds),
        "points": int(tasks[0].truth.n_particles),
        **rows,
        "ratio_td": rows["oracle"]["td_m"] / rows["static"]["td_m"] if rows["static"]["td_m"] > 0 else None,
        "simulations": simulator.simulations,
        "seconds": time.perf_counter() - t0,
        "load_average_1min": os.getloadavg()[0],
    }


def _load(path: Path) -> dict:
    if not path.exists():
        return {"scenes": {}}
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as error:
        raise SystemExit(f"{path} is not valid JSON ({error}); delete it or pass another --out") from error


def _error_line(output: str) -> str:
    """The raised error's line of a traceback (the last line naming an Error), else the last line."""
    lines = [line for line in output.strip().splitlines() if line.strip()] or ["no output"]
    errors = [line for line in lines if "Error" in line.split(":")[0] or "Exception" in line.split(":")[0]]
    return (errors or lines)[-1]


def _run_one(scene: str, preset: str, seeds: list[int], timeout_s: float) -> dict:
    """`measure` in a subprocess; a timeout or a failure becomes a row with its reason."""
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "row.json"
        cmd = [sys.executable, __file__, "--worker", scene, preset, str(out), "--seeds", *map(str, seeds)]
        try:
            proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s)
        except subprocess.TimeoutExpired:
            return {"quality": preset, "not_run": f"exceeded the {timeout_s:.0f} s budget of this run (2 shared cores)"}
        if proc.returncode != 0 or not out.exists():
            return {"quality": preset, "not_run": f"failed (exit {proc.returncode}): {_error_line(proc.stderr or proc.stdout)}",
                    "seconds": time.perf_counter() - t0}
        return json.loads(out.read_text())


def _ratio_cell(row: dict) -> str:
    return "-" if row.get("ratio_td") is None else f"{row['ratio_td']:.2f}"


def markdown(board: dict) -> str:
    """One line per scene and preset: oracle and static TD (cm) and AUOP, and the ratio."""
    lines = ["| Scene | Preset | Points | Oracle TD (cm) | Static TD (cm) | Oracle / static | Oracle AUOP | Static AUOP |",
             "|---|---|---|---|---|---|---|---|"]
    for scene in [s for s in SCENES if s in board["scenes"]]:
        for preset in [p for p in PRESETS if p in board["scenes"][scene]]:
            row = board["scenes"][scene][preset]
            if "not_run" in row:  # the reason up to its first "; " (the JSON keeps the whole error, with its advice)
                lines.append(f"| {scene} | {preset} | | not run: {row['not_run'].split('; ')[0]} | | | | |")
                continue
            o, s = row["oracle"], row["static"]
            lines.append(f"| {scene} | {preset} | {row['points']:,} | {100 * o['td_m']:.2f} | {100 * s['td_m']:.2f} | "
                         f"{_ratio_cell(row)} | {o['auop_mean']:.1f} | {s['auop_mean']:.1f} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", nargs="+", default=list(CHEAP_FIRST), choices=sorted(SCENES))
    parser.add_argument("--presets", nargs="+", default=["draft"], choices=PRESETS)
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1], help="test seeds (the leaderboard's)")
    parser.add_argument("--timeout-s", type=float, default=3600.0, help="budget of one scene at one preset")
    parser.add_argument("--force", action="store_true", help="recompute rows already in --out")
    parser.add_argument("--markdown", action="store_true", help="print the table of --out and exit")
    parser.add_argument("--out", type=Path, default=RESULTS)
    parser.add_argument("--worker", nargs=3, metavar=("SCENE", "PRESET", "OUT"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        scene, preset, out = args.worker
        Path(out).write_text(json.dumps(measure(scene, preset, args.seeds)))
        return
    if args.markdown:
        print(markdown(_load(args.out)))
        return
    for scene in args.scenes:
        for preset in args.presets:
            board = _load(args.out)  # reread: another run may have merged rows meanwhile
            if not args.force and "td_m" in board["scenes"].get(scene, {}).get(preset, {}).get("oracle", {}):
                print(f"{scene} {preset}: in {args.out.name} already (--force recomputes)", flush=True)
                continue
            row = _run_one(scene, preset, args.seeds, args.timeout_s)
            board = _load(args.out)
            board["machine"] = f"{platform.machine()} CPU, {os.cpu_count()} cores (shared)"
            board.setdefault("scenes", {}).setdefault(scene, {})[preset] = row
            args.out.parent.mkdir(parents=True, exist_ok=True)
            save_json(board, args.out)
            if "not_run" in row:
                print(f"{scene} {preset}: not run: {row['not_run']}", flush=True)
            else:
                print(f"{scene} {preset}: oracle {100 * row['oracle']['td_m']:.2f} cm, static "
                      f"{100 * row['static']['td_m']:.2f} cm, ratio {_ratio_cell(row)} "
                      f"({row['seconds']:.0f} s, load {row['load_average_1min']:.1f})", flush=True)


if __name__ == "__main__":
    main()
