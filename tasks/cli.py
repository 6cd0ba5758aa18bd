"""``physgaia evaluate``: score a prediction file and write versioned JSON (and the outlier plot).

::

    physgaia evaluate forecast pred.npz --ground-truth JellyParty_draft_seed000000.h5 --protocol state-context/1
    physgaia evaluate forecast pred.npz --scene JellyParty --seed 0 --quality draft     # simulate the ground truth
    physgaia evaluate parameters params.npz --episode JellyParty_draft_seed200000.h5
    physgaia evaluate parameters params.npz --scene JellyParty --split test --index 0   # simulate the observation

File layouts: `physgaia_env.tasks.prediction_files`. Outputs go to ``--out`` (default: the
prediction's folder) as ``<name>.json`` and, for forecasts, ``<name>_outliers.png``; ``<name>``
defaults to the prediction file's stem and must be a plain file name. Exit codes: 0 scored, 1 the simulated ground truth failed
(`physgaia_env.world.SimulationError`; the message names the scene, the frame and the likely cause),
2 invalid arguments or an invalid prediction (the message says what is wrong).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from physgaia_env.cli import UsageError, resolve_scene

QUALITIES = ("draft", "default", "reference")


def add_subcommands(subparsers) -> None:
    """Add ``evaluate`` (with ``forecast`` and ``parameters``) to the ``physgaia`` command."""
    evaluate = subparsers.add_parser(
        "evaluate",
        help="score a forecast or parameter prediction file (JSON + outlier plot)",
        description="Score a prediction file against ground truth from an episode file or a fresh simulation.",
    )
    kinds = evaluate.add_subparsers(dest="task", required=True, metavar="TASK")

    forecast = kinds.add_parser("forecast", help="trajectory forecast: TD, outlier curves, AUOP",
                                description="Score predicted positions (H, M, 3) of a protocol's scored frames.")
    forecast.add_argument("prediction", type=Path, help="forecast file (.npz, .h5)")
    source = forecast.add_mutually_exclusive_group(required=True)
    source.add_argument("--ground-truth", type=Path, metavar="EPISODE", help="episode file holding the ground truth")
    source.add_argument("--scene", help="simulate the ground truth of this scene instead (needs --seed)")
    forecast.add_argument("--seed", type=int, help="reset seed of the simulated ground truth")
    forecast.add_argument("--protocol", help="forecasting protocol id (default: the file's, else state-context)")
    _add_common(forecast)
    forecast.set_defaults(func=forecast_command)

    params = kinds.add_parser("parameters", help="physical-parameter inference: parameter errors",
                              description="Score predicted material parameters against an episode's true ones.")
    params.add_argument("prediction", type=Path, help="parameter file (.npz, .h5)")
    source = params.add_mutually_exclusive_group(required=True)
    source.add_argument("--episode", type=Path, help="observed episode file (its true parameters are the reference)")
    source.add_argument("--scene", help="simulate episode --index of --split of this scene instead")
    params.add_argument("--split", choices=("train", "val", "test", "ood"), help="split of the simulated episode")
    params.add_argument("--index", type=int, help="index of the simulated episode in its split")
    params.add_argument("--protocol", default="state-observed", help="inference protocol id (default: %(default)s)")
    _add_common(params)
    params.set_defaults(func=parameters_command)


def _add_common(parser) -> None:
    parser.add_argument("--quality", choices=QUALITIES, default="draft", help="preset of a simulated reference (default: %(default)s)")
    parser.add_argument("--out", type=Path, help="output folder (default: the prediction file's folder)")
    parser.add_argument("--name", type=_output_name, help="output file stem (default: the prediction file's stem)")


def _output_name(value: str) -> str:
    """A ``--name`` that keeps the outputs inside ``--out``: one plain file name, no path."""
    if value in ("", ".", "..") or any(sep in value for sep in ("/", "\\", "\0")):
        raise argparse.ArgumentTypeError(
            f"{value!r} is not a plain file name: leave out path separators, '.' and '..' "
            "(the outputs go inside --out; choose the folder with --out)"
        )
    return value


def _simulation_failed(error: Exception) -> int:
    print(f"physgaia evaluate: the simulated ground truth failed: {error}", file=sys.stderr)
    return 1


def _outputs(args) -> tuple[Path, str]:
    return (args.out or args.prediction.parent), (args.name or args.prediction.stem)


def forecast_command(args: argparse.Namespace) -> int:
    from physgaia_env.world import SimulationError

    from .forecasting import ForecastTask
    from .prediction_files import forecast_info, read_forecast
    from .protocols import forecast_protocol
    from .results import save_json, save_outlier_plot

    try:
        pred = forecast_info(args.prediction)
        protocol = forecast_protocol(args.protocol or pred["protocol"] or "state-context")
        if pred["protocol"] is not None and forecast_protocol(pred["protocol"]).id != protocol.id:
            raise ValueError(f"{args.prediction} was made for protocol {pred['protocol']!r}, evaluated as {protocol.id!r}")
        if pred["scored_frames"] is not None and list(pred["scored_frames"]) != list(protocol.scored):
            raise ValueError(
                f"{args.prediction}: scored_frames {pred['scored_frames'][:3].tolist()}... differ from protocol {protocol.id}'s "
                f"frames {protocol.scored.start}..{protocol.scored.stop - 1}"
            )
        if args.ground_truth is not None:
            if args.seed is not None:
                raise ValueError("--seed goes with --scene (the episode file has its own seed)")
            task = ForecastTask.from_episode(args.ground_truth, protocol)
        else:
            if args.seed is None:
                raise ValueError("--scene needs --seed: the reset seed of the ground-truth simulation")
            task = ForecastTask.simulate(resolve_scene(args.scene), seed=args.seed, quality=args.quality, protocol=protocol)
        positions = read_forecast(args.prediction, frames=protocol.horizon_frames, n_particles=task.truth.n_particles)["positions"]
        result = task.score(positions, model=pred["model"] or args.prediction.stem).to_dict()
    except ValueError as error:
        raise UsageError(str(error)) from None
    except SimulationError as error:
        return _simulation_failed(error)
    out, name = _outputs(args)
    json_path = save_json(result, out / f"{name}.json")
    plot_path = save_outlier_plot(result, out / f"{name}_outliers.png")
    m = result["metrics"]
    print(f"{result['scene']} {protocol.id} {result['model']}: TD {m['td_m']:.4g} m, AUOP {m['auop_mean']:.2f} "
          f"(mean over {len(m['thresholds'])} thresholds) -> {json_path}, {plot_path}")
    return 0


def parameters_command(args: argparse.Namespace) -> int:
    from physgaia_env.world import SimulationError

    from .inference import InferenceTask
    from .prediction_files import read_parameters
    from .results import save_json

    try:
        pred = read_parameters(args.prediction)
        if args.episode is not None:
            if args.split is not None or args.index is not None:
                raise ValueError("--split and --index go with --scene (the episode file is the observation)")
            task = InferenceTask.from_episode(args.episode, args.protocol)
        else:
            if args.split is None or args.index is None:
                raise ValueError("--scene needs --split and --index: which episode of which split to simulate")
            task = InferenceTask.simulate(resolve_scene(args.scene), args.split, args.index, quality=args.quality,
                                          protocol=args.protocol)
        result = task.score(pred["params"], model=pred["model"] or args.prediction.stem).to_dict()
    except ValueError as error:
        raise UsageError(str(error)) from None
    except SimulationError as error:
        return _simulation_failed(error)
    out, name = _outputs(args)
    json_path = save_json(result, out / f"{name}.json")
    overall = {k: v for k, v in result["metrics"]["overall"].items() if v is not None}
    print(f"{result['scene']} {task.protocol.id} {result['model']}: " + ", ".join(f"{k} error {v:.4g}" for k, v in overall.items())
          + f" -> {json_path}")
    return 0
