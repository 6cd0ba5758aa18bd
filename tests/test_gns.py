"""Checks of the GNS forecasting baseline (physgaia_env.tasks.baselines.gns) on tiny inputs."""

import dataclasses

import numpy as np
import pytest
import torch

from physgaia_env.tasks.baselines.gns import GNSConfig, GNSForecaster, radius_graph, train_gns
from physgaia_env.tasks.forecasting import ForecastTask
from physgaia_env.tasks.protocols import ForecastProtocol
from physgaia_env.tasks.rollout import Simulator, Trajectory

FPS = 24.0
GRAVITY_M_PER_FRAME2 = -9.81 / FPS**2
DRAG = 0.8
TINY = GNSConfig(history_velocities=2, latent_size=16, message_passing_steps=2, max_particles=48,
                 train_steps=120, learning_rate=3e-3, final_learning_rate=3e-4, noise_std_m=1e-4, log_every=40)
SHORT = ForecastProtocol("short-context", 1, start_frame=0, context_frames=4, horizon_frames=6, gives_particles=True,
                         description="4 context frames, 6 scored frames (tests only)")


def falling_block(seed: int, frames: int = 14, scene: str = "Falling", n: int = 64) -> Trajectory:
    """A jittered 4x4x4 particle block thrown with a random velocity, falling under gravity with
    linear drag (``v_{t+1} = DRAG v_t + g``, frame units): its acceleration depends on its velocity."""
    rng = np.random.default_rng(seed)
    axis = np.arange(4) * 0.02
    block = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), -1).reshape(-1, 3)[:n]
    positions = [block + rng.normal(0.0, 0.002, block.shape) + [0.0, 0.5, 0.0]]
    velocity = rng.normal(0.0, 0.02, 3)
    for _ in range(frames - 1):
        velocity = DRAG * velocity + [0.0, GRAVITY_M_PER_FRAME2, 0.0]
        positions.append(positions[-1] + velocity)
    return Trajectory(
        scene=scene, seed=seed, quality="draft", fps_hz=FPS, parameters={}, positions_m=np.stack(positions).astype(np.float32),
        velocities_m_s=None, body_id=np.zeros(len(block), np.int32), material_id=np.zeros(len(block), np.int32),
        body_names=("block",), material_names=("stuff",), frame_indices=np.arange(frames),
    )


@pytest.fixture(scope="module", autouse=True)
def one_torch_thread():
    """Tiny graphs run fastest on one thread: on a shared CPU, a second one mostly waits."""
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


@pytest.fixture(scope="module")
def training_set():
    return [falling_block(seed) for seed in range(3)]


@pytest.fixture(scope="module")
def trained(training_set):
    return train_gns(training_set, config=TINY, seed=0)


def brute_force_edges(points: np.ndarray, radius: float) -> set[tuple[int, int]]:
    d2 = ((points[:, None] - points[None]) ** 2).sum(-1)
    senders, receivers = np.nonzero((d2 < radius**2) & ~np.eye(len(points), dtype=bool))
    return set(zip(senders.tolist(), receivers.tolist()))


# --- config ---------------------------------------------------------------------------------


def test_config_rejects_unknown_keys_and_bad_values():
    with pytest.raises(ValueError, match="latnt_size"):
        GNSConfig.from_dict({"latnt_size": 32})
    assert GNSConfig.from_dict({"latent_size": 32}).latent_size == 32
    assert GNSConfig.from_dict(GNSConfig().to_dict()) == GNSConfig()
    for bad in ({"train_steps": 0}, {"latent_size": 2.5}, {"max_neighbours": True}, {"noise_std_m": -1.0},
                {"learning_rate": float("nan")}, {"radius_spacings": 0}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            GNSConfig.from_dict(bad)
    with pytest.raises(dataclasses.FrozenInstanceError):
        GNSConfig().latent_size = 8


# --- radius graph ---------------------------------------------------------------------------


def test_radius_graph_matches_brute_force():
    points = np.random.default_rng(0).uniform(-1.0, 2.0, (400, 3))
    radius = 0.4
    senders, receivers = radius_graph(torch.as_tensor(points), radius, max_neighbours=10_000)
    found = list(zip(senders.tolist(), receivers.tolist()))
    assert len(found) == len(set(found))
    assert set(found) == brute_force_edges(points, radius)


def test_radius_graph_keeps_the_nearest_neighbours():
    points = np.random.default_rng(1).uniform(0.0, 1.0, (300, 3))
    radius, cap = 0.25, 5
    senders, receivers = radius_graph(torch.as_tensor(points), radius, max_neighbours=cap)
    d = np.sqrt(((points[:, None] - points[None]) ** 2).sum(-1))
    np.fill_diagonal(d, np.inf)
    for i in range(len(points)):
        within = np.flatnonzero(d[i] < radius)
        expected = set(within[np.argsort(d[i, within])][:cap].tolist())
        assert set(senders[receivers == i].tolist()) == expected


def test_radius_graph_of_fewer_than_two_points_is_empty():
    senders, receivers = radius_graph(torch.zeros(1, 3), 0.1, 4)
    assert len(senders) == len(receivers) == 0


# --- training -------------------------------------------------------------------------------


def test_training_reduces_the_loss(trained):
    losses = np.asarray(trained.loss_history)
    assert len(losses) == TINY.train_steps and np.isfinite(losses).all()
    assert losses[-20:].mean() < 0.5 * losses[:20].mean()


def test_training_is_deterministic_for_a_seed(training_set):
    short = dataclasses.replace(TINY, train_steps=20)
    first, again = (train_gns(training_set, config=short, seed=0) for _ in range(2))
    other = train_gns(training_set, config=short, seed=1)
    for name, value in first.model.state_dict().items():
        assert torch.equal(value, again.model.state_dict()[name]), name
    assert first.loss_history == again.loss_history
    assert not torch.equal(first.model.decoder[-1].weight, other.model.decoder[-1].weight)


def test_training_logs_progress(training_set):
    lines = []
    train_gns(training_set, config=dataclasses.replace(TINY, train_steps=4, log_every=2), log=lines.append)
    assert len(lines) == 2 and "step 4/4" in lines[-1]


@pytest.mark.parametrize(
    "make, message",
    [
        (lambda s: [], "at least one"),
        (lambda s: [s[0], falling_block(5, scene="Other")], "one scene"),
        (lambda s: [falling_block(0, frames=3)], "frames"),
        (lambda s: [dataclasses.replace(s[0], positions_m=np.where(np.arange(14)[:, None, None] == 5, np.nan, s[0].positions_m))],
         "non-finite"),
    ],
)
def test_training_rejects_bad_input(training_set, make, message):
    with pytest.raises(ValueError, match=message):
        train_gns(make(training_set), config=TINY)


# --- forecasting ----------------------------------------------------------------------------


def test_predict_gives_finite_float32_positions(trained):
    task = ForecastTask(falling_block(7), SHORT)
    prediction = trained.predict(task.context())
    assert prediction.shape == (SHORT.horizon_frames, 48, 3) and prediction.dtype == np.float32
    assert np.isfinite(prediction).all()
    static_td = task.score(np.repeat(task.context().positions_m[-1:], SHORT.horizon_frames, 0)).score.td_m
    assert task.evaluate(trained).score.td_m < static_td  # it has learned to fall


def test_predict_rejects_contexts_it_cannot_forecast(trained):
    context = ForecastTask(falling_block(7), SHORT).context()
    with pytest.raises(ValueError, match="state-context"):
        trained.predict(dataclasses.replace(context, positions_m=None, protocol="image-context/1"))
    with pytest.raises(ValueError, match="trained on Falling"):
        trained.predict(dataclasses.replace(context, scene="Cow"))
    with pytest.raises(ValueError, match="context frames"):
        trained.predict(dataclasses.replace(context, positions_m=context.positions_m[-2:]))


def test_predict_raises_instead_of_returning_nan(training_set):
    model = train_gns(training_set, config=dataclasses.replace(TINY, train_steps=2))
    with torch.no_grad():
        model.model.decoder[-1].bias.fill_(float("inf"))
    with pytest.raises(RuntimeError, match="non-finite"):
        model.predict(ForecastTask(falling_block(7), SHORT).context())


# --- checkpoints ----------------------------------------------------------------------------


def test_save_load_round_trip_predicts_identically(trained, tmp_path):
    path = tmp_path / "gns.pt"
    trained.save(path)
    loaded = GNSForecaster.load(path)
    assert [p.name for p in tmp_path.iterdir()] == ["gns.pt"]  # no temporary file left behind
    assert loaded.config == trained.config and loaded.stats == trained.stats
    context = ForecastTask(falling_block(7), SHORT).context()
    np.testing.assert_array_equal(loaded.predict(context), trained.predict(context))


def test_load_rejects_corrupt_and_foreign_files(trained, tmp_path):
    trained.save(tmp_path / "gns.pt")
    (tmp_path / "truncated.pt").write_bytes((tmp_path / "gns.pt").read_bytes()[:200])
    (tmp_path / "text.pt").write_text("not a checkpoint")
    torch.save({"weights": torch.zeros(3)}, tmp_path / "foreign.pt")
    for name, message in (("truncated.pt", "readable"), ("text.pt", "readable"), ("foreign.pt", "not a GNS")):
        with pytest.raises(ValueError, match=message):
            GNSForecaster.load(tmp_path / name)


# --- one real scene -------------------------------------------------------------------------


def test_trains_and_forecasts_a_short_draft_simulation():
    truth = Simulator("BouncingBalls", "draft").run(SHORT.frames_needed, seed=0)
    model = train_gns([truth], config=dataclasses.replace(TINY, max_particles=200, train_steps=10), seed=0)
    task = ForecastTask(truth, SHORT)
    result = task.evaluate(model)
    assert result.score.n_pred == 200 and np.isfinite(result.score.td_m)
    with pytest.raises(ValueError, match="materials"):
        model.predict(dataclasses.replace(task.context(), material_names=("jelly",)))
