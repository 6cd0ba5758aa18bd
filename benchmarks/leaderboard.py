"""The PhysGaia-Env leaderboard: oracle and baselines on every registered scene, TD, AUOP and parameter error.

Forecasting (protocol ``state-context/1``): for each scene and each test seed, the ground truth
is simulated at ``--quality`` (render-free, `physgaia_env.tasks.Simulator`); rows are the oracle
(the same scene with another seed: another particle sampling for MPM, other wind gusts for the
flags; the deterministic Lucy and Basin give the oracle zero error), the static, constant-velocity and
constant-acceleration extrapolations, and the GNS learned simulator trained on
``--gns-episodes`` simulated episodes of that scene (seeds 1000, 1001, ...; disjoint from the
test seeds). Scores are means over the test seeds.

Parameter inference (protocol ``state-observed/1``): episodes ``0 .. --inference-episodes - 1``
of the ``test`` and ``ood`` splits; rows are the prior's centre and the simulation search
(our simulator as forward model, scored by TD). Errors are means over episodes: log10 relative
error of scale parameters (E, viscosity), absolute error of nu. A search row records its
``objective`` and sweep ``schedule`` (`physgaia_env.tasks.baselines.parameter_search.OBJECTIVE`,
``SCHEDULE``); the table names them where a row was made by another one (the earlier all-particle
TD; an earlier schedule, `EARLIER_SCHEDULES`: rows without a ``schedule`` had no re-sweep). A
one-parameter search is the same under every schedule, so its row names none.

Scenes without an inference task (`physgaia_env.tasks.inference.NOT_INFERABLE`: Ice) get no
inference rows and the reason instead; ``--not-run MODEL REASON`` records why a model was left out
of the ``--scenes`` (a budget), and the table shows it in place of the row.

Results are merged into ``--out`` (JSON, written atomically) per scene, task and model, so
``--models gns`` reruns only the GNS rows; the Markdown table of everything in the file is
printed (and written next to it as ``.md``). Taichi is restarted between scenes
(`physgaia_env.runtime.restart_taichi`): a scene's kernels then hit the cache that a process
making that scene alone filled, whatever ran before it.

    python benchmarks/leaderboard.py                                # everything (tens of minutes on 2 cores)
    python benchmarks/leaderboard.py --scenes BouncingBalls --models static oracle
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from physgaia_env.runtime import restart_taichi
from physgaia_env.tasks import ForecastTask, InferenceTask, Simulator, forecast_oracle
from physgaia_env.tasks.baselines import PriorCentre, SimulationSearch, constant_acceleration, constant_velocity, static
from physgaia_env.tasks.baselines.parameter_search import EARLIER_SCHEDULES, NO_RESWEEP, SCHEDULE
from physgaia_env.tasks.inference import NOT_INFERABLE
from physgaia_env.tasks.results import save_json, save_text

SCENES = ("JellyParty", "BouncingBalls", "Cow", "Pancake", "Flags", "SingleFlag", "Tube", "Lucy", "Basin",
          "Ship", "Cereal", "Hanok", "Ice", "Pisa", "BoxSmoke", "SingleSmoke", "Falling")
FORECAST_MODELS = ("oracle", "static", "constant-velocity", "constant-acceleration", "gns")
INFERENCE_MODELS = ("prior-centre", "simulation-search")
KINEMATIC = {"static": static, "constant-velocity": constant_velocity, "constant-acceleration": constant_acceleration}
GNS_SEED_BASE = 1000


def _train_gns(simulator: Simulator, episodes: int, frames: int):
    from physgaia_env.tasks.baselines.gns import train_gns

    trajectories = [simulator.run(frames, seed=GNS_SEED_BASE + i) for i in range(episodes)]
    return train_gns(trajectories, seed=0)


def forecasting_rows(scene: str, simulator: Simulator, models, seeds, gns_episodes: int) -> dict:
    tasks = [ForecastTask.simulate(scene, seed=s, simulator=simulator) for s in seeds]
    rows = {}
    for model in models:
        t0 = time.perf_counter()
        if model == "oracle":
            results = [forecast_oracle(task, simulator=simulator) for task in tasks]
        else:
            forecaster = (_train_gns(simulator, gns_episodes, tasks[0].protocol.frames_needed)
                          if model == "gns" else KINEMATIC[model]())
            results = [task.evaluate(forecaster) for task in tasks]
        rows[model] = {
            "protocol": tasks[0].protocol.id,
            "quality": simulator.preset.name,
            "seeds": list(seeds),
            "td_m": float(np.mean([r.score.td_m for r in results])),
            "auop_mean": float(np.mean([r.score.auop_mean for r in results])),
            "seconds": time.perf_counter() - t0,
            "results": [r.to_dict() for r in results],
        }
        print(f"  {scene} forecast {model}: TD {rows[model]['td_m']:.4f} m, AUOP {rows[model]['auop_mean']:.1f}", flush=True)
    return rows


def inference_rows(scene: str, simulator: Simulator, models, episodes: int, points: int, sweeps: int) -> dict:
    rows = {}
    for model_name in models:
        t0 = time.perf_counter()
        model = PriorCentre() if model_name == "prior-centre" else SimulationSearch(points=points, sweeps=sweeps, simulator=simulator)
        per_split = {}
        for split in ("test", "ood"):
            results = [InferenceTask.simulate(scene, split, i, simulator=simulator).evaluate(model) for i in range(episodes)]
            overall = [r.errors["overall"] for r in results]
            per_split[split] = {kind: _mean_or_none([o[kind] for o in overall]) for kind in ("log10_relative", "absolute")}
            per_split[split]["results"] = [r.to_dict() for r in results]
            print(f"  {scene} inference {model_name} {split}: log10 err {_cell(per_split[split]['log10_relative'])}, "
                  f"abs err {_cell(per_split[split]['absolute'])}", flush=True)
        objective = {"objective": model.objective, "schedule": model.schedule} if model_name == "simulation-search" else {}
        rows[model_name] = {"protocol": "state-observed/1", "quality": simulator.preset.name, "episodes": episodes,
                            "seconds": time.perf_counter() - t0, **objective, **per_split}
    return rows


def _mean_or_none(values) -> float | None:
    """Mean of the errors of one kind; None where the scene infers no parameter of that kind."""
    values = [v for v in values if v is not None]
    return float(np.mean(values)) if values else None


def _cell(value: float | None) -> str:
    return "-" if value is None else f"{value:.3f}"


def markdown(board: dict) -> str:
    lines = [
        "| Scene | Model | TD (cm) | AUOP | log10 err (E, viscosity, bend, density, buoyancy, wind), test | nu abs err, test | log10 err, OOD | nu abs err, OOD |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for scene in [s for s in SCENES if s in board]:
        forecast, inference = board[scene].get("forecasting", {}), board[scene].get("inference", {})
        not_run = board[scene].get("not_run", {})
        for model in [m for m in FORECAST_MODELS if m in forecast]:
            row = forecast[model]
            lines.append(f"| {scene} | {model} | {100 * row['td_m']:.2f} | {row['auop_mean']:.1f} | | | | |")
        for models, reason in _not_run(not_run, FORECAST_MODELS, forecast):
            lines.append(f"| {scene} | {models} | not run: {reason} | | | | | |")
        if scene in NOT_INFERABLE:
            lines.append(f"| {scene} | parameter inference | | | no task: {NOT_INFERABLE[scene].split(';')[0]} | | | |")
            continue
        for model in [m for m in INFERENCE_MODELS if m in inference]:
            row = inference[model]
            lines.append(
                f"| {scene} | {_model_cell(model, row)} | | | {_cell(row['test']['log10_relative'])} | {_cell(row['test']['absolute'])} | "
                f"{_cell(row['ood']['log10_relative'])} | {_cell(row['ood']['absolute'])} |"
            )
        for models, reason in _not_run(not_run, INFERENCE_MODELS, inference):
            lines.append(f"| {scene} | {models} | | | not run: {reason} | | | |")
    return "\n".join(lines)


def _model_cell(model: str, row: dict) -> str:
    """The model's name, with the objective and schedule that produced the row where they are not the
    search's current ones (rows from before the per-material objective say "all-particle"; a search row
    without a schedule predates the full-band re-sweep; `EARLIER_SCHEDULES` says how each differs)."""
    if model != "simulation-search":
        return model
    notes = []
    if row.get("objective", SimulationSearch.objective) != SimulationSearch.objective:
        notes.append(f"{row['objective']} objective")
    schedule = row.get("schedule", NO_RESWEEP)
    if schedule != SCHEDULE and _parameters_searched(row) > 1:
        notes.append(EARLIER_SCHEDULES.get(schedule, f"schedule {schedule!r}"))
    return f"{model} ({', '.join(notes)})" if notes else model


def _parameters_searched(row: dict) -> int:
    """How many parameters an inference row's episodes inferred (its first result's count)."""
    results = row["test"].get("results") or [{}]
    per_parameter = results[0].get("metrics", {}).get("per_parameter", {})
    return sum(len(parameters) for parameters in per_parameter.values())


def _not_run(not_run: dict, models, rows: dict) -> list[tuple[str, str]]:
    """(models, reason) of the `models` without a row that have a --not-run or divergence reason,
    models of the same reason joined into one entry."""
    grouped: dict[str, list[str]] = {}
    for model in models:
        if model in not_run and model not in rows:
            grouped.setdefault(not_run[model], []).append(model)
    return [(", ".join(names), reason) for reason, names in grouped.items()]


@contextmanager
def _diverged(entry: dict, models):
    """Run a group of rows: on success forget earlier --not-run reasons of its models; if a
    simulation diverges, record that as their reason (and keep going with the next scene)."""
    from physgaia_env.world import SimulationError

    try:
        yield
    except SimulationError as error:
        reason = f"the simulation diverged ({str(error).split('; likely cause')[0]})"
        print(f"  {reason}", flush=True)
        for model in models:
            entry.setdefault("not_run", {})[model] = reason
    else:
        for model in models:
            entry.get("not_run", {}).pop(model, None)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", nargs="+", default=list(SCENES), choices=SCENES)
    parser.add_argument("--models", nargs="+", default=list(FORECAST_MODELS + INFERENCE_MODELS),
                        choices=FORECAST_MODELS + INFERENCE_MODELS)
    parser.add_argument("--quality", default="draft", choices=("draft", "default", "reference"))
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1], help="forecasting test seeds")
    parser.add_argument("--gns-episodes", type=int, default=8, help="simulated training episodes per scene for the GNS")
    parser.add_argument("--inference-episodes", type=int, default=1, help="episodes of each of the test and ood splits")
    parser.add_argument("--torch-threads", type=int, default=1,
                        help="torch threads for the GNS (one is fastest on a small shared CPU)")
    parser.add_argument("--search-points", type=int, default=5)
    parser.add_argument("--search-sweeps", type=int, default=2)
    parser.add_argument("--not-run", nargs=2, action="append", default=[], metavar=("MODEL", "REASON"),
                        help="record why MODEL was not run on --scenes (shown in the table in place of its row)")
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "leaderboard.json")
    args = parser.parse_args()
    unknown = sorted({m for m, _ in args.not_run} - set(FORECAST_MODELS + INFERENCE_MODELS))
    if unknown:
        parser.error(f"--not-run names unknown models {unknown}; models: {list(FORECAST_MODELS + INFERENCE_MODELS)}")
    if "gns" in args.models:
        import torch

        torch.set_num_threads(args.torch_threads)

    board = json.loads(args.out.read_text())["scenes"] if args.out.exists() else {}
    for scene in args.scenes:
        print(f"{scene}:", flush=True)
        simulator = Simulator(scene, args.quality)
        entry = board.setdefault(scene, {})
        for model, reason in args.not_run:
            entry.setdefault("not_run", {})[model] = reason
        forecast_models = [m for m in args.models if m in FORECAST_MODELS]
        if forecast_models:
            with _diverged(entry, forecast_models):
                entry.setdefault("forecasting", {}).update(
                    forecasting_rows(scene, simulator, forecast_models, args.seeds, args.gns_episodes))
        inference_models = [m for m in args.models if m in INFERENCE_MODELS and scene not in NOT_INFERABLE]
        if inference_models:
            with _diverged(entry, inference_models):
                entry.setdefault("inference", {}).update(
                    inference_rows(scene, simulator, inference_models, args.inference_episodes, args.search_points, args.search_sweeps))
        save_json({"machine": f"{platform.machine()} {platform.processor() or ''} CPU", "scenes": board}, args.out)  # after every scene: an interrupted run keeps what it finished
        del simulator
        restart_taichi()  # the next scene's kernels get a fresh process's cache keys, so it finds them cached
    table = markdown(board)
    save_text(table + "\n", args.out.with_suffix(".md"))
    print(table)


if __name__ == "__main__":
    main()
