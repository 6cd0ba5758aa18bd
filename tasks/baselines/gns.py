"""Learned-simulator forecasting baseline: a GNS-style graph network trained per scene.

After Sanchez-Gonzalez et al. 2020, "Learning to Simulate Complex Physics with Graph Networks"
(GNS), sized for a laptop CPU. The model learns one step of the scene's particle dynamics from
simulated trajectories of that scene and forecasts by rolling itself out from the context.

Units and integration
    Time is counted in frames (``dt = 1``), so velocities are backward finite differences of
    positions per frame and accelerations their differences, as in the kinematic baselines::

        v_t = x_t - x_{t-1}                a_t = x_{t+1} - 2 x_t + x_{t-1}

    The network predicts the normalised acceleration ``â_t``; semi-implicit Euler integrates it::

        a_t = â_t * sigma_a            v_{t+1} = v_t + a_t     x_{t+1} = x_t + v_{t+1}

    Velocities and accelerations are normalised by per-axis scales ``sigma_v``, ``sigma_a`` (the
    root mean square about zero over the training trajectories, the noise added in quadrature),
    not by mean and standard deviation: zero input is rest and zero output is no acceleration, so
    rest is a fixed point of the rollout once the network maps zero velocities to zero. With the
    mean subtracted, staying at rest needs the network to cancel the mean exactly, and it does
    not: BouncingBalls' mean acceleration is +1.5e-4 m/frame^2 (upward, impacts outweigh free
    fall), and in a trial its resting pile rose 0.17 m over the 48 scored frames.

Graph
    Nodes are the particles (a fixed subsample of at most ``max_particles`` rows, the same rows
    through a rollout). Directed edges join every pair closer than the connectivity radius
    ``R = radius_spacings * s``, with ``s`` the mean nearest-neighbour distance of the subsampled
    training particles at their first frame; each receiver keeps its ``max_neighbours`` nearest
    senders. :func:`radius_graph` finds them by cell hashing in torch (no extra dependencies).

Features
    * node: the last ``C = history_velocities`` velocities over ``sigma_v``; the material
      one-hot; the position relative to the scene box ``[lo, hi]`` (the 0.1 % and 99.9 %
      quantiles of the training positions per axis) as ``2 (x - lo) / (hi - lo) - 1``, and the
      distances to the six box faces in radii, clipped to ``[-1, 1]``. The position features are how fixed colliders
      (the floor, the fish bowl) are learned: they are not in the graph, so the model learns
      them per scene from where particles stop.
    * edge: the displacement ``(x_sender - x_receiver) / R`` and its norm.

Network (encode, process, decode)
    MLPs of ``mlp_hidden_layers`` ReLU layers of width ``latent_size``, each followed by
    LayerNorm except the decoder's. The encoder embeds node and edge features; each of the
    ``message_passing_steps`` residual steps updates every edge from (edge, sender, receiver)
    and every node from (node, sum of its incoming edges); the decoder maps nodes to ``â``.

Training objective
    Mean squared error of the normalised one-step acceleration over the subsampled particles of
    random windows of the training trajectories, with Adam and an exponentially decaying
    learning rate. Input positions get random-walk noise (velocity noise of std
    ``noise_std_m / sqrt(C)`` per frame, summed along the history) and the target position gets
    the noise of the last input position, so the target acceleration steers a noisy state back to
    the true velocity: this is what keeps long rollouts stable. Normalisation statistics, the
    scene box and the radius come from the training trajectories only.

Limits
    * Trained per scene (and fps and material set); :meth:`GNSForecaster.predict` refuses other
      scenes. The scene's colliders are only known implicitly, through the position features.
    * Physical parameters are not inputs: the model reproduces the parameters it was trained on
      and cannot follow a change of stiffness, density or viscosity.
    * It sees positions only (no actions, no body ids); the velocity history is its whole state.
    * It predicts a subsample of the context particles. Its small training budget leaves
      one-step errors that compound over the 48-frame horizon: at the defaults it loses to the
      static baseline on BouncingBalls, whose balls rest for most of the scored frames.

Growing point sets
    Where a trajectory or context has an ``alive`` mask (a liquid emitter), rows that do not exist
    hold their birth position and are never used as particles: the statistics (velocities,
    accelerations, scene box, spacing) are taken over existing rows only, and a graph of a window
    holds the rows that exist at its last history frame (and, in training, at the target frame)
    and have not died within it (:func:`window_rows`). A row born inside the history window has
    its frames before birth filled by its first observed velocity extrapolated backwards (zero if
    born at the last frame, :func:`fill_before_birth`), in training and rollout alike. Particles
    born during a rollout are not emitted: the forecast holds the rows of the last context frame.

Cost
    A training step is a few tens of ms on one CPU thread at the defaults. The thread count is
    left to the caller: on a shared 2-core CPU, two torch threads made steps 10 to 20 times slower
    than ``torch.set_num_threads(1)``, because each parallel region waits for a descheduled thread.

Example::

    trajectories = [Simulator("BouncingBalls", "draft").run(60, seed=s) for s in range(100, 108)]
    model = train_gns(trajectories, seed=0, log=print)
    task = ForecastTask.simulate("BouncingBalls", seed=0)
    task.evaluate(model).score.td_m
    model.save("gns-bouncing-balls.pt"); model = GNSForecaster.load("gns-bouncing-balls.pt")
"""

from __future__ import annotations

import dataclasses
import io
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Mapping, Sequence

import numpy as np
import torch
from torch import nn

from physgaia_env.atomic import write_atomic

from ..forecasting import ForecastContext
from ..rollout import Trajectory

CHECKPOINT_FORMAT = "physgaia-gns"
CHECKPOINT_VERSION = 1
BOX_QUANTILE = 0.001  # the scene box spans these quantiles of the training positions per axis
MIN_STD = 1e-8  # floor on the normalisation scales (an axis without motion)
MAX_CELLS_PER_AXIS = 1 << 20  # keeps cell keys of three axes within int64
ROLLOUT_SUBSAMPLE_SEED = 0  # picks the predicted rows of a context with more than max_particles
_CELL_OFFSETS = torch.tensor([(i, j, k) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1)])


# ------------------------------------------------------------------------------------- config
@dataclass(frozen=True)
class GNSConfig:
    """Hyper-parameters of the model and its training.

    The defaults (a GNS far smaller than the paper's 128 wide, 10 steps) train one draft scene
    (at most 1000 particles per graph, ~12 edges per node) in 2 to 4 minutes on a shared 2-core
    CPU with one torch thread, and roll 48 frames out in 1 to 2 seconds.

    Build from a mapping with :meth:`from_dict`, which rejects unknown keys.
    """

    history_velocities: int = 5  # C: velocities in the node features (needs C + 1 context frames)
    latent_size: int = 32  # width of every MLP layer and of the node and edge embeddings
    mlp_hidden_layers: int = 1  # hidden ReLU layers per MLP
    message_passing_steps: int = 3  # residual edge + node updates
    radius_spacings: float = 2.0  # connectivity radius in mean nearest-neighbour spacings
    max_neighbours: int = 16  # nearest senders kept per receiver
    max_particles: int = 1000  # nodes per graph: particles are subsampled to at most this many
    noise_std_m: float = 1e-3  # std of the random-walk input noise at the last frame (m)
    train_steps: int = 3000  # optimiser steps
    windows_per_step: int = 1  # training windows (graphs) per optimiser step
    learning_rate: float = 1e-3  # Adam learning rate at step 0
    final_learning_rate: float = 2e-5  # learning rate at the last step (exponential decay)
    log_every: int = 250  # steps between `log` lines during training

    def __post_init__(self):
        positive_ints = ("history_velocities", "latent_size", "mlp_hidden_layers", "message_passing_steps",
                         "max_neighbours", "max_particles", "train_steps", "windows_per_step", "log_every")
        for name in positive_ints:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise ValueError(f"GNSConfig.{name} must be a positive int, got {value!r}")
        for name in ("radius_spacings", "learning_rate", "final_learning_rate"):
            _check_real(self, name, positive=True)
        _check_real(self, "noise_std_m", positive=False)

    @classmethod
    def from_dict(cls, values: Mapping) -> "GNSConfig":
        """A config from a mapping of field names; unknown keys (typos) raise ValueError."""
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"unknown GNSConfig keys {unknown}; known keys: {sorted(known)}")
        return cls(**values)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def _check_real(config: GNSConfig, name: str, *, positive: bool) -> None:
    """Raise unless field `name` is a finite real number, > 0 if `positive` else >= 0."""
    value = getattr(config, name)
    ok = isinstance(value, (int, float, np.floating, np.integer)) and not isinstance(value, bool) and math.isfinite(value)
    if not ok or value < 0 or (positive and value == 0):
        bound = "> 0" if positive else ">= 0"
        raise ValueError(f"GNSConfig.{name} must be a finite number {bound}, got {value!r}")


# ------------------------------------------------------------------------------- radius graph
def radius_graph(positions: torch.Tensor, radius: float, max_neighbours: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Directed edges ``(senders, receivers)`` between distinct points closer than ``radius``.

    ``positions`` is (N, 3). Each receiver keeps its ``max_neighbours`` nearest senders (equal
    distances in a deterministic order). Points are hashed into cubic cells of side ``radius``,
    so every neighbour lies in the 3x3x3 block of cells around a point; the candidates of all
    blocks are gathered at once from the points sorted by cell key. Works on any device.
    """
    n = len(positions)
    empty = torch.zeros(0, dtype=torch.long, device=positions.device)
    if n < 2:
        return empty, empty
    cells = torch.floor((positions - positions.min(dim=0).values) / radius).long()
    dims = cells.max(dim=0).values + 1
    if int(dims.max()) > MAX_CELLS_PER_AXIS:
        raise ValueError(f"the points span more than {MAX_CELLS_PER_AXIS} radii along an axis: is the rollout diverging?")
    keys = _cell_keys(cells, dims)
    order = torch.argsort(keys, stable=True)
    cell_keys, counts = torch.unique_consecutive(keys[order], return_counts=True)
    starts = torch.cumsum(counts, 0) - counts
    receivers, senders = _block_candidates(cells, dims, cell_keys, starts, counts, order)
    squared = ((positions[senders] - positions[receivers]) ** 2).sum(dim=1)
    close = (squared < radius * radius) & (senders != receivers)
    return _nearest_per_receiver(senders[close], receivers[close], squared[close], n, max_neighbours)


def _cell_keys(cells: torch.Tensor, dims: torch.Tensor) -> torch.Tensor:
    """Linear key of integer cell coordinates (last axis) in a grid of ``dims`` cells."""
    return cells[..., 0] + dims[0] * (cells[..., 1] + dims[1] * cells[..., 2])


def _block_candidates(cells, dims, cell_keys, starts, counts, order) -> tuple[torch.Tensor, torch.Tensor]:
    """Every (receiver, sender) pair whose sender lies in the 3x3x3 cell block of the receiver."""
    block = cells[:, None, :] + _CELL_OFFSETS.to(cells.device)
    inside = ((block >= 0) & (block < dims)).all(dim=2)
    block_keys = _cell_keys(torch.where(inside[..., None], block, 0), dims)
    slot = torch.searchsorted(cell_keys, block_keys).clamp(max=len(cell_keys) - 1)
    hit = inside & (cell_keys[slot] == block_keys)
    run_start = torch.where(hit, starts[slot], 0).flatten()
    run_length = torch.where(hit, counts[slot], 0).flatten()
    receivers = torch.repeat_interleave(torch.arange(len(cells), device=cells.device), run_length.view(len(cells), -1).sum(1))
    first_of_run = torch.cumsum(run_length, 0) - run_length
    sorted_rows = torch.repeat_interleave(run_start - first_of_run, run_length) + torch.arange(int(run_length.sum()), device=cells.device)
    return receivers, order[sorted_rows]


def _nearest_per_receiver(senders, receivers, squared, n: int, max_neighbours: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Keep the ``max_neighbours`` closest senders of every receiver; edges sorted by receiver."""
    by_distance = torch.argsort(squared, stable=True)
    edges = by_distance[torch.argsort(receivers[by_distance], stable=True)]
    senders, receivers = senders[edges], receivers[edges]
    per_receiver = torch.bincount(receivers, minlength=n)
    rank = torch.arange(len(receivers), device=receivers.device) - (torch.cumsum(per_receiver, 0) - per_receiver)[receivers]
    keep = rank < max_neighbours
    return senders[keep], receivers[keep]


# ---------------------------------------------------------------------------------- statistics
@dataclass(frozen=True)
class SceneStatistics:
    """What a model knows about its training scene: identity, normalisation, box and radius.

    ``velocity_scale`` (m/frame) and ``acceleration_scale`` (m/frame^2) are the per-axis root
    mean squares over every particle and frame of the training trajectories, with the input
    noise added in quadrature; ``box_lo_m`` / ``box_hi_m`` the scene box and ``radius_m`` the
    connectivity radius (see the module docstring).
    """

    scene: str
    fps_hz: float
    material_names: tuple[str, ...]
    velocity_scale: tuple[float, float, float]
    acceleration_scale: tuple[float, float, float]
    box_lo_m: tuple[float, float, float]
    box_hi_m: tuple[float, float, float]
    radius_m: float

    @classmethod
    def from_trajectories(cls, trajectories: Sequence[Trajectory], config: GNSConfig) -> "SceneStatistics":
        positions = [t.positions_m.astype(np.float64) for t in trajectories]
        alive = [alive_rows(t) for t in trajectories]  # rows not yet born (or gone) count nowhere
        velocities = np.concatenate([np.diff(x, axis=0)[a[1:] & a[:-1]] for x, a in zip(positions, alive)])
        accelerations = np.concatenate([np.diff(x, 2, axis=0)[a[2:] & a[1:-1] & a[:-2]] for x, a in zip(positions, alive)])
        every_position = np.concatenate([x[a] for x, a in zip(positions, alive)])
        noise = config.noise_std_m
        first = trajectories[0]
        spacing_frame = int(np.argmax(alive[0].sum(axis=1) >= 2))  # the first frame with two particles
        return cls(
            scene=first.scene,
            fps_hz=float(first.fps_hz),
            material_names=tuple(first.material_names),
            velocity_scale=_root_mean_square(velocities, noise),
            acceleration_scale=_root_mean_square(accelerations, noise),
            box_lo_m=_triple(np.quantile(every_position, BOX_QUANTILE, axis=0)),
            box_hi_m=_triple(np.quantile(every_position, 1.0 - BOX_QUANTILE, axis=0)),
            radius_m=config.radius_spacings * _mean_spacing(positions[0][spacing_frame][alive[0][spacing_frame]], config.max_particles),
        )

    def tensors(self, device) -> dict[str, torch.Tensor]:
        """The per-axis statistics as float32 tensors on `device`."""
        names = ("velocity_scale", "acceleration_scale", "box_lo_m", "box_hi_m")
        return {name: torch.tensor(getattr(self, name), dtype=torch.float32, device=device) for name in names}


def alive_rows(trajectory: Trajectory) -> np.ndarray:
    """(T, N) bool: which rows of `trajectory` exist per frame (all, without an ``alive`` mask)."""
    return np.ones(trajectory.positions_m.shape[:2], bool) if trajectory.alive is None else trajectory.alive


def window_rows(alive: np.ndarray) -> np.ndarray:
    """Rows a graph of a window holds, given the window's (k, N) alive mask: those alive at its
    last frame that, once born, stayed alive (a row that died and came back is left out)."""
    stayed = (np.diff(alive.astype(np.int8), axis=0) >= 0).all(axis=0)
    return np.flatnonzero(alive[-1] & stayed)


def fill_before_birth(positions: np.ndarray, alive: np.ndarray) -> np.ndarray:
    """`positions` (k, n, 3) with each row's frames before its birth replaced by its first observed
    velocity extrapolated backwards (zero velocity if it was born at the last frame), so that a
    newborn's velocity history is not the jump from the birth position it was held at."""
    k, n = alive.shape
    if alive.all():
        return positions
    first = np.argmax(alive, axis=0)  # birth frame per row (rows are alive at the last frame)
    rows = np.arange(n)
    born = positions[first, rows]
    velocity = np.where((first + 1 < k)[:, None], positions[np.minimum(first + 1, k - 1), rows] - born, 0.0)
    frames = np.arange(k)[:, None]
    extrapolated = born[None] + (frames - first[None])[..., None] * velocity[None]
    return np.where((frames < first[None])[..., None], extrapolated, positions)


def _triple(values: np.ndarray) -> tuple[float, float, float]:
    return tuple(float(v) for v in values)


def _root_mean_square(values: np.ndarray, noise_std: float) -> tuple[float, float, float]:
    """Per-axis sqrt(mean(values^2) + noise_std^2) of (samples, 3) values, floored at MIN_STD."""
    return _triple(np.maximum(np.sqrt((values**2).mean(axis=0) + noise_std**2), MIN_STD))


def _mean_spacing(points: np.ndarray, max_particles: int) -> float:
    """Mean nearest-neighbour distance of the rows a rollout would keep of `points` (N, 3)."""
    kept = torch.as_tensor(points[subsample_rows(len(points), max_particles)], dtype=torch.float64)
    distances = torch.cdist(kept, kept)
    distances.fill_diagonal_(math.inf)
    spacing = float(distances.min(dim=1).values.mean())
    if not spacing > 0:
        raise ValueError("the training particles coincide at their first frame: cannot size the connectivity radius")
    return spacing


def subsample_rows(n: int, max_particles: int, rng: np.random.Generator | None = None) -> np.ndarray:
    """Sorted row indices of at most ``max_particles`` of ``n`` particles (all if n fits).

    Without `rng` the choice is the fixed one of :data:`ROLLOUT_SUBSAMPLE_SEED`, used by rollouts.
    """
    if n <= max_particles:
        return np.arange(n)
    rng = rng if rng is not None else np.random.default_rng(ROLLOUT_SUBSAMPLE_SEED)
    return np.sort(rng.choice(n, size=max_particles, replace=False))


# -------------------------------------------------------------------------------------- model
def _mlp(inputs: int, config: GNSConfig, outputs: int | None = None, *, hidden_layers: int | None = None) -> nn.Sequential:
    """ReLU MLP of width `latent_size`; ends in LayerNorm unless `outputs` (the decoder) is given.

    `hidden_layers` defaults to the config's ``mlp_hidden_layers``.
    """
    width = config.latent_size
    layers: list[nn.Module] = []
    for _ in range(config.mlp_hidden_layers if hidden_layers is None else hidden_layers):
        layers += [nn.Linear(inputs, width), nn.ReLU()]
        inputs = width
    if outputs is None:
        layers += [nn.Linear(inputs, width), nn.LayerNorm(width)]
    else:
        layers.append(nn.Linear(inputs, outputs))
    return nn.Sequential(*layers)


class InteractionStep(nn.Module):
    """One residual message-passing step: edges from (edge, sender, receiver), nodes from
    (node, sum of incoming edges).

    The edge MLP's first layer ``W [e; v_s; v_r] + b`` is evaluated as ``W_e e + b + (W_s V)[s]
    + (W_r V)[r]``: the same function, with the node projections computed once per node instead
    of once per edge (edges outnumber nodes ~10 to 1).
    """

    def __init__(self, config: GNSConfig):
        super().__init__()
        width = config.latent_size
        self.edge_input = nn.Linear(width, width)
        self.sender_input = nn.Linear(width, width, bias=False)
        self.receiver_input = nn.Linear(width, width, bias=False)
        self.edge_output = _mlp(width, config, hidden_layers=config.mlp_hidden_layers - 1)
        self.node_update = _mlp(2 * width, config)

    def forward(self, nodes, edges, senders, receivers):
        first_layer = self.edge_input(edges) + self.sender_input(nodes)[senders] + self.receiver_input(nodes)[receivers]
        edges = edges + self.edge_output(torch.relu(first_layer))
        incoming = torch.zeros_like(nodes).index_add_(0, receivers, edges)
        nodes = nodes + self.node_update(torch.cat([nodes, incoming], dim=1))
        return nodes, edges


class GraphNetwork(nn.Module):
    """Encode-process-decode network from node and edge features to normalised accelerations."""

    def __init__(self, node_features: int, edge_features: int, config: GNSConfig):
        super().__init__()
        self.node_encoder = _mlp(node_features, config)
        self.edge_encoder = _mlp(edge_features, config)
        self.steps = nn.ModuleList(InteractionStep(config) for _ in range(config.message_passing_steps))
        self.decoder = _mlp(config.latent_size, config, outputs=3)

    def forward(self, node_features, edge_features, senders, receivers):
        nodes, edges = self.node_encoder(node_features), self.edge_encoder(edge_features)
        for step in self.steps:
            nodes, edges = step(nodes, edges, senders, receivers)
        return self.decoder(nodes)


EDGE_FEATURES = 4  # displacement / R and its norm
POSITION_FEATURES = 9  # position in the box and clipped distances to its six faces


def node_feature_count(config: GNSConfig, n_materials: int) -> int:
    return 3 * config.history_velocities + n_materials + POSITION_FEATURES


def graph_inputs(history: torch.Tensor, materials: torch.Tensor, stats: dict[str, torch.Tensor],
                 radius: float, config: GNSConfig):
    """Node features, edge features, senders and receivers of one graph.

    `history` (C + 1, n, 3) holds the last C + 1 positions (m), `materials` the (n, K) one-hot.
    """
    current = history[-1]
    velocities = (history[1:] - history[:-1]) / stats["velocity_scale"]
    lo, hi = stats["box_lo_m"], stats["box_hi_m"]
    in_box = 2.0 * (current - lo) / (hi - lo) - 1.0
    to_faces = torch.cat([current - lo, hi - current], dim=1).div(radius).clamp(-1.0, 1.0)
    nodes = torch.cat([velocities.permute(1, 0, 2).reshape(len(current), -1), materials, in_box, to_faces], dim=1)
    senders, receivers = radius_graph(current, radius, config.max_neighbours)
    displacement = (current[senders] - current[receivers]) / radius
    edges = torch.cat([displacement, displacement.norm(dim=1, keepdim=True)], dim=1)
    return nodes, edges, senders, receivers


# ---------------------------------------------------------------------------------- forecaster
class GNSForecaster:
    """A trained graph network as a forecaster of its training scene (``name = "gns"``)."""

    name = "gns"

    def __init__(self, model: GraphNetwork, stats: SceneStatistics, config: GNSConfig, *,
                 loss_history: Sequence[float] = (), train_seconds: float = 0.0, device: str | torch.device = "cpu"):
        self.device = torch.device(device)
        self.model = model.to(self.device).eval()
        self.stats = stats
        self.config = config
        self.loss_history = tuple(float(v) for v in loss_history)
        self.train_seconds = float(train_seconds)
        self._stat_tensors = stats.tensors(self.device)

    def predict(self, context: ForecastContext) -> np.ndarray:
        """Positions (H, M, 3) float32 m of a fixed subsample of the context particles, in order.

        Raises ValueError for a context without particles or from another scene, and
        RuntimeError if the rollout becomes non-finite.
        """
        positions, alive = self._checked_context(context)
        window = -(self.config.history_velocities + 1)
        candidates = window_rows(alive[window:])
        if not len(candidates):
            raise ValueError("the gns baseline rolls out existing particles, and none exists at the last context frame")
        rows = candidates[subsample_rows(len(candidates), self.config.max_particles)]
        history = fill_before_birth(positions[window:, rows], alive[window:, rows])
        history = torch.as_tensor(history, dtype=torch.float32, device=self.device)
        materials = self._one_hot(context.material_id[rows])
        frames = []
        with torch.no_grad():
            for frame in range(context.horizon_frames):
                history = torch.cat([history[1:], self._step(history, materials)[None]])
                if not torch.isfinite(history[-1]).all():
                    raise RuntimeError(f"the {self.stats.scene} GNS rollout became non-finite at scored frame {frame}")
                frames.append(history[-1])
        return torch.stack(frames).cpu().numpy().astype(np.float32)

    def _step(self, history: torch.Tensor, materials: torch.Tensor) -> torch.Tensor:
        """Next positions by semi-implicit Euler on the predicted acceleration (frame units)."""
        s = self._stat_tensors
        inputs = graph_inputs(history, materials, s, self.stats.radius_m, self.config)
        acceleration = self.model(*inputs) * s["acceleration_scale"]
        velocity = history[-1] - history[-2] + acceleration
        return history[-1] + velocity

    def _one_hot(self, material_id: np.ndarray) -> torch.Tensor:
        ids = torch.as_tensor(np.asarray(material_id, dtype=np.int64), device=self.device)
        return nn.functional.one_hot(ids, len(self.stats.material_names)).float()

    def _checked_context(self, context: ForecastContext) -> tuple[np.ndarray, np.ndarray]:
        """The context positions (k, N, 3) and alive mask (k, N), after checking the model can forecast them."""
        if context.positions_m is None:
            raise ValueError(f"the gns baseline rolls out particles; protocol {context.protocol} gives none (use state-context)")
        positions = np.asarray(context.positions_m)
        if context.scene != self.stats.scene:
            raise ValueError(f"this GNS model was trained on {self.stats.scene}, the context is from {context.scene}: train one per scene")
        if tuple(context.material_names) != self.stats.material_names:
            raise ValueError(f"the context's materials {context.material_names} differ from the training ones {self.stats.material_names}")
        if not math.isclose(context.fps_hz, self.stats.fps_hz):
            raise ValueError(f"the model steps at {self.stats.fps_hz} fps, the context is at {context.fps_hz} fps")
        needed = self.config.history_velocities + 1
        if positions.ndim != 3 or positions.shape[1] == 0 or len(positions) < needed:
            raise ValueError(f"the gns baseline needs at least {needed} context frames of at least one particle, got {positions.shape}")
        alive = np.ones(positions.shape[:2], bool) if context.alive is None else np.asarray(context.alive)
        if alive.dtype != np.bool_ or alive.shape != positions.shape[:2]:
            raise ValueError(f"the context's alive mask must be boolean of shape {positions.shape[:2]}, got {alive.dtype} {alive.shape}")
        if not np.isfinite(positions[alive]).all():
            raise ValueError("the context positions of existing particles contain non-finite values")
        return positions, alive

    def save(self, path: str | os.PathLike) -> None:
        """Write the model atomically (serialised in memory, then `physgaia_env.atomic.write_atomic`)."""
        path = Path(path)
        checkpoint = {
            "format": CHECKPOINT_FORMAT,
            "version": CHECKPOINT_VERSION,
            "config": self.config.to_dict(),
            "stats": dataclasses.asdict(self.stats),
            "loss_history": list(self.loss_history),
            "train_seconds": self.train_seconds,
            "state_dict": {k: v.detach().cpu() for k, v in self.model.state_dict().items()},
        }
        buffer = io.BytesIO()
        torch.save(checkpoint, buffer)
        write_atomic(path, buffer.getvalue())

    @classmethod
    def load(cls, path: str | os.PathLike, *, device: str | torch.device = "cpu") -> "GNSForecaster":
        """A model written by :meth:`save`; ValueError for a corrupt or foreign file."""
        try:
            checkpoint = torch.load(path, map_location="cpu", weights_only=True)
        except FileNotFoundError:
            raise
        except Exception as error:
            raise ValueError(f"{path}: not a readable GNS checkpoint ({type(error).__name__}: {error})") from None
        if not isinstance(checkpoint, dict) or checkpoint.get("format") != CHECKPOINT_FORMAT:
            raise ValueError(f"{path}: not a GNS checkpoint (format tag {CHECKPOINT_FORMAT!r} missing)")
        if checkpoint.get("version") != CHECKPOINT_VERSION:
            raise ValueError(f"{path}: GNS checkpoint version {checkpoint.get('version')!r}, this code reads {CHECKPOINT_VERSION}")
        try:
            config = GNSConfig.from_dict(checkpoint["config"])
            stats = _stats_from_dict(checkpoint["stats"])
            model = GraphNetwork(node_feature_count(config, len(stats.material_names)), EDGE_FEATURES, config)
            model.load_state_dict(checkpoint["state_dict"])
        except (KeyError, TypeError, ValueError, RuntimeError) as error:
            raise ValueError(f"{path}: corrupt GNS checkpoint ({type(error).__name__}: {error})") from None
        return cls(model, stats, config, loss_history=checkpoint.get("loss_history", ()),
                   train_seconds=checkpoint.get("train_seconds", 0.0), device=device)


def _stats_from_dict(values: Mapping) -> SceneStatistics:
    """SceneStatistics from its saved dict (lists back to tuples)."""
    return SceneStatistics(**{k: tuple(v) if isinstance(v, list) else v for k, v in values.items()})


# ----------------------------------------------------------------------------------- training
def train_gns(trajectories: Sequence[Trajectory], *, config: GNSConfig | None = None, seed: int = 0,
              log: Callable[[str], None] | None = None, device: str | torch.device = "cpu") -> GNSForecaster:
    """Train a GNS on trajectories of one scene; deterministic for a `seed` on CPU.

    Each step draws ``windows_per_step`` windows (trajectory, frame t with C + 1 history
    positions and the next position), a random particle subsample per window and the input
    noise from one numpy generator seeded with `seed`; weights are initialised after
    ``torch.manual_seed(seed)``. `log` receives a progress line every ``log_every`` steps.
    """
    config = config or GNSConfig()
    trajectories = _checked_trajectories(trajectories, config)
    started = time.perf_counter()
    stats = SceneStatistics.from_trajectories(trajectories, config)
    torch.manual_seed(seed)
    model = GraphNetwork(node_feature_count(config, len(stats.material_names)), EDGE_FEATURES, config).to(device)
    optimiser = torch.optim.Adam(model.parameters(), lr=config.learning_rate)
    decay = config.final_learning_rate / config.learning_rate
    schedule = torch.optim.lr_scheduler.LambdaLR(optimiser, lambda step: decay ** (step / max(config.train_steps - 1, 1)))
    sampler = _WindowSampler(trajectories, stats, config, np.random.default_rng(seed), device)
    losses = []
    for step in range(config.train_steps):
        inputs, target = sampler.batch()
        loss = nn.functional.mse_loss(model(*inputs), target)
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
        schedule.step()
        losses.append(loss.item())
        if log is not None and ((step + 1) % config.log_every == 0 or step + 1 == config.train_steps):
            recent = np.mean(losses[-config.log_every:])
            log(f"gns {stats.scene} step {step + 1}/{config.train_steps} loss {recent:.4g} ({time.perf_counter() - started:.0f} s)")
    return GNSForecaster(model, stats, config, loss_history=losses, train_seconds=time.perf_counter() - started, device=device)


def _checked_trajectories(trajectories: Sequence[Trajectory], config: GNSConfig) -> list[Trajectory]:
    """The training trajectories, after checking they are usable together; ValueError if not."""
    trajectories = list(trajectories)
    if not trajectories:
        raise ValueError("train_gns needs at least one training trajectory, got none")
    first = trajectories[0]
    needed = config.history_velocities + 2
    for i, t in enumerate(trajectories):
        if (t.scene, tuple(t.material_names)) != (first.scene, tuple(first.material_names)):
            raise ValueError(f"train_gns trains one scene: trajectory {i} is {t.scene} {t.material_names}, "
                             f"trajectory 0 is {first.scene} {first.material_names}")
        if not math.isclose(t.fps_hz, first.fps_hz):
            raise ValueError(f"trajectory {i} is at {t.fps_hz} fps, trajectory 0 at {first.fps_hz} fps")
        if len(t) < needed or t.n_particles < 2:
            raise ValueError(f"trajectory {i} has {len(t)} frames of {t.n_particles} particles; training needs "
                             f"at least {needed} frames (history_velocities + 2) of at least 2 particles")
        if not np.isfinite(t.positions_m[alive_rows(t)]).all():
            raise ValueError(f"trajectory {i} ({t.scene}, seed {t.seed}) has non-finite positions of existing particles")
    return trajectories


class _WindowSampler:
    """Random training windows with random-walk input noise, as model inputs and targets."""

    def __init__(self, trajectories, stats: SceneStatistics, config: GNSConfig, rng: np.random.Generator, device):
        self.trajectories, self.stats, self.config, self.rng, self.device = trajectories, stats, config, rng, device
        history = config.history_velocities
        self.alive = [alive_rows(tr) for tr in trajectories]
        self.windows = []  # (trajectory, frame t, the rows its graph holds: alive at t and t + 1; None: all)
        for i, (tr, alive) in enumerate(zip(trajectories, self.alive)):
            for t in range(history, len(alive) - 1):
                if tr.alive is None:
                    self.windows.append((i, t, None))
                    continue
                rows = window_rows(alive[t - history : t + 2])
                rows = rows[alive[t, rows]].astype(np.int32)
                if len(rows) >= 2:
                    self.windows.append((i, t, rows))
        if not self.windows:
            raise ValueError(f"no training window holds two particles that exist over its {history + 2} frames "
                             "(history_velocities + 2): train on longer trajectories or ones whose particles exist longer")
        self.stat_tensors = stats.tensors(device)

    def batch(self):
        """Inputs of the union of ``windows_per_step`` graphs and their normalised target accelerations."""
        graphs, targets, offset = [], [], 0
        for _ in range(self.config.windows_per_step):
            (nodes, edges, senders, receivers), target = self._window()
            graphs.append((nodes, edges, senders + offset, receivers + offset))
            targets.append(target)
            offset += len(nodes)
        inputs = tuple(torch.cat(parts) for parts in zip(*graphs))
        return inputs, torch.cat(targets)

    def _window(self):
        """One random window: graph inputs from noisy history positions, and the target."""
        c = self.config.history_velocities
        which, t, candidates = self.windows[self.rng.integers(len(self.windows))]
        trajectory = self.trajectories[which]
        if candidates is None:
            candidates = np.arange(trajectory.n_particles)
        rows = candidates[subsample_rows(len(candidates), self.config.max_particles, self.rng)]
        positions = trajectory.positions_m[t - c : t + 2, rows].astype(np.float64)
        history = fill_before_birth(positions[:-1], self.alive[which][t - c : t + 1, rows])
        noise = self._random_walk_noise(len(rows))
        history = history + noise
        next_position = positions[-1] + noise[-1]
        acceleration = next_position - 2.0 * history[-1] + history[-2]
        s = self.stat_tensors
        target = torch.as_tensor(acceleration, dtype=torch.float32, device=self.device) / s["acceleration_scale"]
        history = torch.as_tensor(history, dtype=torch.float32, device=self.device)
        materials = nn.functional.one_hot(torch.as_tensor(trajectory.material_id[rows].astype(np.int64), device=self.device),
                                          len(self.stats.material_names)).float()
        return graph_inputs(history, materials, s, self.stats.radius_m, self.config), target

    def _random_walk_noise(self, n: int) -> np.ndarray:
        """Position noise (C + 1, n, 3): a random walk of velocity noise, zero at the first frame."""
        c = self.config.history_velocities
        velocity_noise = self.rng.normal(0.0, self.config.noise_std_m / math.sqrt(c), size=(c, n, 3))
        return np.concatenate([np.zeros((1, n, 3)), np.cumsum(np.cumsum(velocity_noise, axis=0), axis=0)])
