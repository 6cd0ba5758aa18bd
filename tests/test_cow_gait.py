"""The Cow's gait is decided by the physics, not by the particle sampling (issue: oracle against static).

Two samplings of the cow (seeds 0 and 1, draft) must move alike: the forecasting oracle scores a
forecast against the other sampling, so a cow whose motion depends on its sampling makes the
benchmark score sampling noise. The former diagonal trot rolled the narrow-legged cow over onto its
side (roll 16 degrees after one second, 38 after 1.25 s, a different moment in each sampling) and
its two samplings' body centres were 5.0 cm apart within the first second (11.4 cm at 1.25 s);
the bounding, pull-only stride on gripping hooves keeps both upright (2 degrees) and within 2.6 cm.
"""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from physgaia_env.tasks import Simulator

FRAMES = 24  # one second at 24 fps
MAX_CENTRE_SPREAD_M = 0.04
MAX_ROLL_DEG = 5.0


def body_roll_deg(positions: np.ndarray) -> np.ndarray:
    """Roll (about the cow's long x axis) of the best-fit rotation of each frame onto frame 0, (T,) degrees."""
    centred = positions - positions.mean(axis=1, keepdims=True)
    rotations = [Rotation.align_vectors(frame, centred[0])[0] for frame in centred]
    return np.array([r.as_euler("yzx", degrees=True)[2] for r in rotations])


@pytest.fixture(scope="module")
def two_samplings():
    simulator = Simulator("Cow", "draft")
    return [simulator.run(FRAMES, seed=seed).positions_m.astype(np.float64) for seed in (0, 1)]


def test_the_cow_stays_upright_in_every_sampling(two_samplings):
    for positions in two_samplings:
        roll = np.abs(body_roll_deg(positions))
        assert roll.max() < MAX_ROLL_DEG, f"the cow rolls {roll.max():.1f} degrees (toppling)"
        assert positions[:, :, 1].mean(axis=1).min() > 0.3, "the cow's centre sinks: its legs buckle"


def test_two_samplings_of_the_cow_move_alike(two_samplings):
    a, b = (positions.mean(axis=1) for positions in two_samplings)
    spread = np.linalg.norm(a - b, axis=1)
    assert spread.max() < MAX_CENTRE_SPREAD_M, f"body centres of seeds 0 and 1 are {100 * spread.max():.1f} cm apart"
    assert np.ptp(a[:, 0]) > 0.05, "the cow must move (rock by several cm), or the bound above says nothing"
