"""The ``physgaia`` command line: list the registered scenes, run one and save what it sees.

::

    physgaia list
    physgaia run JellyParty --frames 48 --out out/jelly --quality draft --width 160 --height 180
    physgaia run PhysGaia/Cow-v0 --frames 24 --out out/cow --cameras train_0 test_1 \\
        --params '{"cow": {"youngs_modulus_pa": 8e4}}'

``run`` writes, under ``--out``: ``<camera>/frame_0000.png`` ... per selected camera (frame 0
is the state after reset, each later frame one env step with the zero action),
``preview.mp4`` (all cameras side by side, 24 fps) and ``trajectories.npz`` (particle
positions and the camera poses of every frame, see `run_scene`). Every file is written under a
temporary name in its folder and renamed when complete, so an interrupted run leaves no half
file behind.

Exit codes: 0 success, 1 the simulation failed (`physgaia_env.world.SimulationError`),
2 invalid arguments (unknown scene or camera, bad ``--params``, ``--frames`` out of range),
130 interrupted.

Subcommands come from the modules in `SUBCOMMAND_MODULES`: each has
``add_subcommands(subparsers)``, which adds its parsers and sets ``func`` (``args -> exit
code``) with ``set_defaults``. Such a module must import nothing heavy at import time (Taichi
is imported only when an env is made), so that ``physgaia list`` and ``--help`` stay instant.
A command reports a user mistake by raising `UsageError`.
"""

from __future__ import annotations

import argparse
import ast
import importlib
import importlib.util
import io
import json
import os
import sys
from pathlib import Path
from typing import Sequence

import gymnasium as gym
import imageio.v3 as iio
import imageio_ffmpeg
import numpy as np
from tqdm import tqdm

from .atomic import write_atomic
from .scenes import SCENES

#: Modules whose ``add_subcommands(subparsers)`` contributes subcommands, in help order.
SUBCOMMAND_MODULES: tuple[str, ...] = ("physgaia_env.cli", "physgaia_env.data.cli", "physgaia_env.tasks.cli",
                                         "physgaia_env.tradeoff", "physgaia_env.allocation")
QUALITIES = ("draft", "default", "reference")
PREVIEW_FPS = 24


class UsageError(Exception):
    """A user mistake on the command line: reported in one line, exit code 2."""


# ---------------------------------------------------------------------------- entry point
def main(argv: Sequence[str] | None = None) -> int:
    """Parse `argv` (default ``sys.argv[1:]``), run the chosen subcommand, return its exit code."""
    return dispatch(build_parser().parse_args(argv), "physgaia")


def dispatch(args: argparse.Namespace, prog: str) -> int:
    """Run a parsed subcommand: user mistakes exit 2 in one line, Ctrl-C exits 130."""
    try:
        return args.func(args)
    except UsageError as error:
        print(f"{prog} {args.command}: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{prog} {args.command}: interrupted", file=sys.stderr)
        return 130


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="physgaia", description="Live PhysGaia scenes: list them, run one and save what it sees.")
    subparsers = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module in SUBCOMMAND_MODULES:
        importlib.import_module(module).add_subcommands(subparsers)
    return parser


def add_subcommands(subparsers) -> None:
    """This module's commands: ``list`` and ``run``."""
    listing = subparsers.add_parser("list", help="table of the registered scenes", description="Table of the registered scenes.")
    listing.set_defaults(func=list_scenes)

    run = subparsers.add_parser(
        "run",
        help="run a scene and write frames, a preview video and particle trajectories",
        description="Step a scene with the zero action and write DIR/<camera>/frame_XXXX.png, "
        "DIR/preview.mp4 and DIR/trajectories.npz.",
    )
    run.add_argument("scene", help="scene name (JellyParty) or env id (PhysGaia/JellyParty-v0); see `physgaia list`")
    run.add_argument("--frames", type=int, required=True, metavar="N", help="frames to write, 1 .. the scene's frame count; frame 0 is the state after reset")
    run.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder (created if missing)")
    run.add_argument("--quality", choices=QUALITIES, default="default", help="simulation preset (default: %(default)s)")
    run.add_argument("--seed", type=int, default=0, help="particle sampling seed (default: %(default)s)")
    run.add_argument("--width", type=int, help="image width in pixels (default: PhysGaia's 640)")
    run.add_argument("--height", type=int, help="image height in pixels (default: PhysGaia's 720)")
    run.add_argument("--cameras", nargs="+", metavar="CAMERA", help="cameras to render (default: the whole rig)")
    run.add_argument("--params", metavar="JSON", help='material parameter overrides as JSON: \'{"jelly": {"youngs_modulus_pa": 2e5}}\'')
    run.set_defaults(func=run_command)


# ---------------------------------------------------------------------------- list
def list_scenes(args: argparse.Namespace) -> int:
    """Print one row per registered env id; reads the SCENES table and module docstrings only."""
    header = ("id", "materials", "solvers", "coverage", "release", "description")
    rows = [
        (
            f"PhysGaia/{name}-v0",
            ",".join(entry.materials),
            ",".join(entry.solvers),
            entry.coverage,
            entry.release_name,
            scene_summary(entry.module),
        )
        for name, entry in SCENES.items()
    ]
    widths = [max(len(row[i]) for row in (header, *rows)) for i in range(len(header) - 1)]
    for row in (header, *rows):
        print("  ".join(cell.ljust(width) for cell, width in zip(row, widths)) + "  " + row[-1])
    return 0


def scene_summary(module: str) -> str:
    """First docstring line of a scene module, read from its source without importing it (no Taichi)."""
    source = Path(importlib.util.find_spec(module).origin).read_text(encoding="utf-8")
    docstring = ast.get_docstring(ast.parse(source)) or ""
    return docstring.strip().splitlines()[0] if docstring.strip() else ""


# ---------------------------------------------------------------------------- run
def run_command(args: argparse.Namespace) -> int:
    """``physgaia run``: validate the arguments, build the env, write the outputs."""
    from .world import SimulationError  # imports the solvers (Taichi): only when running

    name = resolve_scene(args.scene)
    params = parse_params(args.params)
    if args.out.exists() and not args.out.is_dir():
        raise UsageError(f"--out {str(args.out)!r} exists and is not a folder")
    env = make_env(name, args, params)
    n_frames = env.unwrapped.scene.n_frames
    if not 1 <= args.frames <= n_frames:
        raise UsageError(f"--frames must be in [1, {n_frames}] for {name} ({n_frames} frames in an episode), got {args.frames}")
    try:
        run_scene(env, args.frames, args.out, args.seed, params)
    except SimulationError as error:
        print(
            f"physgaia run: simulation failed: {error} (the PNGs of the frames before it are in {args.out}; "
            "no preview.mp4 or trajectories.npz was written)",
            file=sys.stderr,
        )
        return 1
    finally:
        env.close()
    print(f"wrote {args.frames} frames of {name} for cameras {list(env.unwrapped.camera_names)} to {args.out}", file=sys.stderr)
    return 0


def resolve_scene(text: str) -> str:
    """Scene name from ``JellyParty`` or ``PhysGaia/JellyParty-v0``; UsageError listing the choices."""
    name = text.removeprefix("PhysGaia/").removesuffix("-v0")
    if name not in SCENES:
        choices = ", ".join(sorted(SCENES))
        raise UsageError(f"unknown scene {text!r}; choose one of {choices} (or the env id PhysGaia/<Scene>-v0)")
    return name


def parse_params(text: str | None) -> dict | None:
    """``--params`` as ``{material: {parameter: number}}``; the env checks names and ranges."""
    if text is None:
        return None
    try:
        params = json.loads(text)
    except json.JSONDecodeError as error:
        raise UsageError(f"--params is not valid JSON ({error}); expected e.g. '{{\"jelly\": {{\"youngs_modulus_pa\": 2e5}}}}'") from None
    if not isinstance(params, dict) or not all(isinstance(v, dict) for v in params.values()):
        raise UsageError(f"--params must be a JSON object of objects {{material: {{parameter: value}}}}, got {text!r}")
    return params


def make_env(name: str, args: argparse.Namespace, params: dict | None):
    """The env for ``run``; its argument checks (cameras, size, params) become UsageErrors.

    `params` given here are validated up front; `run_scene` applies them through
    ``reset(options={"params": ...})``, the env's per-episode override.
    """
    size = {key: value for key, value in (("width", args.width), ("height", args.height)) if value is not None}
    try:
        return gym.make(f"PhysGaia/{name}-v0", quality=args.quality, cameras=args.cameras, params=params, **size)
    except ValueError as error:  # includes ParameterError: unknown material / parameter, out of range
        raise UsageError(str(error)) from None


def run_scene(env, frames: int, out: Path, seed: int, params: dict | None = None) -> None:
    """Reset with `seed` and `params`, step `frames - 1` times with the zero action, write every output.

    ``trajectories.npz`` holds ``positions`` float32 (T, N, 3) and ``time_s`` (T,),
    ``body_id`` / ``material_id`` (N,) int32 indexing ``body_names`` / ``material_names``,
    ``fps``, ``parameters`` (JSON string), ``camera_names`` (C,) and per frame and camera
    ``intrinsics`` (T, C, 3, 3), ``world_to_camera`` (T, C, 4, 4) in OpenCV axes and
    ``camera_to_world_opengl`` (T, C, 4, 4), plus ``scene``, ``quality``, ``seed``, ``width``,
    ``height``. The PNGs and the video are written frame by frame as the run goes.
    """
    base = env.unwrapped
    cameras = base.camera_names
    out.mkdir(parents=True, exist_ok=True)
    for camera in cameras:
        (out / camera).mkdir(exist_ok=True)
    zero = np.zeros(env.action_space.shape, np.float32)
    record = TrajectoryRecorder(frames, cameras)
    with PreviewWriter(out / "preview.mp4", tile_size(base.width, base.height, len(cameras))) as preview:
        obs, info = env.reset(seed=seed, options={"params": params})
        for frame in tqdm(range(frames), desc=base.scene.name, unit="frame", file=sys.stderr):
            if frame > 0:
                obs, _, _, _, info = env.step(zero)
            for camera in cameras:
                write_atomic(out / camera / f"frame_{frame:04d}.png", png_bytes(obs["rgb"][camera]))
            preview.append(np.concatenate([obs["rgb"][camera] for camera in cameras], axis=1))
            record.add(frame, info)
    write_atomic(out / "trajectories.npz", record.npz_bytes(base, seed))


class TrajectoryRecorder:
    """Collects positions and camera poses frame by frame into preallocated arrays."""

    def __init__(self, frames: int, cameras: Sequence[str]):
        self.frames, self.cameras = frames, tuple(cameras)
        self.positions: np.ndarray | None = None
        shape = (frames, len(self.cameras))
        self.poses = {
            "intrinsics": np.zeros(shape + (3, 3)),
            "world_to_camera": np.zeros(shape + (4, 4)),
            "camera_to_world_opengl": np.zeros(shape + (4, 4)),
        }
        self.time_s = np.zeros(frames)
        self.static: dict | None = None  # ids, names and parameters: fixed over an episode

    def add(self, frame: int, info: dict) -> None:
        if self.positions is None:
            self.positions = np.zeros((self.frames, *info["positions"].shape), np.float32)
            self.static = {key: info[key] for key in ("body_id", "material_id", "body_names", "material_names", "parameters")}
        self.positions[frame] = info["positions"]
        self.time_s[frame] = info["time_s"]
        for index, camera in enumerate(self.cameras):
            for key, poses in self.poses.items():
                poses[frame, index] = info["cameras"][camera][key]

    def npz_bytes(self, env, seed: int) -> bytes:
        info = self.static
        buffer = io.BytesIO()
        np.savez_compressed(
            buffer,
            positions=self.positions,
            time_s=self.time_s,
            body_id=info["body_id"].astype(np.int32),
            material_id=info["material_id"].astype(np.int32),
            body_names=np.array(info["body_names"]),
            material_names=np.array(info["material_names"]),
            fps=np.float64(env.scene.fps),
            parameters=np.array(json.dumps(info["parameters"])),
            camera_names=np.array(self.cameras),
            scene=np.array(env.scene.name),
            quality=np.array(env.preset.name),
            seed=np.int64(seed),
            width=np.int64(env.width),
            height=np.int64(env.height),
            **self.poses,
        )
        return buffer.getvalue()


def tile_size(width: int, height: int, n_cameras: int) -> tuple[int, int]:
    """(width, height) of the side-by-side preview, rounded up to even numbers for H.264."""
    return width * n_cameras + (width * n_cameras) % 2, height + height % 2


class PreviewWriter:
    """Streams RGB frames into an H.264 MP4 through imageio-ffmpeg, renamed into place on success.

    Frames smaller than `size` (odd widths or heights) are padded at the right / bottom edge.
    """

    def __init__(self, path: Path, size: tuple[int, int]):
        self.path, self.size = path, size
        self.partial = path.with_name(f".{path.name}.partial")
        self.writer = None

    def __enter__(self) -> "PreviewWriter":
        self.writer = imageio_ffmpeg.write_frames(
            str(self.partial), self.size, fps=PREVIEW_FPS, macro_block_size=1, output_params=["-f", "mp4"]
        )
        self.writer.send(None)  # start ffmpeg
        return self

    def append(self, image: np.ndarray) -> None:
        width, height = self.size
        padded = np.pad(image, ((0, height - image.shape[0]), (0, width - image.shape[1]), (0, 0)), mode="edge")
        self.writer.send(np.ascontiguousarray(padded))

    def __exit__(self, kind, error, traceback) -> None:
        try:
            self.writer.close()
            if kind is None:
                os.replace(self.partial, self.path)
        finally:
            self.partial.unlink(missing_ok=True)


def png_bytes(image: np.ndarray) -> bytes:
    return iio.imwrite("<bytes>", image, extension=".png")


if __name__ == "__main__":
    # `python -m physgaia_env.cli` runs this file as `__main__`, a second copy of the module: run the
    # package's own, whose UsageError is the class the subcommands raise and `dispatch` catches.
    from physgaia_env.cli import main as package_main

    sys.exit(package_main())
