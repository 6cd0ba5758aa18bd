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

Info (ground truth; arrays are float32 / int32, particles in a fixed canonical order):

- ``positions`` (N, 3) m, ``velocities`` (N, 3) m/s
- ``body_id``, ``material_id`` (N,): indices into ``body_names`` / ``material_names``
- ``parameters``: ``{material: {parameter_with_unit: value}}``
- ``cameras``: ``{cam: {"intrinsics" (3, 3), "world_to_camera" (4, 4) OpenCV axes,
  "camera_to_world_opengl" (4, 4), "fov_y_rad", "width", "height", "convention"}}`` for this frame
- ``telemetry``: substeps, dt_s, max_cfl, kinetic_energy_j, momentum_kg_m_s, mass_kg, ...
- ``frame``, ``time_s``

Reward is always 0: scores live in `physgaia_env.tasks`. The episode truncates after the
scene's duration (``scene.n_frames`` steps). ``reset(seed=s)`` seeds the particle sampling;
``reset(options={"params": {...}})`` overrides physical parameters for that episode, so the
same seed with one parameter changed is a counterfactual run.
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from .quality import QualityPreset, get_preset
from .runtime import ensure_taichi
from .scene import Scene, describe_actions
from .scenes import load_scene

OBSERVATION_KINDS = ("rgb", "depth", "mask")
FULL_WIDTH, FULL_HEIGHT = 640, 720  # PhysGaia's render size (width x height)


class PhysGaiaEnv(gym.Env):
    """A live PhysGaia scene (see module docstring for spaces and info keys)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 24}

    def __init__(
        self,
        scene: str | Scene,
        *,
        quality: str | QualityPreset = "default",
        width: int = FULL_WIDTH,
        height: int = FULL_HEIGHT,
        cameras: Sequence[str] | None = None,
        observations: Sequence[str] = ("rgb",),
        params: Mapping[str, Mapping[str, float]] | None = None,
        config_overrides: Mapping[str, Any] | None = None,
        render_mode: str | None = None,
        render_camera: str | None = None,
        arch: str | None = None,
    ):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        if isinstance(scene, Scene):
            if config_overrides:
                raise ValueError("config_overrides apply to registered scenes; edit your Scene instead")
            base = scene
        else:
            base = load_scene(scene, config_overrides)
        self.preset = get_preset(quality)
        for name, value in (("width", width), ("height", height)):
            if not isinstance(value, (int, np.integer)) or not 8 <= value <= 4096:
                raise ValueError(f"{name} must be an int in [8, 4096], got {value!r}")
        unknown = sorted(set(observations) - set(OBSERVATION_KINDS))
        if unknown or not observations:
            raise ValueError(f"observations must be a non-empty subset of {OBSERVATION_KINDS}, got {tuple(observations)}")
        self.base_scene = base.with_parameters(params)  # make-time params persist across resets
        self.scene = self.base_scene
        self.render_mode = render_mode
        self.width, self.height = int(width), int(height)
        rig_names = base.camera_rig.camera_names
        self.camera_names = tuple(rig_names if cameras is None else cameras)
        bad = sorted(set(self.camera_names) - set(rig_names))
        if bad or not self.camera_names:
            raise ValueError(f"cameras {bad or '[]'} not in this scene's rig {list(rig_names)}")
        self.render_camera = render_camera or self.camera_names[0]
        if self.render_camera not in rig_names:
            raise ValueError(f"render_camera {self.render_camera!r} not in this scene's rig {list(rig_names)}")
        self.observation_kinds = tuple(k for k in OBSERVATION_KINDS if k in observations)
        self.metadata = {**self.metadata, "render_fps": self.scene.fps}

        ensure_taichi(arch)
        from .render.scene_view import SceneRenderer  # taichi-backed: imported after init
        from .world import World

        self.world = World(self.scene, self.preset)
        self.renderer = SceneRenderer(self.scene, self.width, self.height, self.world.n_particles)
        self.body_names = self.renderer.body_names
        self.material_names = tuple(self.world.material_names)
        self.action_labels = tuple(describe_actions(self.scene.actuators))
        self.action_space = spaces.Box(-1.0, 1.0, (self.scene.action_size,), np.float32)
        self.observation_space = self._make_observation_space()
        self._frame_obs: dict | None = None
        self._needs_reset = True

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
        self.scene = self.base_scene.with_parameters(params)
        particle_seed = int(self.np_random.integers(0, 2**31 - 1))
        self.world.reset(self.scene, particle_seed)
        self._needs_reset = False
        snapshot = self.world.snapshot()
        return self._observe(snapshot), self._info(snapshot)

    def step(self, action):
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
        }

