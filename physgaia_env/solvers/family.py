"""The one interface `World` drives every solver family through.

A *family* simulates the bodies of one kind (``"mpm"``: `Body` particles; ``"xpbd"``: `Cloth`
meshes together with the MuJoCo `RigidBody`s they touch, coupled every substep; ``"flip"``: the
`Liquid` with the MuJoCo bodies inside its pressure solve; ``"smoke"``: the `Smoke` with the
MuJoCo bodies that carry its sources). `World` builds
only the families a scene's materials name, splits the action into a `Forcing`, asks each family
for its substeps, advances each, and reads one `Snapshot` part from each (concatenated in family
order). A family:

- is built from ``(scene, preset)`` and reset with ``reset(scene, seed)`` (same geometry, new
  parameters and seed; nothing recompiles);
- ``set_forcing(forcing)`` before each frame, then ``substeps_for_frame(frame_dt)`` (its stable
  time-step rule; raises `SubstepLimitError` with a `cause` past the preset's cap) and
  ``advance(frame_dt, substeps)`` returning its frame statistics, raising `DivergenceError` with
  the cause when its own checks fail (MPM: realised CFL and det F; cloth: finite, speed), or its
  subclass `TimeStepError` when a substep moved particles too far; where ``retries_time_step`` is
  true, `World` then restores the frame's start (``get_state`` taken before it) and reruns it with
  more substeps, calling ``advance(frame_dt, substeps, time_step_factor=k)`` (k: 1 on the first
  try, then the rerun's factor on the substeps the rule asked for);
- ``snapshot()``: its rows of the ground truth; ``get_state()`` / ``set_state()`` with
  ``state_shapes()`` (keys disjoint between families, arrays' shapes for validation);
  ``telemetry(stats)``: plain numbers for ``info["telemetry"]``;
- ``work_per_substep``: points a substep touches, for the cost estimate (``points_name`` says what
  they are);
  ``advice(cause)``: what to change when `cause` limits the step; ``describe_parameters()`` for
  divergence messages.

Families that exchange forces every substep (cloth and rigid bodies) live in one family, whose
substep loop runs the exchange; families with no coupling between them (none exists yet between
MPM and cloth) each sub-cycle at their own stable step inside the frame (``docs/architecture.md``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Forcing:
    """What this frame's action asks of the solvers (built by `World` from the actuators)."""

    muscle_levels: np.ndarray  # (max(muscles, 1),) activation per Muscle actuator, in scene order
    body_accel_m_s2: np.ndarray  # (n_bodies, 3) extra acceleration per scene body
    wind_velocity_m_s: np.ndarray  # (3,) this frame's mean wind (the scene's plus WindControl), zeros if none
    extra_speed_m_s: float  # speed the forcing can add within a frame (for the time-step rules)
    jet_scale: float = 1.0  # this frame's factor on the liquid's jet speeds (JetControl)
    source_scale: float = 1.0  # this frame's factor on the smoke sources' density rate (SourceControl)
