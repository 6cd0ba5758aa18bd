"""What every solver family shares: the errors the world reports, and the CPU chunk-loop stride.

Kept apart from the solvers so that a family's import closure, which versions the stored
speed-accuracy study (`physgaia_env.tradeoff.solver_source_files`), holds only the solvers it runs:
an edit of the MPM no longer makes the cloth's, liquids' and smoke's stored rows stale.
"""

#: Taichi's CPU backend gives each thread-pool task at least 512 loop iterations, so a loop over
#: a handful of chunks would run on one thread. Chunk loops therefore iterate over
#: CHUNK_STRIDE * n_chunks lanes and let only every CHUNK_STRIDE-th lane work: one chunk a task.
CHUNK_STRIDE = 512


class SolverError(RuntimeError):
    """Base class of solver failures that the world reports with scene and frame context."""


class DivergenceError(SolverError):
    """The state became non-finite or physically implausible."""


class TimeStepError(DivergenceError):
    """A substep moved particles farther than the step's stability allows (a realised CFL past its
    limit) while the state stayed finite: the same frame with shorter substeps may succeed, so a
    family that checkpoints (``retries_time_step``) has it rerun by `World`."""


class SubstepLimitError(SolverError):
    """The CFL rule asks for more substeps per frame than allowed.

    `cause` names the term that set the step: "stiffness" (elastic wave speed), "viscosity"
    (explicit viscous limit), "motion" (particles' current speed) or "forcing" (the speed gravity
    and the frame's actuation can add), so that callers can advise the right fix.
    """

    def __init__(self, message: str, cause: str):
        super().__init__(message)
        self.cause = cause
