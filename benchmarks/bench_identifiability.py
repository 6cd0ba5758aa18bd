"""How well the simulation search's objective identifies each parameter: its landscape around the truth.

For one inference episode (``state-observed/1``, the leaderboard's test or OOD episode 0) and
each declared parameter, the search's objective (`objective_scores`: the TD of the parameter's
material's bodies against the observation) is evaluated with that parameter moved by each
``--offsets`` value from its truth, every other parameter at its truth. An offset is a fraction of
the parameter's whole declared band in the search's own coordinate (`ParameterPrior.search_coordinate`:
log10 for scale parameters, so 0.01 of a bend band of 1.8 decades is a factor 1.04); the search's
first sweep has 0.25 between its points. Offsets that leave the band are not simulated; a simulation
that diverges (`SimulationError`, which the search scores as no match) is listed under ``diverged``. Two
particle samplings (and, for the flags, wind gusts) simulate:

- the episode's own seed: the observation is reproduced exactly at offset 0 (TD 0), so the
  landscape shows how fast the motion moves away from the observed one as the parameter does;
- the search's own sampling seed (`SimulationSearch`'s ``sampling_seed``), as the search sees it.

A parameter is identifiable by the search where the second landscape has its minimum near offset
0 with a rise beside it larger than its noise. A landscape that is 0 at offset 0 and flat beside
it, even with the episode's seed, is a chaotic motion: a small change of the parameter gives
another motion altogether, and no trajectory distance finds the parameter.

    python benchmarks/bench_identifiability.py --scenes SingleFlag Flags [--splits test ood]
    python benchmarks/bench_identifiability.py --scenes Basin --seeds episode

Rows are merged into ``benchmarks/results/identifiability.json`` (written atomically) by
(scene, split) as each finishes; ``--markdown`` prints the tables of that file, ``--summary`` one line
per parameter (`summary`).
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
from physgaia_env.world import SimulationError

RESULTS = Path(__file__).resolve().parent / "results" / "identifiability.json"
OFFSETS = (-0.5, -0.25, -0.1, -0.02, -0.005, -0.0005, 0.0, 0.0005, 0.005, 0.02, 0.1, 0.25, 0.5)
SEED_KINDS = ("episode", "search")


def landscape(scene: str, split: str, offsets, quality: str = "draft", seeds=SEED_KINDS) -> dict:
    """The objective (m) of each parameter at its truth moved by each of `offsets` (None outside its
    band), for each of `seeds` (`SEED_KINDS`: the episode's seed, the search's)."""
    simulator = Simulator(scene, quality)
    task = InferenceTask.simulate(scene, split, 0, quality=quality, simulator=simulator)
    observation = task.observation()
    truth = task.true_parameters()
    frames = len(observation.observed_frames)
    known = {"episode": task.truth.seed, "search": SimulationSearch().sampling_seed}
    seeds = {kind: known[kind] for kind in seeds}
    start = time.perf_counter()
    rows = {}
    for prior in observation.priors:
        bodies = objective_bodies(observation, prior)
        true_value = truth[prior.material][prior.parameter]
        at = prior.search_coordinate(true_value)
        values = [true_value if offset == 0 else prior.from_search_coordinate(at + offset) if 0 <= at + offset <= 1 else None
                  for offset in offsets]
        per_seed, diverged = {}, {}
        for label, seed in seeds.items():
            scores = []
            for offset, value in zip(offsets, values):
                if value is None:
                    scores.append(None)
                    continue
                params = {m: {**observation.fixed_parameters.get(m, {}), **v} for m, v in truth.items()}
                params[prior.material] = {**params[prior.material], prior.parameter: value}
                try:
                    run = simulator.run(frames, seed=seed, params=params)
                except SimulationError:  # as the search scores it: no match (here no number)
                    scores.append(None)
                    diverged.setdefault(label, []).append(offset)
                    continue
                scores.append(float(objective_scores(observation, run, [bodies])[bodies]))
            per_seed[label] = scores
        rows[prior.key] = {"true": float(true_value), "band_position": at, "values": values,
                           "objective_bodies": list(bodies) if bodies else None, "objective_m": per_seed,
                           "diverged": diverged}
    return {"quality": quality, "observed_frames": frames, "seeds": seeds, "offsets": list(offsets),
            "seconds": time.perf_counter() - start, "parameters": rows}


def _offset_label(offset: float) -> str:
    return f"{offset:+g}" if offset else "0"


def markdown(board: dict) -> str:
    lines = []
    for scene, splits in board["scenes"].items():
        for split, row in splits.items():
            header = " | ".join(_offset_label(offset) for offset in row["offsets"])
            lines += [f"**{scene}, {split} episode** (objective TD in cm at the truth moved by a fraction of the band; "
                      f"{row['observed_frames']} frames, {row['quality']})",
                      "", f"| parameter | seed | {header} |", "|---|---|" + "---|" * len(row["offsets"])]
            for key, p in row["parameters"].items():
                for label, scores in p["objective_m"].items():
                    failed = p.get("diverged", {}).get(label, [])
                    cells = " | ".join("diverged" if o in failed else "-" if s is None else f"{100 * s:.2f}"
                                       for o, s in zip(row["offsets"], scores))
                    lines.append(f"| {key} (true {p['true']:.3g}) | {label} ({row['seeds'][label]}) | {cells} |")
            lines.append("")
    return "\n".join(lines)


def _mean_at(row: dict, scores: list, magnitude: float) -> float | None:
    """Mean of `scores` at the offsets of size `magnitude` (either side) that lie in the band; None if neither does."""
    picked = [s for o, s in zip(row["offsets"], scores) if abs(abs(o) - magnitude) < 1e-12 and s is not None]
    return sum(picked) / len(picked) if picked else None


def summary(board: dict, near: float = 0.02, far: float = 0.25) -> str:
    """One line per (scene, split, parameter): the objective at the truth, at `near` and at `far` from it
    (means of both sides), for the episode's seed (0 at the truth; near as high as far: chaotic) and
    for the search's (its value at the truth is the sampling floor), and where the search's is lowest."""
    cm = lambda v: "-" if v is None else f"{100 * v:.2f}"  # noqa: E731
    lines = [f"| scene | episode | parameter | episode seed: TD at {near:g} / {far:g} of the band (cm) | "
             f"search seed: TD at 0 / {near:g} / {far:g} (cm), lowest at |", "|---|---|---|---|---|"]
    for scene, splits in board["scenes"].items():
        for split, row in splits.items():
            for key, p in row["parameters"].items():
                episode = p["objective_m"].get("episode")
                cells = [f"{cm(_mean_at(row, episode, near))} / {cm(_mean_at(row, episode, far))}" if episode else "-"]
                search = p["objective_m"].get("search")
                simulated = [(s, o) for o, s in zip(row["offsets"], search or []) if s is not None]
                if simulated:
                    cells.append(" / ".join(cm(_mean_at(row, search, m)) for m in (0.0, near, far))
                                 + f", {_offset_label(min(simulated)[1])}")
                else:  # not run (`--seeds episode`), or every candidate diverged
                    cells.append("-")
                lines.append(f"| {scene} | {split} | {key} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", nargs="+", default=["SingleFlag"])
    parser.add_argument("--splits", nargs="+", default=["test", "ood"], choices=["test", "ood"])
    parser.add_argument("--offsets", nargs="+", type=float, default=list(OFFSETS),
                        help="moves from the truth, as fractions of the parameter's band in the search coordinate")
    parser.add_argument("--seeds", nargs="+", default=list(SEED_KINDS), choices=SEED_KINDS,
                        help="whose seed simulates: the episode's, the search's (one is enough for a deterministic scene)")
    parser.add_argument("--markdown", action="store_true", help="print the tables of --out and exit")
    parser.add_argument("--summary", action="store_true", help="print the one-line-per-parameter table of --out and exit")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    board = json.loads(args.out.read_text()) if args.out.exists() else {"machine": platform.processor() or platform.machine(), "scenes": {}}
    if args.markdown or args.summary:
        print(summary(board) if args.summary else markdown(board))
        return
    for scene in args.scenes:
        for split in args.splits:
            row = landscape(scene, split, args.offsets, seeds=args.seeds)
            board = json.loads(args.out.read_text()) if args.out.exists() else board  # rows another run merged meanwhile
            board["scenes"].setdefault(scene, {})[split] = row
            save_json(board, args.out)
            print(f"{scene} {split}: {row['seconds']:.0f} s", flush=True)
    print(markdown(board))


if __name__ == "__main__":
    main()
