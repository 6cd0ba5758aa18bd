"""How well the simulation search's objective identifies each parameter: its landscape around the truth.

For one inference episode (``state-observed/1``, the leaderboard's test or OOD episode 0) and
each declared parameter, the search's objective (`objective_scores`: the TD of the parameter's
material's bodies against the observation) is evaluated with that parameter scaled by each
``--factors`` value around its true value, every other parameter at its truth, for two particle
samplings (and, for the flags, wind gusts):

- the episode's own seed: the observation is reproduced exactly at factor 1 (TD 0), so the
  landscape shows how fast the motion moves away from the observed one as the parameter does;
- the search's own sampling seed (`SimulationSearch`'s ``sampling_seed``), as the search sees it.

A parameter is identifiable by the search where the second landscape has its minimum near factor
1 with a rise beside it larger than its noise. A landscape that is 0 at factor 1 and flat beside
it, even with the episode's seed, is a chaotic motion: a small change of the parameter gives
another motion altogether, and no trajectory distance finds the parameter.

    python benchmarks/bench_identifiability.py --scenes SingleFlag Flags [--splits test ood]
    python benchmarks/bench_identifiability.py --scenes Basin --seeds episode --factors 0.5 0.8 1 1.25 2

Rows are merged into ``benchmarks/results/identifiability.json`` (written atomically) by
(scene, split); ``--markdown`` prints the table of that file.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

from physgaia_env.tasks import InferenceTask, Simulator
from physgaia_env.tasks.baselines import SimulationSearch
from physgaia_env.tasks.baselines.parameter_search import objective_bodies, objective_scores
from physgaia_env.tasks.results import save_json

RESULTS = Path(__file__).resolve().parent / "results" / "identifiability.json"
FACTORS = (0.25, 0.5, 0.8, 0.95, 0.99, 1.0, 1.01, 1.05, 1.25, 2.0, 4.0)
SEED_KINDS = ("episode", "search")


def landscape(scene: str, split: str, factors, quality: str = "draft", seeds=SEED_KINDS) -> dict:
    """The objective (m) of each parameter at each factor times its truth, for each of `seeds`
    (`SEED_KINDS`: the episode's seed, the search's)."""
    simulator = Simulator(scene, quality)
    task = InferenceTask.simulate(scene, split, 0, quality=quality, simulator=simulator)
    observation = task.observation()
    truth = task.true_parameters()
    frames = len(observation.observed_frames)
    seeds = {kind: {"episode": task.truth.seed, "search": SimulationSearch().sampling_seed}[kind] for kind in seeds}
    start = time.perf_counter()
    rows = {}
    for prior in observation.priors:
        bodies = objective_bodies(observation, prior)
        true_value = truth[prior.material][prior.parameter]
        per_seed = {}
        for label, seed in seeds.items():
            scores = []
            for factor in factors:
                params = {m: {**observation.fixed_parameters.get(m, {}), **values} for m, values in truth.items()}
                params[prior.material] = {**params[prior.material], prior.parameter: true_value * factor}
                run = simulator.run(frames, seed=seed, params=params)
                scores.append(float(objective_scores(observation, run, [bodies])[bodies]))
            per_seed[label] = scores
        rows[prior.key] = {"true": float(true_value), "objective_bodies": list(bodies) if bodies else None,
                           "objective_m": per_seed}
    return {"quality": quality, "observed_frames": frames, "seeds": seeds, "factors": list(factors),
            "seconds": time.perf_counter() - start, "parameters": rows}


def markdown(board: dict) -> str:
    lines = []
    for scene, splits in board["scenes"].items():
        for split, row in splits.items():
            header = " | ".join(f"x{f:g}" for f in row["factors"])
            lines += [f"**{scene}, {split} episode** (objective TD in cm; {row['observed_frames']} frames, {row['quality']})",
                      "", f"| parameter | seed | {header} |", "|---|---|" + "---|" * len(row["factors"])]
            for key, p in row["parameters"].items():
                for label, scores in p["objective_m"].items():
                    cells = " | ".join(f"{100 * s:.2f}" for s in scores)
                    lines.append(f"| {key} (true {p['true']:.3g}) | {label} ({row['seeds'][label]}) | {cells} |")
            lines.append("")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", nargs="+", default=["SingleFlag"])
    parser.add_argument("--splits", nargs="+", default=["test", "ood"], choices=["test", "ood"])
    parser.add_argument("--factors", nargs="+", type=float, default=list(FACTORS))
    parser.add_argument("--seeds", nargs="+", default=list(SEED_KINDS), choices=SEED_KINDS,
                        help="whose seed simulates: the episode's, the search's (one is enough for a deterministic scene)")
    parser.add_argument("--markdown", action="store_true", help="print the table of --out and exit")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    board = json.loads(args.out.read_text()) if args.out.exists() else {"machine": platform.processor() or platform.machine(), "scenes": {}}
    if args.markdown:
        print(markdown(board))
        return
    for scene in args.scenes:
        for split in args.splits:
            board["scenes"].setdefault(scene, {})[split] = row = landscape(scene, split, args.factors, seeds=args.seeds)
            save_json(board, args.out)
            print(f"{scene} {split}: {row['seconds']:.0f} s", flush=True)
    print(markdown(board))


if __name__ == "__main__":
    main()
