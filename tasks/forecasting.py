"""Trajectory forecasting: from k context frames, predict where the scene's points go next.

A :class:`ForecastTask` pairs one ground-truth episode with a protocol
(:mod:`physgaia_env.tasks.protocols`). :meth:`ForecastTask.context` is everything the model may
use (:class:`ForecastContext`); the model returns positions ``(H, M, 3)`` in metres for the
protocol's ``H`` scored frames, for any ``M`` points of its choosing (under ``state-context`` the
natural choice is the given particles, in their order). :meth:`ForecastTask.score` scores them
with :func:`physgaia_env.tasks.metrics.score_trajectories` against the ground truth of the scored
frames only: the match of each point to a ground-truth trajectory is made at the first scored
frame, and context frames are never scored. In a growing point set (an ``alive`` mask) only the
ground-truth points alive at the first scored frame are scored, each on the frames where it is
alive (`ForecastProtocol.scored_points`); the context says which rows exist (``alive``).

The oracle (:func:`forecast_oracle`) is the same scene simulated with another particle sampling
(another seed, same parameters and preset), scored like a model: the paper's GT-vs-GT bound.

Example::

    task = ForecastTask.simulate("JellyParty", seed=0, protocol="state-context/1")
    context = task.context()
    pred = np.repeat(context.positions_m[-1:], task.protocol.horizon_frames, axis=0)  # static
    result = task.score(pred, model="static")
    result.to_dict()        # JSON-ready, with protocol id and metric version
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from .metrics import DEFAULT_THRESHOLDS, TrajectoryScore, oracle_score, score_trajectories
from .protocols import ForecastProtocol, forecast_protocol
from .results import result_record
from .rollout import Simulator, Trajectory, episode_cameras, episode_images, open_episode

TASK_NAME = "forecasting"


@dataclass(frozen=True)
class ForecastContext:
    """What a forecaster is given. Arrays cover the protocol's context frames, in order.

    ``positions_m`` / ``velocities_m_s`` (k, N, 3) are ``None`` under a protocol without
    particles. ``images`` maps each training camera to its RGB frames (k, H, W, 3) uint8 and
    ``cameras`` every camera to its per-frame `physgaia_env.render.camera.Camera` list; both are
    empty when the ground truth has no recorded images. ``scored_cameras`` holds the cameras of
    the scored frames, so an image model can render the test views it is scored on. ``alive``
    (k, N) bool says which rows exist at each context frame in a growing point set (a row that
    does not holds its birth position); None when every row exists (and under image protocols).
    """

    scene: str
    protocol: str
    fps_hz: float
    context_frames: np.ndarray
    scored_frames: np.ndarray
    positions_m: np.ndarray | None
    velocities_m_s: np.ndarray | None
    body_id: np.ndarray | None
    material_id: np.ndarray | None
    body_names: tuple[str, ...]
    material_names: tuple[str, ...]
    images: dict[str, np.ndarray] = field(default_factory=dict)
    cameras: dict[str, list] = field(default_factory=dict)
    scored_cameras: dict[str, list] = field(default_factory=dict)
    alive: np.ndarray | None = None

    @property
    def dt_s(self) -> float:
        return 1.0 / self.fps_hz

    @property
    def horizon_frames(self) -> int:
        return len(self.scored_frames)


class Forecaster(Protocol):
    """Anything with a name that maps a context to predicted positions (H, M, 3)."""

    name: str

    def predict(self, context: ForecastContext) -> np.ndarray: ...


@dataclass(frozen=True)
class ForecastResult:
    """A scored forecast: the metrics plus everything needed to compare it with other results."""

    scene: str
    protocol: ForecastProtocol
    model: str
    episode: dict
    score: TrajectoryScore

    def to_dict(self) -> dict:
        return result_record(TASK_NAME, self.protocol, self.scene, self.model, self.episode, self.score.to_dict())


class ForecastTask:
    """One forecasting instance: a ground-truth trajectory under a protocol (see module docstring)."""

    def __init__(self, ground_truth: Trajectory, protocol: str | ForecastProtocol = "state-context", *, episode=None):
        self.protocol = forecast_protocol(protocol)
        self.truth = ground_truth
        if len(ground_truth) < self.protocol.frames_needed or ground_truth.first_frame != 0:
            raise ValueError(
                f"protocol {self.protocol.id} needs episode frames 0..{self.protocol.frames_needed - 1}; "
                f"the {ground_truth.scene} ground truth holds frames {ground_truth.first_frame}.."
                f"{ground_truth.first_frame + len(ground_truth) - 1}: record at least {self.protocol.frames_needed} frames"
            )
        if not self.protocol.gives_particles and episode is None:
            raise ValueError(
                f"protocol {self.protocol.id} gives images only: build the task from an episode file with RGB "
                "(ForecastTask.from_episode; record one with `physgaia generate`)"
            )
        self._episode = episode

    @classmethod
    def from_episode(cls, episode, protocol: str | ForecastProtocol = "state-context") -> "ForecastTask":
        """A task on a recorded episode (path or `physgaia_env.data.Episode`)."""
        protocol = forecast_protocol(protocol)
        episode = open_episode(episode, protocol)
        return cls(Trajectory.from_episode(episode), protocol, episode=episode)

    @classmethod
    def simulate(cls, scene: str, *, seed: int, quality: str | Mapping = "draft", protocol: str | ForecastProtocol = "state-context",
                 params=None, simulator: Simulator | None = None) -> "ForecastTask":
        """A task on a fresh simulation (no rendering): particle protocols only."""
        protocol = forecast_protocol(protocol)
        simulator = simulator or Simulator(scene, quality)
        return cls(simulator.run(protocol.frames_needed, seed=seed, params=params), protocol)

    @property
    def scene(self) -> str:
        return self.truth.scene

    def context(self) -> ForecastContext:
        """Everything the protocol gives the model (a fresh copy: models may modify it)."""
        p = self.protocol
        given = self.truth.frames(p.context)
        images, cameras, scored_cameras = {}, {}, {}
        if self._episode is not None:
            images = episode_images(self._episode, p.context)
            cameras = episode_cameras(self._episode, p.context)
            scored_cameras = episode_cameras(self._episode, p.scored)
        particles = p.gives_particles
        velocities = given.velocities_m_s if particles and given.velocities_m_s is not None else None
        return ForecastContext(
            scene=self.scene,
            protocol=p.id,
            fps_hz=self.truth.fps_hz,
            context_frames=np.asarray(p.context),
            scored_frames=np.asarray(p.scored),
            positions_m=given.positions_m.copy() if particles else None,
            velocities_m_s=None if velocities is None else velocities.copy(),
            body_id=self.truth.body_id.copy() if particles else None,
            material_id=self.truth.material_id.copy() if particles else None,
            body_names=self.truth.body_names,
            material_names=self.truth.material_names,
            images=images,
            cameras=cameras,
            scored_cameras=scored_cameras,
            alive=given.alive.copy() if particles and given.alive is not None else None,
        )

    def ground_truth(self) -> np.ndarray:
        """Ground-truth positions of the scored frames, (H, N, 3) float32 m (see `ground_truth_alive`)."""
        return self.truth.frames(self.protocol.scored).positions_m

    def ground_truth_alive(self) -> np.ndarray | None:
        """(H, N) bool: which ground-truth rows exist at the scored frames (None: all of them)."""
        return self.truth.frames(self.protocol.scored).alive

    def episode_record(self) -> dict:
        """Identifies the ground truth in a result."""
        return {"seed": self.truth.seed, "quality": self.truth.quality, "source": self.truth.source,
                "parameters": self.truth.parameters, **self.truth.metadata}

    def _check_prediction(self, prediction) -> np.ndarray:
        pred = np.asarray(prediction)
        h = self.protocol.horizon_frames
        if pred.ndim != 3 or pred.shape[-1] != 3:
            raise ValueError(f"a forecast must have shape (H={h}, M, 3) in metres, got {pred.shape}")
        if len(pred) != h:
            p = self.protocol
            raise ValueError(
                f"the forecast has {len(pred)} frames; protocol {p.id} scores {h} frames (episode frames "
                f"{p.scored.start}..{p.scored.stop - 1}). Context frames {p.context.start}..{p.context.stop - 1} "
                "are never scored: leave them out"
            )
        return pred

    def score(self, prediction, *, model: str = "unnamed", relative_thresholds=DEFAULT_THRESHOLDS) -> ForecastResult:
        """Score predicted positions (H, M, 3) of the scored frames; raises ValueError if malformed."""
        pred = self._check_prediction(prediction)
        score = score_trajectories(pred, self.ground_truth(), relative_thresholds=relative_thresholds, gt_alive=self.ground_truth_alive())
        return ForecastResult(self.scene, self.protocol, model, self.episode_record(), score)

    def evaluate(self, forecaster: Forecaster) -> ForecastResult:
        """Run `forecaster` on this task's context and score it."""
        return self.score(forecaster.predict(self.context()), model=forecaster.name)


def forecast_oracle(task: ForecastTask, *, seed: int | None = None, simulator: Simulator | None = None) -> ForecastResult:
    """The GT-vs-GT bound: the scene re-simulated with another particle sampling, scored as a model.

    Same scene, parameters and quality preset as the ground truth; ``seed`` (default: the ground
    truth's seed + 1) picks the other sampling. The ground truth must come from this package's
    simulator (a simulated task or a recorded episode, not a release import).
    """
    truth = task.truth
    if not truth.source.endswith("simulation"):
        raise ValueError(f"the oracle re-simulates the ground truth; this one comes from {truth.source!r}")
    other = (0 if truth.seed is None else truth.seed) + 1 if seed is None else seed
    if other == truth.seed:
        raise ValueError(f"the oracle needs another particle sampling than the ground truth's seed {truth.seed}")
    simulator = simulator or Simulator(truth.scene, truth.quality)
    rerun = simulator.run(task.protocol.frames_needed, seed=other, params=truth.parameters).frames(task.protocol.scored)
    if rerun.alive is None:
        return task.score(rerun.positions_m, model="oracle")
    # a growing point set: the rerun's points alive at the first scored frame, scored where they and their match exist
    score = oracle_score(rerun.positions_m, task.ground_truth(), alive_a=rerun.alive, alive_b=task.ground_truth_alive())
    return ForecastResult(task.scene, task.protocol, "oracle", task.episode_record(), score)
