"""`PhysGaiaEnv`: a PhysGaia scene as a Gymnasium environment.

``step(action)`` advances the scene's solvers by one frame (1 / fps s, as many CFL substeps as
needed) and renders every selected camera of the PhysGaia rig.

Observation (a `gymnasium.spaces.Dict`), per selected camera name (``train_0``, ``test_1``, ...):

- ``obs["rgb"][cam]``   (H, W, 3) uint8
- ``obs["depth"][cam]`` (H, W) float32, camera z in metres, 0 where no surface (if selected)
- ``obs["mask"][cam]``  (H, W) int32 body id per pixel, -1 for background (if selected); ids
  index ``info["body_names"]``: bodies first, then colliders

Action: ``Box(-1, 1, (A,))``, the concatenated actuators of the scene
(``env.unwrapped.action_labels`` says what each component does). Zero is the canonical scene.

Info (ground truth; arrays are float32 / int32, points in a fixed canonical order; one
`physgaia_env.snapshot.Snapshot` is what the renderer, info, the recorder and tracks read):

- ``positions`` (N, 3) m, ``velocities`` (N, 3) m/s: MPM particles, cloth vertices (persistent
  mesh order) and rigid-body surface points (a fixed sample moved by the pose)
- ``point_kind`` (N,) uint8: 0 particle, 1 cloth vertex, 2 rigid surface point, 3 liquid particle
- ``alive`` (N,) bool, only in scenes whose point set grows (a liquid emitter, smoke tracers):
  the rows that exist now. Rows are every point the scene can ever hold, in birth order (the
  row is the point's persistent id); a row that is not alive holds its birth position with zero
  velocity and is not drawn, tracked or scored. Absent means every row exists.
- ``body_id``, ``material_id`` (N,): indices into ``body_names`` / ``material_names``
- ``meshes``: ``{body: {"triangles" (T, 3), "point_rows" (start, stop) of a cloth's vertices,
  "vertices_body_m" (V, 3) a rigid body's rest mesh in its body frame}}`` (static)
- ``rigid_poses`` (R, 7): each rigid body's centre of mass and orientation quaternion (w, x, y, z)
  mapping its body frame (world axes at rest, origin at the rest centre of mass) to the world;
  ``rigid_body_ids`` (R,) their body ids
- ``parameters``: ``{material: {parameter_with_unit: value}}``
- ``quality``: ``{"preset": name, "chosen_by": None}``, or for a budget (``quality={"max_error": 0.02}``)
  the choice, its reasons and the stored study it came from (`physgaia_env.quality.resolve_quality`)
- ``cameras``: ``{cam: {"intrinsics" (3, 3), "world_to_camera" (4, 4) OpenCV axes,
  "camera_to_world_opengl" (4, 4), "fov_y_rad", "width", "height", "convention"}}`` for this frame
- ``telemetry``: the solver family's frame statistics (MPM: substeps, dt_s, max_cfl,
  kinetic_energy_j, momentum_kg_m_s, mass_kg, ...; cloth: substeps, mean/max edge strain, and
  with rigid bodies their energy, momentum and the cloth's contact force on each; liquid: substeps,
  pressure iterations and residual, liquid volume, ``time_step_retries``, the frame's reruns with
  more substeps, `physgaia_env.world.World`)
- ``frame``, ``time_s``
- ``tracks`` (only with ``point_tracks=``): ``{cam: {"ids" (K,) int64 particle ids, "uv_px" (K, 2)
  float32 pixels (NaN behind the camera), "depth_m" (K,) float32 camera z, "visible" (K,) bool}}``
  for the camera's query set: ``point_tracks=K`` draws K particles per camera, seeded by the
  episode (fixed for the episode; in a growing point set, among the rows alive at reset),
  ``point_tracks="all"`` tracks every particle (row). A row that is not alive is not visible. Visibility is
  decided against the rendered depth (`physgaia_env.render.tracks`); the depth image is rendered
  for this even when ``depth`` is not an observation. A smoke tracer is visible where no opaque
  surface hides it and at least `physgaia_env.render.tracks.TRACER_MIN_TRANSMITTANCE` of its light
  comes through the smoke in front of it. Envs without ``point_tracks`` pay nothing.
- ``volumes`` (only with ``volumes=True``): ``{smoke body: {"density" (X, Y, Z) float32 concentration
  per cell, "origin_m" (3,) float64 the grid's lowest corner, "cell_m" float}}``, a fresh copy each
  frame; ``{}`` in scenes without smoke (so one setting serves every scene). Off by default: a
  density grid is megabytes per frame.

Reward is always 0: scores live in `physgaia_env.tasks`. The episode truncates after the
scene's duration (``scene.n_frames`` steps). ``reset(seed=s)`` seeds the particle sampling
(MPM) and the wind's gusts (cloth);
``reset(options={"params": {...}})`` overrides physical parameters for that episode, so the
same seed with one parameter changed is a counterfactual run.

Lifecycle: the Taichi-backed World and renderer are built (or taken from a closed env of the
same configuration, `physgaia_env.env_pool`) at the first reset, not at construction, so
making an env only to read its spaces starts no Taichi runtime and a process can still fork
afterwards. ``close()`` hands them back to that pool; a closed env refuses every further call.
An env pickles (and deep-copies) as its constructor arguments plus its simulation state
(`get_state`), the current episode's parameters and its random generator: the copy continues
bit for bit.
"""

from __future__ import annotations

import copy
import gc
import weakref
from typing import Any, Mapping, Sequence

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from . import env_pool
from .quality import QualityPreset, resolve_quality
from .render.tracks import query_points, smoke_tracer_visibility, smoke_transmittance, tolerances, track_points
from .runtime import before_restart, check_arch, ensure_taichi
from .scene import Scene, describe_actions
from .scenes import load_scene
from .snapshot import POINT_SMOKE_TRACER

OBSERVATION_KINDS = ("rgb", "depth", "mask")
FULL_WIDTH, FULL_HEIGHT = 640, 720  # PhysGaia's render size (width x height)
_envs: weakref.WeakSet = weakref.WeakSet()  # every env of this process not yet collected


def _refuse_restart_while_open() -> None:
    """`physgaia_env.runtime.restart_taichi`'s check: no env may hold a simulation; then the
    pool's closed Worlds and renderers go with the runtime."""
    gc.collect()  # an env dropped without close() holds its parts until it is collected
    holding = sum(env._parts is not None for env in _envs)
    if holding:
        raise RuntimeError(f"{holding} PhysGaia env(s) still hold a simulation; close() them before "
                           "restarting Taichi (their fields would be lost)")
    env_pool.clear()


before_restart(_refuse_restart_while_open)


class PhysGaiaEnv(gym.Env):
    """A live PhysGaia scene (see module docstring for spaces and info keys)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 24}

    def __init__(
        self,
        scene: str | Scene,
        *,
        quality: str | QualityPreset | Mapping[str, float] = "default",
        width: int = FULL_WIDTH,
        height: int = FULL_HEIGHT,
        cameras: Sequence[str] | None = None,
        observations: Sequence[str] = ("rgb",),
        params: Mapping[str, Mapping[str, float]] | None = None,
        config_overrides: Mapping[str, Any] | None = None,
        render_mode: str | None = None,
        render_camera: str | None = None,
        arch: str | None = None,
        point_tracks: int | str | None = None,
        volumes: bool = False,
    ):
        self._init_args = dict(
            scene=scene, quality=quality, width=width, height=height, cameras=cameras, observations=observations,
            params=params, config_overrides=config_overrides, render_mode=render_mode, render_camera=render_camera,
            arch=arch, point_tracks=point_tracks, volumes=volumes,
        )  # what a pickled env is rebuilt from
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        if isinstance(scene, Scene):
            if config_overrides:
                raise ValueError("config_overrides apply to registered scenes; edit your Scene instead")
            base = scene
        elif isinstance(scene, str):
            base = load_scene(scene, config_overrides)
        else:
            raise TypeError(f"scene must be a registered scene name or a Scene, got {type(scene).__name__}")
        self.preset, self.quality_info = resolve_quality(quality, base)  # a name, a preset, or a budget
        for name, value in (("width", width), ("height", height)):
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not 8 <= value <= 4096:
                raise ValueError(f"{name} must be an int in [8, 4096], got {value!r}")
        kinds = _names("observations", observations, OBSERVATION_KINDS)
        self.base_scene = base.with_parameters(params)  # make-time params persist across resets
        self.scene = self.base_scene
        self._episode_params: Mapping[str, Any] | None = None
        self.render_mode = render_mode
        self.width, self.height = int(width), int(height)
        rig_names = base.camera_rig.camera_names
        self.camera_names = rig_names if cameras is None else _names("cameras", cameras, rig_names)
        if render_camera is not None and not isinstance(render_camera, str):
            raise ValueError(f"render_camera must be one camera name of the rig {list(rig_names)}, got {render_camera!r}")
        self.render_camera = render_camera or self.camera_names[0]
        if self.render_camera not in rig_names:
            raise ValueError(f"render_camera {self.render_camera!r} not in this scene's rig {list(rig_names)}")
        self.observation_kinds = tuple(k for k in OBSERVATION_KINDS if k in kinds)
        self.point_tracks = _point_tracks(point_tracks)
        if not isinstance(volumes, (bool, np.bool_)):
            raise ValueError(f"volumes must be True (add info['volumes'], the smoke densities) or False, got {volumes!r}")
        self.volumes = bool(volumes)
        self._track_ids: dict[str, np.ndarray] = {}
        self.metadata = {**self.metadata, "render_fps": self.scene.fps}

        from .world import IMPLEMENTED_SOLVER_SETS  # imports Taichi's module, starts no runtime

        if self.scene.solvers not in IMPLEMENTED_SOLVER_SETS:
            raise NotImplementedError(
                f"scene {self.scene.name!r} needs solver(s) {sorted(self.scene.solvers)}, a combination that is not "
                f"implemented yet; implemented: {[sorted(s) for s in IMPLEMENTED_SOLVER_SETS]}"
            )
        check_arch(arch)  # a bad or conflicting backend fails here; Taichi itself starts at the first reset
        self._arch = arch
        self.body_names = tuple(b.name for b in self.scene.bodies) + tuple(c.name for c in self.scene.colliders)
        self.material_names = tuple(sorted(self.scene.materials))
        self.action_labels = tuple(describe_actions(self.scene.actuators))
        self.action_space = spaces.Box(-1.0, 1.0, (self.scene.action_size,), np.float32)
        self.observation_space = self._make_observation_space()
        self._pool_keys = env_pool.pool_keys(self.base_scene, self.preset, self.width, self.height)
        self._parts: tuple[Any, Any] | None = None  # (World, SceneRenderer), built on first use
        self._frame_obs: dict | None = None
        self._needs_reset = True
        self._closed = False
        _envs.add(self)

    # ------------------------------------------------------------------ Taichi-backed parts
    @property
    def world(self):
        """The scene's `World` (built, or taken from the pool, on first use)."""
        return self._acquire()[0]

    @property
    def renderer(self):
        """The `SceneRenderer` drawing this env's cameras (built with the world)."""
        return self._acquire()[1]

    def _acquire(self) -> tuple[Any, Any]:
        self._check_open()
        if self._parts is None:
            ensure_taichi(self._arch)
            world_key, renderer_key = self._pool_keys
            world = env_pool.take(world_key)
            if world is None:
                from .world import World

                world = World(self.base_scene, self.preset)
            else:  # a closed env's World: put it in the state a new World starts in
                world.reset(self.base_scene, 0)
            renderer = env_pool.take(renderer_key)
            if renderer is None:
                from .render.scene_view import SceneRenderer  # taichi-backed: imported after init

                triangles = sum(len(mesh.triangles) for mesh in world.snapshot().meshes)
                spacing = world.family("flip").solver.model.spacing_m if "flip" in self.base_scene.solvers else None
                renderer = SceneRenderer(self.base_scene, self.width, self.height, world.n_points, triangles,
                                         liquid_particle_spacing_m=spacing,
                                         smoke_downsample=self.preset.smoke_render_downsample)
            self._parts = (world, renderer)
        return self._parts

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError(
                "this PhysGaia env is closed (its simulation was released); make a new one with gym.make(...), "
                "and use get_state()/set_state() before close() to carry a simulation over"
            )

    def close(self) -> None:
        """Release the World and renderer to the per-process pool (`physgaia_env.env_pool`); idempotent."""
        if self._parts is not None:
            for key, part in zip(self._pool_keys, self._parts):
                env_pool.give_back(key, part)
            self._parts = None
        self._frame_obs = None
        self._closed = True
        super().close()

    # ------------------------------------------------------------------ pickling
    def __getstate__(self) -> dict:
        self._check_open()
        state = None
        if self._parts is not None:
            state = self.world.get_state()
        return {
            "init_args": self._init_args,
            "episode_params": self._episode_params,
            "simulation": state,
            "needs_reset": self._needs_reset,
            "np_random": self._np_random,
            "np_random_seed": self._np_random_seed,
            "frame_obs": self._frame_obs,
            "spec": self.spec,
        }

    def __setstate__(self, saved: dict) -> None:
        self.__init__(**saved["init_args"])
        self._np_random, self._np_random_seed = saved["np_random"], saved["np_random_seed"]
        self._episode_params = saved["episode_params"]
        self.scene = self.base_scene.with_parameters(self._episode_params)
        if saved["simulation"] is not None:
            self.world.reset(self.scene, 0)
            self.world.set_state(saved["simulation"])
        self._needs_reset = saved["needs_reset"]
        self._frame_obs = saved["frame_obs"]
        self.spec = saved["spec"]

    # ------------------------------------------------------------------ spaces
    def _make_observation_space(self) -> spaces.Dict:
        h, w = self.height, self.width
        per_kind = {
            "rgb": lambda: spaces.Box(0, 255, (h, w, 3), np.uint8),
            "depth": lambda: spaces.Box(0.0, np.inf, (h, w), np.float32),
            "mask": lambda: spaces.Box(-1, len(self.body_names) - 1, (h, w), np.int32),
        }
        return spaces.Dict(
            {kind: spaces.Dict({cam: per_kind[kind]() for cam in self.camera_names}) for kind in self.observation_kinds}
        )

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: Mapping[str, Any] | None = None):
        super().reset(seed=seed)
        options = dict(options or {})
        params = options.pop("params", None)
        if options:
            raise ValueError(f"unknown reset option(s) {sorted(options)}; supported: ['params']")
        self._check_open()
        self.scene = self.base_scene.with_parameters(params)
        self._episode_params = params
        particle_seed = int(self.np_random.integers(0, 2**31 - 1))
        self.world.reset(self.scene, particle_seed)
        snapshot = self.world.snapshot()
        if self.point_tracks is not None:
            count = None if self.point_tracks == "all" else self.point_tracks
            rig = self.scene.camera_rig.camera_names
            self._track_ids = {
                cam: query_points(self.world.n_particles, count, particle_seed, rig.index(cam), snapshot.alive)
                for cam in self.camera_names
            }
        self._needs_reset = False
        return self._observe(snapshot), self._info(snapshot)

    def step(self, action):
        self._check_open()
        if self._needs_reset:
            raise RuntimeError("the episode is over (or never started): call env.reset() before env.step()")
        action = np.asarray(action, dtype=np.float64)
        if action.shape != self.action_space.shape:
            raise ValueError(f"action must have shape {self.action_space.shape}, got {action.shape}; components: {list(self.action_labels)}")
        if not np.isfinite(action).all() or np.abs(action).max(initial=0.0) > 1.0 + 1e-6:
            raise ValueError(f"action components must be finite and in [-1, 1], got {action.tolist()}")
        try:
            self.world.advance(action)
        except Exception:
            self._needs_reset = True  # the state is unusable: the error says why, reset() starts over
            raise
        truncated = self.world.frame >= self.scene.n_frames
        self._needs_reset = truncated
        snapshot = self.world.snapshot()
        return self._observe(snapshot), 0.0, False, truncated, self._info(snapshot)

    def render(self):
        self._check_open()
        if self.render_mode != "rgb_array":
            return None
        if self._frame_obs is None:
            raise RuntimeError("call env.reset() before env.render()")
        if self.render_camera in self._frame_obs["rgb"]:
            return self._frame_obs["rgb"][self.render_camera]
        views = self.renderer.render(self.world.snapshot(), self._cameras((self.render_camera,)), ("rgb",))
        return views["rgb"][self.render_camera]

    # ------------------------------------------------------------------ state for counterfactuals
    def get_state(self) -> dict:
        """Checkpoint the simulation (frame and particle state) for a counterfactual branch."""
        return self.world.get_state()

    def set_state(self, state: dict) -> None:
        """Restore `get_state`; stepping on reproduces the original trajectory bit for bit on the CPU."""
        self.world.set_state(state)
        self._needs_reset = self.world.frame >= self.scene.n_frames

    # ------------------------------------------------------------------ helpers
    def _cameras(self, names: Sequence[str]):
        frame = min(self.world.frame, self.scene.n_frames - 1)
        rig = self.scene.camera_rig.cameras_at(frame, self.scene.n_frames, self.width, self.height)
        return {name: rig[name] for name in names}

    def _observe(self, snapshot) -> dict:
        wanted = set(self.observation_kinds)
        if self.render_mode == "rgb_array":
            wanted.add("rgb")
        if self.point_tracks is not None:
            wanted.add("depth")  # visibility is decided against the rendered depth
            if "smoke" in self.base_scene.solvers:
                wanted.add("surface_depth")  # smoke tracers: occluded by opaque surfaces only, dimmed by the smoke
        names = tuple(dict.fromkeys(self.camera_names + ((self.render_camera,) if self.render_mode else ())))
        views = self.renderer.render(snapshot, self._cameras(names), tuple(wanted))
        self._frame_obs = views
        return {kind: {cam: views[kind][cam] for cam in self.camera_names} for kind in self.observation_kinds}

    def _info(self, snap) -> dict:
        frame = self.world.frame
        return {
            "frame": frame,
            "time_s": frame * self.scene.frame_dt_s,
            "positions": snap.positions_m,
            "velocities": snap.velocities_m_s,
            "body_id": snap.body_id.copy(),  # fresh arrays: users keep infos across steps
            "material_id": snap.material_id.copy(),
            "body_names": self.body_names,
            "material_names": self.material_names,
            "parameters": self.scene.parameters(),
            "cameras": {name: cam.as_dict() for name, cam in self._cameras(self.scene.camera_rig.camera_names).items()},
            "telemetry": self.world.telemetry(),
            "quality": copy.deepcopy(self.quality_info),
            "point_kind": snap.kinds.copy(),
            **({"alive": snap.alive.copy()} if snap.alive is not None else {}),
            "rigid_poses": snap.rigid_poses.copy(),
            "rigid_body_ids": snap.rigid_body_ids.copy(),
            "meshes": {
                self.body_names[m.body_id]: {
                    "triangles": m.triangles.copy(),
                    "point_rows": m.point_rows,
                    "vertices_body_m": None if m.vertices_body_m is None else m.vertices_body_m.copy(),
                }
                for m in snap.meshes
            },
            **({"tracks": self._tracks(snap)} if self.point_tracks is not None else {}),
            **({"volumes": self._volumes(snap)} if self.volumes else {}),
        }

    def _volumes(self, snap) -> dict:
        """Each smoke body's density grid, copied (users keep infos across steps)."""
        return {
            self.body_names[v.body_id]: {"density": np.array(v.density, np.float32), "origin_m": np.array(v.origin_m, np.float64),
                                         "cell_m": float(v.cell_m)}
            for v in snap.volumes
        }

    def _tracks(self, snap) -> dict:
        """Each camera's query set projected, with visibility against this frame's depth image."""
        spacing = self.world.family("flip").solver.model.spacing_m if "flip" in self.base_scene.solvers else None
        tolerance = tolerances(snap.kinds, snap.radius_m, spacing)
        out = {}
        for name, camera in self._cameras(self.camera_names).items():
            ids = self._track_ids[name]
            alive = np.ones(len(ids), bool) if snap.alive is None else snap.alive[ids]
            points = snap.positions_m[ids]
            tracks = track_points(points, camera, self._frame_obs["depth"][name], tolerance[ids], alive)
            visible = tracks.visible
            smoke = snap.kinds[ids] == POINT_SMOKE_TRACER
            if smoke.any():  # against the opaque surfaces, then through the smoke in front of them
                behind_surfaces = track_points(points[smoke], camera, self._frame_obs["surface_depth"][name],
                                               tolerance[ids][smoke], alive[smoke])
                visible = visible.copy()
                visible[smoke] = smoke_tracer_visibility(
                    behind_surfaces, smoke_transmittance(points[smoke], camera, snap.volumes))
            out[name] = {"ids": ids.copy(), "uv_px": tracks.uv_px, "depth_m": tracks.depth_m, "visible": visible}
        return out


def _point_tracks(value: Any) -> int | str | None:
    """`point_tracks` checked: None, "all" or a positive int (query points per camera)."""
    if value is None or value == "all":
        return value
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"point_tracks must be None, 'all' or a positive number of points per camera, got {value!r}")
    return int(value)


def _names(what: str, value: Any, allowed: Sequence[str]) -> tuple[str, ...]:
    """`value` as a tuple of distinct names from `allowed`; a single string is one name (``"rgb"``)."""
    if isinstance(value, str):
        names: tuple = (value,)
    else:
        try:
            names = tuple(value)
        except TypeError:
            raise ValueError(f"{what} must be a name or a list of names from {list(allowed)}, got {value!r}") from None
    label = "this scene's rig" if what == "cameras" else "the observation kinds"
    if not names:
        raise ValueError(f"{what} must name at least one of {label} {list(allowed)}")
    unknown = sorted({n for n in names if isinstance(n, str)} - set(allowed)) + [n for n in names if not isinstance(n, str)]
    if unknown:
        raise ValueError(f"{what} {unknown} not in {label} {list(allowed)}; {what} must be a subset of it")
    repeated = sorted({n for n in names if names.count(n) > 1})
    if repeated:
        raise ValueError(f"{what} lists {repeated} more than once; give each name once")
    return names
