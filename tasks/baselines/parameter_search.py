"""Parameter-inference baselines: the prior's centre, and a search with our simulator as forward model.

:class:`PriorCentre` predicts the middle of every declared range (geometric mean for scale
parameters): the score of knowing only the prior.

:class:`SimulationSearch` is analysis by synthesis. For candidate parameters ``theta`` it
simulates the observed frames with the package's own solver (at the observation's quality
preset, with a *different* particle sampling than the observation, since a real observer does not
know it) and scores the candidate by a Trajectory Distance between the simulated and observed
particles over the observed frames (matched at frame 0, where the geometry is the same)::

    theta* = argmin_theta  J_p(simulate(theta)[0:F], observed[0:F])

The objective ``J_p`` depends on the parameter ``p`` being swept (:data:`OBJECTIVE`,
"per-material"). For a parameter of material ``M`` it is the mean, with equal weight per body, of
the TD of each body made of ``M`` (the simulated points of that body matched to the observed points
of the same body, by the per-particle ``body_id`` / ``material_id`` every observation carries).
The all-particle TD let the bodies with the most points decide every parameter: on Pancake the
resting pancakes outnumber the honey, so the honey's viscosity was chosen by the pancakes'
sampling noise. Equal weight per body, rather than per point, keeps a body sampled densely (a
volume of MPM particles) from outweighing one sampled sparsely (a rigid body's surface points) of
the same material, and matching inside each body keeps one body's points from being matched to a
neighbour's. A parameter of no body (Pisa's wind: a scene-level parameter) keeps the TD over all
particles. Where one body holds every point (Cow, SingleFlag, Hanok, ...) the two objectives agree.
A candidate enters the search only by beating the incumbent under the swept parameter's
objective, so each simulation's score is computed once for every objective the priors need.

In a growing point set (an emitter: ``observation.alive`` or the simulation's ``alive``) TD is the
oracle's (`physgaia_env.tasks.metrics.oracle_score`) from the first frame at which both hold
particles (Hanok's jets start empty), per body: the simulated points alive there, matched to the
observed points alive there, each scored on the later frames where both exist; rows not yet born
(held at their birth position) are never compared. A body that holds no point in both within the
observed frames says nothing and is left out of its material's mean.

The search is coordinate descent in each parameter's search coordinate (log10 for scale
parameters) over the whole declared band, out-of-distribution part included: sweep 1 evaluates
``points`` values evenly spaced over the band for each parameter in turn (the others held at their
current best). Each later sweep (a refinement) tries the two neighbours of the best value at half
the previous spacing. In the default ``schedule`` (`SCHEDULE`), with more than one parameter, each
parameter's band is swept once more after the first sweep and again after the refinements, the
others now at their new values, and the last refinement is repeated after that: a parameter swept
while the others were still far off can have settled on a value that made up for them, which a
refinement, trying only neighbours, never undoes. Both re-sweeps are needed on Pancake's OOD
episode: swept first with the pancakes at the prior's centre, the honey goes to 8 Pa s against a
true 0.021; at the first re-sweep the pancakes' nu is still at a grid value (0.45, true 0.44), where
the honey's own TD still prefers 8 Pa s; only once the refinement has moved nu (to 0.40) does the
honey's TD prefer the band's low end (0.0125 Pa s: 0.23 decades from the truth). A candidate already
simulated is not simulated again (its scores are kept): a re-sweep costs nothing where no other
parameter moved since that parameter's last sweep, and a one-parameter search is the plain
coordinate search. A candidate whose simulation diverges scores +inf. Cost: at most
``n_params * (points + 2 * sweeps) + n_params * (2 * points - 1)`` simulations of F frames (plus
one nearest-neighbour match per body and candidate, small beside a simulation).
Limits: the objective is only as informative as the observed motion of the material's own bodies
(E hardly matters before the first contact; nu is weakly identifiable when the motion is mostly
bending), and what a material does to the other bodies (the honey pressing on the pancakes, the
ship displacing water) is not scored when its parameter is swept; coordinate descent can still stop
in a valley that no single parameter's sweep leaves; a chaotic motion identifies nothing, and a better
search of its objective only finds a lower plateau value farther from the truth (a flag fluttering in
gusts, with the observation's own gusts: TD 0 at the true bend and about as high at 0.2 % off it as at
2.8x; Basin's boxes landing on the cloth: TD 0 at the true density and 5.6 - 8 cm at 3e-6 of it off; a
parameter whose effect is smooth but smaller than another sampling's offset, as Hanok's OOD viscosity;
see ``benchmarks/bench_identifiability.py``); it inherits the simulator's discretisation, so
against ground truth from a finer preset it is biased; it needs particles (state protocols).
"""

from __future__ import annotations

import numpy as np

from ..inference import InferenceObservation, ParameterPrior
from ..metrics import oracle_score, trajectory_distance
from ..rollout import Simulator

#: The objective :class:`SimulationSearch` minimises (recorded with the leaderboard's rows): per
#: material, the equal-weight mean of its bodies' TDs (module docstring). The earlier one was
#: "all-particle": one TD over every point, whatever parameter was swept.
OBJECTIVE = "per-material"
#: The sweep schedule (recorded with the leaderboard's rows): one full-band sweep, a full-band
#: re-sweep, the refinements, a second full-band re-sweep and the last refinement again.
SCHEDULE = "full band, full-band re-sweep, refinements, full-band re-sweep, last refinement"
NO_RESWEEP = "full band, refinements"  # the first schedule (rows without a recorded schedule)
ONE_RESWEEP = "full band, full-band re-sweep, refinements"
#: Earlier schedules that rows of the leaderboard may have been made by, each with how it differs from `SCHEDULE`.
EARLIER_SCHEDULES = {NO_RESWEEP: "no re-sweep", ONE_RESWEEP: "no re-sweep after the refinements"}
#: Each schedule's sweeps with more than one parameter, from the full-band sweep and the refinements.
_STAGES = {
    SCHEDULE: lambda full, refinements: full + full + refinements + full + refinements[-1:],
    ONE_RESWEEP: lambda full, refinements: full + full + refinements,
    NO_RESWEEP: lambda full, refinements: full + refinements,
}
ALL_PARTICLES = None  # the objective key of a parameter that belongs to no body


def check_schedule(schedule: str) -> str:
    """`schedule` if it is `SCHEDULE` or one of `EARLIER_SCHEDULES`; a ValueError naming them otherwise."""
    if schedule not in _STAGES:
        raise ValueError(f"unknown sweep schedule {schedule!r}; known: {list(_STAGES)}")
    return schedule


def sweep_stages(schedule: str, n_params: int, sweeps: int) -> list[tuple[int, bool]]:
    """The sweeps of `schedule` in order, each as (refinement level, full band?): level 0 with the full
    band, level k >= 1 the two neighbours at the first spacing / 2**k. With one parameter every
    schedule is the plain coordinate search (nothing else moves between its sweeps)."""
    full, refinements = [(0, True)], [(level, False) for level in range(1, sweeps)]
    return full + refinements if n_params == 1 else _STAGES[check_schedule(schedule)](full, refinements)


def _first_frame_with_points(alive: np.ndarray | None) -> int:
    """The first frame at which some row exists (0 without a mask; the frame count if none ever does)."""
    if alive is None:
        return 0
    frames = np.flatnonzero(alive.any(axis=1))
    return int(frames[0]) if len(frames) else len(alive)


def _td(sim: np.ndarray, sim_alive: np.ndarray | None, obs: np.ndarray, obs_alive: np.ndarray | None) -> float | None:
    """TD of the simulated points against the observed ones (the oracle's, from the first frame at which
    both hold points, where a set grows); None if no frame holds points in both."""
    if sim_alive is not None and sim_alive.all():
        sim_alive = None
    if obs_alive is not None and obs_alive.all():
        obs_alive = None
    if sim_alive is None and obs_alive is None:
        return trajectory_distance(sim, obs)
    first = max(_first_frame_with_points(sim_alive), _first_frame_with_points(obs_alive))
    if first >= len(obs):
        return None
    window = slice(first, None)
    return oracle_score(sim[window], obs[window], alive_a=None if sim_alive is None else sim_alive[window],
                        alive_b=None if obs_alive is None else obs_alive[window]).td_m


def _rows(names: tuple[str, ...], body_id: np.ndarray, body: str) -> np.ndarray:
    return np.flatnonzero(body_id == names.index(body)) if body in names else np.zeros(0, np.int64)


def objective_bodies(observation: InferenceObservation, prior: ParameterPrior) -> tuple[str, ...] | None:
    """The names of the bodies whose points score `prior` (those made of its material, in body order), or
    None (:data:`ALL_PARTICLES`) for a parameter of no body (a scene-level one such as Pisa's wind)."""
    if observation.body_id is None or prior.material not in observation.material_names:
        return ALL_PARTICLES
    rows = observation.material_id == observation.material_names.index(prior.material)
    bodies = np.unique(observation.body_id[rows])
    return tuple(observation.body_names[b] for b in bodies) if len(bodies) else ALL_PARTICLES


def _subset(alive: np.ndarray | None, rows: np.ndarray) -> np.ndarray | None:
    return None if alive is None else alive[:, rows]


def objective_scores(observation: InferenceObservation, run, groups) -> dict:
    """The score of one simulation `run` under each objective in `groups` (an iterable of
    :func:`objective_bodies` results): the all-particle TD, or the equal-weight mean of the bodies' TDs."""
    scores = {}
    for bodies in groups:
        if bodies is ALL_PARTICLES:
            td = _td(run.positions_m, run.alive, observation.positions_m, observation.alive)
            if td is None:
                raise ValueError(f"no observed frame of {observation.scene} holds particles in both the observation and the simulation")
            scores[bodies] = td
            continue
        per_body = []
        for body in bodies:
            obs_rows = _rows(observation.body_names, observation.body_id, body)
            sim_rows = _rows(run.body_names, run.body_id, body)
            if len(sim_rows) == 0:
                raise ValueError(f"the {observation.scene} simulation holds no point of body {body!r}, which the "
                                 f"observation has: simulate the observed scene (bodies {list(observation.body_names)})")
            td = _td(run.positions_m[:, sim_rows], _subset(run.alive, sim_rows),
                     observation.positions_m[:, obs_rows], _subset(observation.alive, obs_rows))
            if td is not None:
                per_body.append(td)
        if not per_body:
            raise ValueError(f"no observed frame of {observation.scene} holds particles of {', '.join(bodies)} in both "
                             "the observation and the simulation")
        scores[bodies] = float(np.mean(per_body))
    return scores


class PriorCentre:
    """Predicts the centre of each prior range, whatever it observes."""

    name = "prior-centre"

    def predict(self, observation: InferenceObservation) -> dict[str, dict[str, float]]:
        out: dict[str, dict[str, float]] = {}
        for prior in observation.priors:
            out.setdefault(prior.material, {})[prior.parameter] = prior.centre
        return out


class SimulationSearch:
    """Coordinate search over the declared parameters, each scored by the TD of its material's bodies
    against the observation (module docstring)."""

    name = "simulation-search"
    objective = OBJECTIVE

    def __init__(self, *, points: int = 7, sweeps: int = 3, schedule: str = SCHEDULE, sampling_seed: int = 987_654,
                 simulator: Simulator | None = None):
        if points < 2 or sweeps < 1:
            raise ValueError(f"points must be >= 2 and sweeps >= 1, got points={points}, sweeps={sweeps}")
        self.points, self.sweeps, self.sampling_seed = int(points), int(sweeps), int(sampling_seed)
        self.schedule = check_schedule(schedule)  # refused here, not at the first predict
        self._simulator = simulator
        # (candidate, score under the objective of the parameter being swept) of each simulation of the
        # last predict, in order (a candidate met again is not simulated again and not repeated here)
        self.history: list[tuple[dict, float]] = []

    def _simulator_for(self, observation: InferenceObservation) -> Simulator:
        sim = self._simulator
        if sim is None or sim.scene_name != observation.scene or sim.preset.name != observation.quality:
            sim = self._simulator = Simulator(observation.scene, observation.quality)
        return sim

    def _scores(self, observation, simulator, params, groups) -> dict:
        from physgaia_env.world import SimulationError

        merged = {m: {**observation.fixed_parameters.get(m, {}), **values} for m, values in params.items()}
        try:
            run = simulator.run(len(observation.observed_frames), seed=self.sampling_seed, params=merged)
        except SimulationError:
            return {g: float("inf") for g in groups}
        return objective_scores(observation, run, groups)

    def predict(self, observation: InferenceObservation) -> dict[str, dict[str, float]]:
        if observation.positions_m is None:
            raise ValueError("simulation search compares particle trajectories: use a state protocol (state-observed)")
        simulator = self._simulator_for(observation)
        priors = observation.priors
        groups = [objective_bodies(observation, p) for p in priors]
        coords = np.array([p.search_coordinate(p.centre) for p in priors])
        self.history = []

        def params_at(c: np.ndarray) -> dict:
            out: dict[str, dict[str, float]] = {}
            for prior, s in zip(priors, c):
                out.setdefault(prior.material, {})[prior.parameter] = prior.from_search_coordinate(s)
            return out

        best: dict | None = None  # the incumbent's score under every objective (None: not simulated yet)
        done: dict[tuple, dict] = {}  # scores of every candidate simulated, by its search coordinates
        spacing = 1.0 / (self.points - 1)
        full_band = np.linspace(0.0, 1.0, self.points)
        for level, whole_band in sweep_stages(self.schedule, len(priors), self.sweeps):
            for i in range(len(priors)):
                # a full band, or a refinement: the two neighbours of the best value at spacing / 2**level
                grid = full_band if whole_band else coords[i] + np.array([-1.0, 1.0]) * spacing / 2**level
                for value in np.clip(grid, 0.0, 1.0):
                    trial = coords.copy()
                    trial[i] = value
                    key = tuple(trial.tolist())
                    if key not in done:
                        candidate = params_at(trial)
                        done[key] = self._scores(observation, simulator, candidate, set(groups))
                        self.history.append((candidate, done[key][groups[i]]))
                    scores = done[key]
                    if best is None or scores[groups[i]] < best[groups[i]]:
                        best, coords = scores, trial
        if not np.isfinite(best[groups[0]]):  # the incumbent diverged only if every candidate did
            raise RuntimeError(f"every candidate simulation of {observation.scene} diverged; the observation cannot be matched")
        return params_at(coords)
