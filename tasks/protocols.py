"""Named, versioned task protocols: which frames a model sees, which are scored, and what it gets.

A protocol is fixed once published: changing what it gives a model or which frames it scores
makes a new version (``state-context/2``), so a stored result (which records its protocol id) can
always be compared with results of the same id. Frame indices count episode frames, frame 0
being the state after ``reset``; an episode must hold at least ``protocol.frames_needed`` frames.

Forecasting protocols (:class:`ForecastProtocol`)
    ``context_frames`` frames starting at ``start_frame`` are given; the model predicts the
    ``horizon_frames`` frames right after them. Only those are scored: context frames never are.

    * ``state-context/1``: ground-truth particle positions and velocities of the context frames
      (with body and material ids), and the context frames' RGB images and cameras when the
      episode has them. 12 context frames (0.5 s at 24 fps), 48 scored frames (2 s).
    * ``image-context/1``: RGB images of the training cameras and every camera's intrinsics and
      extrinsics for the context frames; no particles. The model predicts its own point set
      (Gaussian centres, a reconstruction) for the scored frames. Same frames as state-context/1.

    Which points are scored (`ForecastProtocol.scored_points`): every ground-truth point, where
    the point set is fixed. Where it grows (a liquid emitter, smoke tracers: an ``alive`` mask),
    only the ground-truth points alive at the first scored frame are scored, and each only on
    the scored frames where it is alive (`physgaia_env.tasks.metrics`, "Growing point sets");
    points born later are not scored. ``state-context`` also gives the context frames' mask. Both
    versions 1 are defined so: with every point alive the scores are those of a fixed set.

Parameter-inference protocols (:class:`InferenceProtocol`)
    The first ``observed_frames`` frames of an episode whose parameters were drawn from the
    scene's declared prior (:mod:`physgaia_env.tasks.inference`) are given; the model predicts
    the prior's parameters.

    * ``state-observed/1``: particle positions and velocities (with ids) of 48 frames (2 s).
    * ``image-observed/1``: RGB images and cameras of the training cameras, 48 frames.
"""

from __future__ import annotations

from dataclasses import dataclass


#: Which ground-truth points a forecast is scored on (every forecasting protocol).
SCORED_POINTS = (
    "every ground-truth point; in a growing point set (alive mask) those alive at the first scored frame, "
    "each on the scored frames where it is alive"
)


@dataclass(frozen=True)
class _Protocol:
    name: str
    version: int

    @property
    def id(self) -> str:
        return f"{self.name}/{self.version}"


@dataclass(frozen=True)
class ForecastProtocol(_Protocol):
    """What a forecaster is given and which frames are scored (see the module docstring)."""

    start_frame: int
    context_frames: int
    horizon_frames: int
    gives_particles: bool
    description: str

    @property
    def context(self) -> range:
        """Episode frames given to the model."""
        return range(self.start_frame, self.start_frame + self.context_frames)

    @property
    def scored(self) -> range:
        """Episode frames the model predicts and is scored on (right after the context)."""
        return range(self.context.stop, self.context.stop + self.horizon_frames)

    @property
    def frames_needed(self) -> int:
        return self.scored.stop

    @property
    def scored_points(self) -> str:
        """Which ground-truth points are scored (see the module docstring)."""
        return SCORED_POINTS

    def as_dict(self) -> dict:
        return {
            "id": self.id,
            "context_frames": [self.context.start, self.context.stop],
            "scored_frames": [self.scored.start, self.scored.stop],
            "gives_particles": self.gives_particles,
        }


@dataclass(frozen=True)
class InferenceProtocol(_Protocol):
    """What a parameter-inference model observes (see the module docstring)."""

    observed_frames: int
    gives_particles: bool
    description: str

    @property
    def observed(self) -> range:
        return range(0, self.observed_frames)

    @property
    def frames_needed(self) -> int:
        return self.observed_frames

    def as_dict(self) -> dict:
        return {"id": self.id, "observed_frames": [0, self.observed_frames], "gives_particles": self.gives_particles}


FORECAST_PROTOCOLS: dict[str, ForecastProtocol] = {
    p.id: p
    for p in (
        ForecastProtocol(
            "state-context", 1, start_frame=0, context_frames=12, horizon_frames=48, gives_particles=True,
            description="ground-truth particles (and RGB when recorded) of 12 context frames; 48 frames scored",
        ),
        ForecastProtocol(
            "image-context", 1, start_frame=0, context_frames=12, horizon_frames=48, gives_particles=False,
            description="RGB of the training cameras and all cameras of 12 context frames; 48 frames scored",
        ),
    )
}

INFERENCE_PROTOCOLS: dict[str, InferenceProtocol] = {
    p.id: p
    for p in (
        InferenceProtocol(
            "state-observed", 1, observed_frames=48, gives_particles=True,
            description="particle positions and velocities of the first 48 frames",
        ),
        InferenceProtocol(
            "image-observed", 1, observed_frames=48, gives_particles=False,
            description="RGB of the training cameras and all cameras of the first 48 frames",
        ),
    )
}


def _lookup(registry: dict, name: str, what: str):
    if not isinstance(name, str):
        raise ValueError(f"{what} protocol must be a string id such as {next(iter(registry))!r}, got {name!r}")
    if name in registry:
        return registry[name]
    versions = sorted((p for p in registry.values() if p.name == name), key=lambda p: p.version)
    if versions:
        return versions[-1]  # a bare name means its newest version
    raise ValueError(f"unknown {what} protocol {name!r}; known: {sorted(registry)}")


def forecast_protocol(name: str | ForecastProtocol) -> ForecastProtocol:
    """The protocol with id ``name`` (``"state-context/1"``); a bare name gives its newest version."""
    return name if isinstance(name, ForecastProtocol) else _lookup(FORECAST_PROTOCOLS, name, "forecasting")


def inference_protocol(name: str | InferenceProtocol) -> InferenceProtocol:
    """The protocol with id ``name`` (``"state-observed/1"``); a bare name gives its newest version."""
    return name if isinstance(name, InferenceProtocol) else _lookup(INFERENCE_PROTOCOLS, name, "inference")
