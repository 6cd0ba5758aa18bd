"""Score your own forecaster on a PhysGaia scene, in memory and through a prediction file.

A forecaster is any object with a ``name`` and ``predict(context) -> (H, M, 3)`` positions. This
one, "damped velocity", extrapolates each particle's last velocity with exponential decay and
keeps it above the floor; it is compared with the oracle and the constant-velocity baseline,
then written as a prediction file and scored again by ``physgaia evaluate`` (JSON + PNG).

    python examples/evaluate_forecaster.py --scene JellyParty --seed 0 --out out/evaluate
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from physgaia_env.cli import main as physgaia
from physgaia_env.tasks import ForecastTask, forecast_oracle
from physgaia_env.tasks.baselines import constant_velocity
from physgaia_env.tasks.prediction_files import write_forecast


class DampedVelocity:
    name = "damped-velocity"

    def __init__(self, decay_per_frame: float = 0.8):
        self.decay = decay_per_frame

    def predict(self, context) -> np.ndarray:
        x = context.positions_m.astype(np.float64)
        step = x[-1] - x[-2]  # displacement per frame at the end of the context
        h = np.arange(1, context.horizon_frames + 1)
        travelled = (1 - self.decay**h) / (1 - self.decay)  # sum of decay^k, k < h
        pred = x[-1] + travelled[:, None, None] * step
        pred[..., 1] = np.maximum(pred[..., 1], 0.0)  # the floor is y = 0
        return pred.astype(np.float32)


def main(argv=None) -> Path:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scene", default="JellyParty")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("out/evaluate"))
    args = parser.parse_args(argv)

    task = ForecastTask.simulate(args.scene, seed=args.seed, quality="draft")
    for result in (forecast_oracle(task), task.evaluate(constant_velocity()), task.evaluate(DampedVelocity())):
        print(f"{result.model:>18}: TD {100 * result.score.td_m:6.2f} cm, AUOP {result.score.auop_mean:5.1f}")

    model = DampedVelocity()
    path = write_forecast(args.out / f"{model.name}.npz", model.predict(task.context()), model=model.name,
                          protocol=task.protocol.id, scored_frames=task.protocol.scored)
    physgaia(["evaluate", "forecast", str(path), "--scene", args.scene, "--seed", str(args.seed)])
    return args.out / f"{model.name}_outliers.png"


if __name__ == "__main__":
    main()
