"""Dataset subcommands of the ``physgaia`` command line: generate, validate, export, import.

::

    physgaia generate JellyParty --episodes 100 --seed 0 --quality draft --out data/jelly
    physgaia generate Cow --episodes 1000 --out /shared/cow --executor ray --observations rgb depth mask
    physgaia validate data/jelly                     # every *.h5 in the folder, or single files
    physgaia export data/jelly/JellyParty_draft_seed000000.h5 release/falling_jelly
    physgaia import PhysGaia/MPM/falling_jelly falling_jelly.h5

`add_subcommands(subparsers)` adds the four parsers to the ``physgaia`` command (each sets
``func``: ``args -> exit code``); ``python -m physgaia_env.data.cli`` runs them on their own.
Exit codes: 0 success, 1 a failed episode, invalid file or failed conversion, 2 invalid
arguments, 130 interrupted. Nothing heavy is imported until a command runs.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Sequence

from ..cli import UsageError, dispatch, resolve_scene

QUALITIES = ("draft", "default", "reference")


def add_subcommands(subparsers) -> None:
    """Add ``generate``, ``validate``, ``export`` and ``import`` to an argparse subparsers object."""
    gen = subparsers.add_parser(
        "generate",
        help="record many episodes to HDF5 in parallel (resumable)",
        description="Record episodes seed, seed+1, ... of a scene to OUT/<Scene>_<quality>_seed<seed>.h5. "
        "Finished episodes are skipped, so rerunning an interrupted command resumes it.",
    )
    gen.add_argument("scene", help="scene name (JellyParty) or env id (PhysGaia/JellyParty-v0)")
    gen.add_argument("--episodes", type=int, required=True, help="number of episodes")
    gen.add_argument("--seed", type=int, default=0, help="seed of the first episode (default: %(default)s)")
    gen.add_argument("--quality", choices=QUALITIES, help="simulation preset (default: default)")
    gen.add_argument("--max-error", type=float, metavar="FRACTION",
                     help="instead of --quality: the cheapest preset whose body error in the stored speed-accuracy study "
                     "is at most this fraction of the scene's extent (physgaia_env.quality)")
    gen.add_argument("--max-seconds-per-frame", type=float, metavar="S",
                     help="instead of --quality: the most accurate preset simulating a frame within S seconds in the study")
    gen.add_argument("--out", type=Path, required=True, help="output folder")
    gen.add_argument("--frames", type=int, help="frames per episode, frame 0 included (default: the whole episode)")
    gen.add_argument("--width", type=int, default=640, help="image width in pixels (default: %(default)s)")
    gen.add_argument("--height", type=int, default=720, help="image height in pixels (default: %(default)s)")
    gen.add_argument("--cameras", nargs="+", metavar="CAMERA", help="cameras to render (default: the whole rig)")
    gen.add_argument("--observations", nargs="+", choices=("rgb", "depth", "mask"), default=["rgb"],
                     help="image kinds to record (default: rgb)")
    gen.add_argument("--policy", choices=("zero", "random"), default="zero",
                     help="actions: zero (the canonical scene) or uniform random from the episode seed (default: %(default)s)")
    gen.add_argument("--split", choices=("train", "val", "test", "ood"),
                     help="record episodes --seed, --seed+1, ... of this parameter-inference split (parameters drawn "
                     "from the scene's prior, see physgaia_env.tasks.inference)")
    gen.add_argument("--volumes", action="store_true",
                     help="also record the smoke density volumes (/volumes, compressed; smoke scenes only, others have none)")
    gen.add_argument("--executor", choices=("process", "ray"), default="process",
                     help='process: local worker processes; ray: a Ray cluster (pip install "physgaia-env[ray]")')
    gen.add_argument("--workers", type=int, help="worker processes (default: min(episodes, CPU count); 0: in this process)")
    gen.add_argument("--quiet", action="store_true", help="no progress bar")
    gen.set_defaults(func=generate_command)

    val = subparsers.add_parser(
        "validate",
        help="check episode files: schema, shapes, NaN, checksums",
        description="Check episode files (or every *.h5 in a folder) against the schema, their shapes, values and checksums.",
    )
    val.add_argument("paths", nargs="+", type=Path, metavar="PATH", help="episode files or folders")
    val.set_defaults(func=validate_command)

    exp = subparsers.add_parser(
        "export",
        help="write an episode as a PhysGaia release scene folder",
        description="Write render/{train,test}/{cam}_{frame:03d}.png, camera_info_*.json, particles/<body>/ and "
        "point_cloud.ply: the layout the PhysGaia 4DGS loaders read.",
    )
    exp.add_argument("episode", type=Path, help="episode file (.h5)")
    exp.add_argument("out", type=Path, help="scene folder to create")
    exp.add_argument("--max-points", type=int, default=100_000, help="points in point_cloud.ply (default: %(default)s)")
    exp.add_argument("--overwrite", action="store_true",
                     help="replace a folder an earlier export wrote (a folder holding other files, or the episode, is refused)")
    exp.set_defaults(func=export_command)

    tap = subparsers.add_parser(
        "export-tapvid",
        help="write an episode's point tracks and videos as a TAP-Vid pickle",
        description="Write {'<episode>/<camera>': {video, points, occluded}} (the TAP-Vid-DAVIS layout) for every camera "
        "of an episode recorded with point_tracks= and RGB.",
    )
    tap.add_argument("episode", type=Path, help="episode file (.h5)")
    tap.add_argument("out", type=Path, help="pickle file to write (.pkl)")
    tap.set_defaults(func=export_tapvid_command)

    imp = subparsers.add_parser(
        "import",
        help="convert a PhysGaia release scene folder into an episode file",
        description="Read a release scene folder (render/, camera_info_*.json, particles/) into the episode format.",
    )
    imp.add_argument("folder", type=Path, help="release scene folder, e.g. PhysGaia/MPM/cow")
    imp.add_argument("out", type=Path, help="episode file to write (.h5)")
    imp.add_argument("--scene", help="scene name to store (default: from physgaia_env.json, else the folder name)")
    imp.add_argument("--fps", type=float, help="frame rate in Hz (default: from physgaia_env.json, else 24)")
    imp.set_defaults(func=import_command)


def generate_command(args: argparse.Namespace) -> int:
    from .generation import GenerationError, generate, install_termination_handler

    install_termination_handler()
    if args.workers is not None and args.workers < 0:
        raise UsageError(f"--workers must be >= 0, got {args.workers}")
    budget = {key: value for key, value in (("max_error", args.max_error), ("max_seconds_per_frame", args.max_seconds_per_frame))
              if value is not None}
    if budget and args.quality:
        raise UsageError(f"give --quality or a budget ({', '.join('--' + k.replace('_', '-') for k in budget)}), not both")
    try:
        paths = generate(
            resolve_scene(args.scene), episodes=args.episodes, out=args.out, seed=args.seed,
            quality=budget or args.quality or "default",
            width=args.width, height=args.height, cameras=args.cameras, observations=args.observations,
            frames=args.frames, policy=args.policy, executor=args.executor, workers=args.workers, progress=not args.quiet,
            split=args.split, volumes=args.volumes,
        )
    except GenerationError as error:
        print(f"physgaia generate: {error}", file=sys.stderr)
        return 1
    except ValueError as error:
        raise UsageError(str(error)) from None
    print(f"{len(paths)} episodes in {args.out}", file=sys.stderr)
    return 0


def validate_command(args: argparse.Namespace) -> int:
    from .validation import validate_paths

    reports = validate_paths(args.paths)
    for report in reports:
        print(report.summary())
    return 0 if all(report.ok for report in reports) else 1


def export_command(args: argparse.Namespace) -> int:
    from .episode import EpisodeFormatError
    from .release import ReleaseFormatError, export_release

    try:
        folder = export_release(args.episode, args.out, max_points=args.max_points, overwrite=args.overwrite)
    except (EpisodeFormatError, ReleaseFormatError, OSError) as error:  # OSError: FileExistsError, a full or read-only disk
        print(f"physgaia export: {error}", file=sys.stderr)
        return 1
    print(f"wrote the release folder {folder}", file=sys.stderr)
    return 0


def export_tapvid_command(args: argparse.Namespace) -> int:
    from .episode import EpisodeFormatError
    from .tapvid import export_tapvid

    try:
        path = export_tapvid(args.episode, args.out)
    except (EpisodeFormatError, OSError) as error:
        print(f"physgaia export-tapvid: {error}", file=sys.stderr)
        return 1
    print(f"wrote {path}", file=sys.stderr)
    return 0


def import_command(args: argparse.Namespace) -> int:
    from .locking import EpisodeLockedError
    from .release import ReleaseFormatError, import_release

    try:
        path = import_release(args.folder, args.out, scene=args.scene, fps_hz=args.fps)
    except (ReleaseFormatError, EpisodeLockedError, OSError) as error:
        print(f"physgaia import: {error}", file=sys.stderr)
        return 1
    print(f"wrote {path}", file=sys.stderr)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Run one dataset subcommand without the rest of the ``physgaia`` command."""
    parser = argparse.ArgumentParser(prog="python -m physgaia_env.data.cli", description="PhysGaia-Env dataset commands.")
    add_subcommands(parser.add_subparsers(dest="command", required=True, metavar="COMMAND"))
    return dispatch(parser.parse_args(argv), parser.prog)


if __name__ == "__main__":
    sys.exit(main())
