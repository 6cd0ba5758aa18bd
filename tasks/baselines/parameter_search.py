"""Parameter-inference baselines: the prior's centre, and a search with our simulator as forward model.

:class:`PriorCentre` predicts the middle of every declared range (geometric mean for scale
parameters): the score of knowing only the prior.

:class:`SimulationSearch` is analysis by synthesis. For candidate parameters ``theta`` it
simulates the observed frames with the package's own solver (at the observation's quality
preset, with a *different* particle sampling than the observation, since a real observer does not
know it) and scores the candidate by the Trajectory Distance between the simulated and observed
particles over the observed frames (matched at frame 0, where the geometry is the same)::

    theta* = argmin_theta  TD(simulate(theta)[0:F], observed[0:F])

In a growing point set (an emitter: ``observation.alive`` or the simulation's ``alive``) TD is the
oracle's (`physgaia_env.tasks.metrics.oracle_score`) from the first frame at which both hold
particles (Hanok's jets start empty): the simulated points alive there, matched to the observed
points alive there, each scored on the later frames where both exist; rows not yet born (held at
their birth position) are never compared.

The search is coordinate descent in each parameter's search coordinate (log10 for scale
parameters) over the whole declared band, out-of-distribution part included: sweep 1 evaluates
``points`` values evenly spaced over the band for each parameter in turn (the others held at their
current best); each later sweep tries the two neighbours of the best value at half the previous
spacing. A candidate whose simulation diverges scores +inf. Cost:
``n_params * (points + 2 * (sweeps - 1))`` simulations of F frames. Limits: the objective is only as informative as the observed motion
(E hardly matters before the first contact; nu is weakly identifiable when the motion is
mostly bending); it inherits the simulator's discretisation, so against ground truth from a finer
preset it is biased; it needs particles (state protocols).
"""

from __future__ import annotations

import numpy as np

from ..inference import InferenceObservation
from ..metrics import oracle_score, trajectory_distance
from ..rollout import Simulator


def _first_frame_with_points(alive: np.ndarray | None) -> int:
    """The first frame at which some row exists (0 without a mask; the frame count if none ever does)."""
    if alive is None:
        return 0
    frames = np.flatnonzero(alive.any(axis=1))
    return int(frames[0]) if len(frames) else len(alive)


class PriorCentre:
    """Predicts the centre of each prior range, whatever it observes."""

    name = "prior-centre"

    def predict(self, observation: InferenceObservation) -> dict[str, dict[str, float]]:
        out: dict[str, dict[str, float]] = {}
        for prior in observation.priors:
            out.setdefault(prior.material, {})[prior.parameter] = prior.centre
        return out


class SimulationSearch:
    """Coordinate search over the declared parameters, scored by TD against the observation."""

    name = "simulation-search"

    def __init__(self, *, points: int = 7, sweeps: int = 3, sampling_seed: int = 987_654, simulator: Simulator | None = None):
        if points < 2 or sweeps < 1:
            raise ValueError(f"points must be >= 2 and sweeps >= 1, got points={points}, sweeps={sweeps}")
        self.points, self.sweeps, self.sampling_seed = int(points), int(sweeps), int(sampling_seed)
        self._simulator = simulator
        self.history: list[tuple[dict, float]] = []  # (candidate, TD) of the last predict, in order

    def _simulator_for(self, observation: InferenceObservation) -> Simulator:
        sim = self._simulator
        if sim is None or sim.scene_name != observation.scene or sim.preset.name != observation.quality:
            sim = self._simulator = Simulator(observation.scene, observation.quality)
        return sim

    def _objective(self, observation, simulator, params) -> float:
        from physgaia_env.world import SimulationError

        merged = {m: {**observation.fixed_parameters.get(m, {}), **values} for m, values in params.items()}
        try:
            run = simulator.run(len(observation.observed_frames), seed=self.sampling_seed, params=merged)
        except SimulationError:
            return float("inf")
        if run.alive is None and observation.alive is None:
            return trajectory_distance(run.positions_m, observation.positions_m)
        first = max(_first_frame_with_points(run.alive), _first_frame_with_points(observation.alive))
        if first >= len(observation.positions_m):
            raise ValueError(f"no observed frame of {observation.scene} holds particles in both the observation and the simulation")
        window = slice(first, None)
        return oracle_score(run.positions_m[window], observation.positions_m[window],
                            alive_a=None if run.alive is None else run.alive[window],
                            alive_b=None if observation.alive is None else observation.alive[window]).td_m

    def predict(self, observation: InferenceObservation) -> dict[str, dict[str, float]]:
        if observation.positions_m is None:
            raise ValueError("simulation search compares particle trajectories: use a state protocol (state-observed)")
        simulator = self._simulator_for(observation)
        priors = observation.priors
        coords = np.array([p.search_coordinate(p.centre) for p in priors])
        self.history = []

        def params_at(c: np.ndarray) -> dict:
            out: dict[str, dict[str, float]] = {}
            for prior, s in zip(priors, c):
                out.setdefault(prior.material, {})[prior.parameter] = prior.from_search_coordinate(s)
            return out

        def evaluate(c: np.ndarray) -> float:
            candidate = params_at(c)
            td = self._objective(observation, simulator, candidate)
            self.history.append((candidate, td))
            return td

        best_td = np.inf
        spacing = 1.0 / (self.points - 1)
        for sweep in range(self.sweeps):
            for i in range(len(priors)):
                if sweep == 0:
                    grid = np.linspace(0.0, 1.0, self.points)
                else:  # refine: the two neighbours of the best value, at half the previous spacing
                    grid = coords[i] + np.array([-1.0, 1.0]) * spacing / 2**sweep
                for value in np.clip(grid, 0.0, 1.0):
                    trial = coords.copy()
                    trial[i] = value
                    td = evaluate(trial)
                    if td < best_td:
                        best_td, coords = td, trial
        if not np.isfinite(best_td):
            raise RuntimeError(f"every candidate simulation of {observation.scene} diverged; the observation cannot be matched")
        return params_at(coords)
