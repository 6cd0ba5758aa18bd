"""Two-way coupling of XPBD cloth and MuJoCo rigid bodies, exchanged every substep.

Scheme
------
A frame of `frame_dt` is split into n equal substeps of dt (n the larger of the two solvers'
time-step rules, `substeps_for_frame`). Substep k:

1. MuJoCo steps the bodies by dt under gravity, the scene's applied wrench (`set_applied_wrench`)
   and W_{k-1}, the wrench the cloth exerted on them during substep k - 1 (zero at the start);
2. the cloth receives the bodies' new poses and velocities (`set_rigid_state`) and takes its
   substep against them: a vertex within thickness of a body is pushed out along the body's
   normal, with Coulomb friction on its motion relative to the body's surface velocity v + w x r;
3. W_k = -sum_i m_i dx_i / dt^2 (force) and sum_i (x_i - p) x F_i (torque about the COM), dx_i
   the displacement the contact gave vertex i, i.e. minus the momentum the contact gave the
   cloth over dt (`XPBDClothSolver.rigid_contact_wrench`). It acts on the bodies in substep k + 1.

The impulse is equal and opposite: what the cloth gains in substep k the bodies receive in
substep k + 1, so the pair's momentum changes only by gravity, the applied wrench and the pins'
reaction, up to the one substep's impulse in flight (tested).

Why this order
--------------
The body is the heavy partner and takes the force (a Neumann condition, explicit and lagged by one
substep); the light cloth takes the body as a moving boundary (a Dirichlet condition, enforced
at once by the position projection). The lag is an explicit step of the contact's stiffness k_c
acting on the body's mass M, stable while dt sqrt(k_c / M) stays below about 2: a heavy body
resting on a light cloth (k_c bounded by the cloth's tension over the small sag, M large) is far
inside it. It fails the other way round, when a body is much lighter than the cloth it touches
(a ping-pong ball on a heavy tarpaulin): the light body then receives, one substep late, the
large push that a heavy cloth's inertia produces, overshoots, and the exchange oscillates or
grows; that case wants the roles swapped (the light body as the cloth's moving boundary
replaced by the cloth as the body's) or an implicit, iterated exchange; neither is written.

Substeps never fall during an episode (`reset` clears the count): XPBD's stiff cloth stretches
by its Gauss-Seidel residual, which shrinks as dt^2, so its effective stiffness grows with the
substep count. A count that rose while a body bounced and fell again while it rested would let
the resting sag spring back each time it rose, pumping energy into the body (a 1.6 kg box on a
16 x 16 cloth was thrown 1.2 m up within two seconds that way); a count that only rises releases
that energy at most once per rise. A rise goes to the next power of two, so an episode has only
a few (16, 32, 64, ...).

Limits
------
Contact is inelastic at the vertex (a pushed vertex takes the body's normal velocity), but the
cloth gives back what it stored: a hard cloth (1e10 N) held taut at its edges stretches by its
residual (see `xpbd`), elastically, and the damping ratios do not act on hard constraints. With
the paper's damping a 0.16 m box dropped 1 m onto a taut 24 x 24 cloth rebounded to 60 % of its
drop (256 substeps per frame; stretch damping ratio 1 and 4 iterations changed little): a
scene wanting boxes to stay in the cloth needs the dissipation from elsewhere (a slack cloth,
air drag, a lower-restitution contact).

Determinism: both solvers are bitwise reproducible and the exchange is a fixed sequence, so a
run, and a run continued from `get_state`, is bitwise identical.
"""

from __future__ import annotations

import math

import numpy as np

from .rigid import RigidFrameStats, RigidSolver
from .xpbd import ClothFrameStats, XPBDClothSolver

__all__ = ["ClothRigidCoupling"]


class ClothRigidCoupling:
    """Advances an `XPBDClothSolver` whose model was built with `rigid_colliders=` the
    `RigidSolver`'s model, and that `RigidSolver`, in lockstep (see the module docstring)."""

    def __init__(self, cloth: XPBDClothSolver, rigid: RigidSolver):
        if tuple(cloth.model.rigid_names) != tuple(rigid.model.names):
            raise ValueError(f"the cloth model collides with rigid bodies {list(cloth.model.rigid_names)}, the rigid "
                             f"solver has {list(rigid.model.names)}: build the cloth model with "
                             "make_cloth_model(..., rigid_colliders=<the rigid solver's model>)")
        self.cloth = cloth
        self.rigid = rigid
        r = rigid.n_bodies
        self._applied = np.zeros((r, 6))
        self._contact = np.zeros((r, 6))
        self.frame_mean_contact_wrench = np.zeros((r, 6))  # mean over the last frame's substeps
        self._min_substeps = 1  # the most substeps a frame of this episode took (they never fall)
        self._sync()

    def _sync(self) -> None:
        self.cloth.set_rigid_state(self.rigid.poses(), self.rigid.velocities())

    def reset(self, cloth_positions=None, cloth_velocities=None, rigid_velocities=None) -> None:
        """Both solvers back to rest (or the given states), no contact wrench in flight."""
        self.rigid.reset(rigid_velocities)
        self.cloth.reset(cloth_positions, cloth_velocities)
        self._contact[:] = 0.0
        self.frame_mean_contact_wrench[:] = 0.0
        self._min_substeps = 1
        self._sync()

    def set_applied_wrench(self, wrench_world) -> None:
        """(R, 6) force (N) + torque (N m, about the COM), world frame, on each body from now on
        (the scene's pushes; gravity is the model's), held until set again."""
        wrench = np.asarray(wrench_world, np.float64)
        if wrench.shape != self._applied.shape or not np.isfinite(wrench).all():
            raise ValueError(f"set_applied_wrench: the wrench must be finite with shape {self._applied.shape} "
                             f"(force N, torque N m per body), got {wrench.shape}")
        self._applied = wrench.copy()

    def contact_wrench(self) -> np.ndarray:
        """(R, 6) the wrench the cloth exerted on each body in the last substep (in flight)."""
        return self._contact.copy()

    def substeps_for_frame(self, frame_dt: float) -> tuple[int, str]:
        """(substeps, limiting term): the largest of the cloth's and the rigid bodies' rules and the
        episode's previous frames ("episode_max": substeps never fall, see the module docstring);
        the cloth's motion term includes the bodies' fastest surface point (no tunnelling)."""
        self._sync()
        candidates = [self.cloth.substeps_for_frame(frame_dt)]
        n_rigid, term_rigid = self.rigid.substeps_for_frame(frame_dt)
        candidates.append((n_rigid, f"rigid_{term_rigid}"))
        n, term = max(candidates, key=lambda c: c[0])
        if n <= self._min_substeps:
            return self._min_substeps, "episode_max"
        limit = min(self.cloth.max_substeps_per_frame, self.rigid.max_substeps_per_frame)
        return max(n, min(1 << (n - 1).bit_length(), limit)), term

    def advance(self, frame_dt: float, n_substeps: int | None = None) -> tuple[ClothFrameStats, RigidFrameStats]:
        """One frame in `n_substeps` (default: `substeps_for_frame`) coupled substeps."""
        if not (math.isfinite(frame_dt) and frame_dt > 0):
            raise ValueError(f"frame_dt must be a finite number > 0 seconds, got {frame_dt!r}")
        n, term = self.substeps_for_frame(frame_dt) if n_substeps is None else (int(n_substeps), "given")
        self.cloth.begin_frame(frame_dt, n, term)
        self._min_substeps = max(self._min_substeps, n)
        dt = frame_dt / n
        total = np.zeros_like(self._contact)
        for s in range(n):
            self.rigid.step(dt, self._applied + self._contact)
            self._sync()
            self.cloth.substep(s)
            self._contact = self.cloth.rigid_contact_wrench()
            total += self._contact
        self.frame_mean_contact_wrench = total / n
        return self.cloth.end_frame(), self.rigid.stats()

    def get_state(self) -> dict[str, np.ndarray]:
        """Both solvers' states and the wrenches (in flight, applied): continuing is bitwise identical."""
        state = {f"cloth/{k}": v for k, v in self.cloth.get_state().items()}
        state.update({f"rigid/{k}": v for k, v in self.rigid.get_state().items()})
        state["contact_wrench"] = self._contact.copy()
        state["applied_wrench"] = self._applied.copy()
        state["min_substeps"] = np.array(self._min_substeps)
        return state

    def set_state(self, state: dict[str, np.ndarray]) -> None:
        """Restore a `get_state` copy."""
        self.rigid.set_state({k[len("rigid/"):]: v for k, v in state.items() if k.startswith("rigid/")})
        self.cloth.set_state({k[len("cloth/"):]: v for k, v in state.items() if k.startswith("cloth/")})
        self._contact = np.asarray(state["contact_wrench"], np.float64).copy()
        self.set_applied_wrench(state["applied_wrench"])
        self._min_substeps = int(state["min_substeps"])
        self._sync()
