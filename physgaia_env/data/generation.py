"""`generate`: record many episodes of a scene, in parallel, resumably.

Episode ``i`` of a run uses reset seed ``seed + i`` and is written to
``<out>/<Scene>_<quality>_seed<seed+i:06d>.h5`` by `physgaia_env.wrappers.RecordEpisode`, so
every file appears only when complete. Before starting, files that already exist are opened:
an episode recorded with the same settings whose checksums verify is skipped (which makes a
rerun of an interrupted command resume where it stopped), one recorded with other settings is
an error, an unreadable or damaged one is recorded again.

Executors: ``"process"`` runs episodes in a pool of spawned worker processes (``workers=0``
runs them in this process); each episode closes its env, and the next env of the same settings
in that worker takes over its World and renderer (`physgaia_env.env_pool`), so a worker builds
them and Taichi compiles once per worker. ``"ray"`` submits one task per episode to a Ray
cluster (``ray.init()`` joins the cluster named by ``RAY_ADDRESS``, else starts a local one);
the output folder must then be on storage all nodes share. Ray is an optional extra.

Interrupting (Ctrl-C, or SIGINT / SIGTERM to the parent process alone) stops the run at once:
the parent signals every worker, the episodes they were recording are discarded (their partial
files deleted, by the parent if a worker stuck in native code had to be ended hard after
`STOP_GRACE_S`), episodes not yet started are never started, finished files stay, and the same
command resumes. Workers also die with their parent when it is killed outright (SIGKILL, OOM):
on Linux the kernel sends them SIGTERM (``PR_SET_PDEATHSIG``), and on every platform a watchdog
thread notices the parent is gone within `PARENT_POLL_S` seconds. An orphan therefore never
finishes an episode that a rerun may be writing; the episode lock (`physgaia_env.data.locking`)
keeps two writers apart in any case, and resuming checks every finished file's checksums
(`validate`, in parallel processes), recording a damaged one again.
"""

from __future__ import annotations

import contextlib
import ctypes
import json
import multiprocessing
import os
import signal
import sys
import threading
import time
from collections.abc import Mapping
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from .episode import Episode, EpisodeFormatError
from .locking import EpisodeLock, EpisodeLockedError
from .writer import partial_path
from .schema import IMAGE_KINDS
from .validation import validate

EXECUTORS = ("process", "ray")
POLICIES = ("zero", "random")
RAY_MISSING = 'the ray executor needs Ray, an optional dependency: pip install "physgaia-env[ray]"'
PARENT_POLL_S = 1.0  # how often a worker's watchdog checks that its parent is alive
STOP_GRACE_S = 10.0  # how long a stopping worker may take to discard its episode before it is ended hard
PR_SET_PDEATHSIG = 1  # from <linux/prctl.h>


class GenerationError(RuntimeError):
    """Some episodes could not be generated, or the output folder holds conflicting files."""


@dataclass(frozen=True)
class EpisodeTask:
    """One episode to record; everything but `path` is stored in the file as its generator settings."""

    scene: str
    seed: int
    quality: str
    width: int
    height: int
    cameras: tuple[str, ...] | None
    observations: tuple[str, ...]
    frames: int | None  # recorded frames (frame 0 included); None: the whole episode
    policy: str
    path: str
    split: str | None = None  # a parameter-inference split: `params` come from the scene's prior
    params: dict | None = None
    volumes: bool = False  # record the smoke density volumes (schema 1.5, the env's volumes=True)
    quality_budget: str | None = None  # JSON of the budget `quality` was chosen by (`quality.resolve_quality`)

    def settings(self) -> dict:
        settings = asdict(self)
        del settings["path"]
        if self.split is None:  # plain runs keep the settings record they always had
            del settings["split"], settings["params"]
        if not self.volumes:
            del settings["volumes"]
        if self.quality_budget is None:
            del settings["quality_budget"]
        settings["cameras"] = None if self.cameras is None else list(self.cameras)
        settings["observations"] = list(self.observations)
        return settings


def episode_file_name(scene: str, quality: str, seed: int) -> str:
    return f"{scene}_{quality}_seed{seed:06d}.h5"


# ---------------------------------------------------------------------------------- worker side
def _make_env(task: EpisodeTask):
    """An env for the task's scene and render settings. Each episode closes its env, and the next
    one of the same settings takes over its World and renderer (`physgaia_env.env_pool`), so a
    worker builds them once and keeps no env open between episodes."""
    from ..env import PhysGaiaEnv

    quality = task.quality if task.quality_budget is None else json.loads(task.quality_budget)  # info says why
    return PhysGaiaEnv(
        task.scene, quality=quality, width=task.width, height=task.height, cameras=task.cameras, observations=task.observations,
        volumes=task.volumes,
    )


def record_episode(task: EpisodeTask) -> str:
    """Record one episode (in whatever process runs this) and return its path."""
    from ..wrappers.recording import RecordEpisode

    global _recorder
    path = Path(task.path)
    recorder = _recorder = RecordEpisode(_make_env(task), path.parent, name=path.name, metadata={"generator": task.settings()})
    rng = np.random.default_rng(task.seed)
    shape = recorder.action_space.shape
    try:
        recorder.reset(seed=task.seed, options={"params": task.params} if task.params else None)
        steps = recorder.unwrapped.scene.n_frames if task.frames is None else task.frames - 1
        for _ in range(steps):
            action = np.zeros(shape, np.float32) if task.policy == "zero" else rng.uniform(-1.0, 1.0, shape).astype(np.float32)
            recorder.step(action)
        recorder.finish()
    except BaseException:
        recorder.discard()
        raise
    finally:
        _recorder = None
        recorder.close()  # after finish or discard only the env is left to close
    return str(path)


_recorder = None  # the RecordEpisode of the episode being recorded in this process (see _stop_worker)


def _record_in_worker(task: EpisodeTask) -> str:
    """`record_episode` in a pool worker: an interrupt discards the episode and ends the worker.

    A pool worker that merely reported the KeyboardInterrupt would go on with the tasks already
    queued to it; exiting makes the interrupt final (the parent sees a broken pool and stops).
    """
    try:
        return record_episode(task)
    except KeyboardInterrupt:
        os._exit(130)


def _stop_worker(signum, frame):
    """SIGINT / SIGTERM in a pool worker: discard the episode being recorded (via KeyboardInterrupt), or
    exit at once when idle (an exception there would only print a traceback from the pool's queue).

    Only the first signal counts: Ctrl-C reaches a worker directly and again through the parent's
    SIGTERM, and a second KeyboardInterrupt would cut the discarding short (leaving the partial file)."""
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if _recorder is not None:
        sys.unraisablehook = _exit_on_lost_interrupt
        raise KeyboardInterrupt(f"signal {signum}")
    os._exit(130)


def _exit_on_lost_interrupt(unraisable) -> None:
    """The stop signal arrived inside code whose exceptions Python only prints (a weakref or
    finaliser callback): the KeyboardInterrupt would be lost and the worker record on. Exit at
    once instead, once the episode's partial file is discarded: a parent still alive would delete
    it too (`_discard_leftovers`), one killed outright cannot."""
    if isinstance(unraisable.exc_value, KeyboardInterrupt):
        if _recorder is not None:
            with contextlib.suppress(BaseException):
                _recorder.discard()
        os._exit(130)
    sys.__unraisablehook__(unraisable)


def _die_with_parent(parent_pid: int) -> None:
    """Make this process stop when `parent_pid` (its parent) dies, even by SIGKILL."""
    if sys.platform.startswith("linux"):
        try:
            ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, int(signal.SIGTERM))
        except (OSError, AttributeError):
            pass  # no prctl: the watchdog alone does it
    if os.getppid() != parent_pid:  # the parent died before we could ask
        os._exit(130)
    threading.Thread(target=_watch_parent, args=(parent_pid,), name="physgaia-parent-watchdog", daemon=True).start()


def _watch_parent(parent_pid: int) -> None:
    while os.getppid() == parent_pid:
        time.sleep(PARENT_POLL_S)
    os.kill(os.getpid(), signal.SIGTERM)  # the main thread discards its episode and exits
    time.sleep(STOP_GRACE_S)
    os._exit(130)  # it did not (stuck in native code): the partial file stays hidden and is never renamed


def init_worker(parent_pid: int) -> None:
    """Pool worker initializer: signals discard the current episode, and the worker dies with its parent."""
    signal.signal(signal.SIGTERM, _stop_worker)
    signal.signal(signal.SIGINT, _stop_worker)
    _die_with_parent(parent_pid)


def _raise_keyboard_interrupt(signum, frame):
    raise KeyboardInterrupt(f"signal {signum}")


def install_termination_handler() -> None:
    """Treat SIGTERM like Ctrl-C in the command's process, so that schedulers stopping a job leave no partial episode."""
    signal.signal(signal.SIGTERM, _raise_keyboard_interrupt)


# ---------------------------------------------------------------------------------- planning
def plan(scene: str, *, episodes: int, seed: int, quality: str | Mapping, out: str | os.PathLike, width: int, height: int,
         cameras: Sequence[str] | None, observations: Sequence[str], frames: int | None, policy: str,
         split: str | None = None, volumes: bool = False) -> list[EpisodeTask]:
    """The tasks of a run; checks the arguments against the scene (no Taichi needed).

    With a `split`, episode ``i`` is episode ``seed + i`` of that parameter-inference split
    (`physgaia_env.tasks.inference.episode_spec`): its reset seed and parameters come from there.
    `volumes` records the smoke bodies' density volumes too (none in scenes without smoke).
    `quality` is a preset name or a budget (``{"max_error": 0.02}``, `physgaia_env.quality`): a budget
    is resolved here, once, to the preset the files are named by; each episode's file records it.
    """
    from ..quality import resolve_quality
    from ..scenes import load_scene

    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    if policy not in POLICIES:
        raise ValueError(f"policy must be one of {POLICIES}, got {policy!r}")
    scene_spec = load_scene(scene)
    budget = json.dumps(dict(quality), sort_keys=True) if isinstance(quality, Mapping) else None
    quality = resolve_quality(quality, scene_spec)[0].name
    n_frames, rig = scene_spec.n_frames, scene_spec.camera_rig.camera_names
    if frames is not None and not 1 <= frames <= n_frames + 1:
        raise ValueError(f"frames must be in [1, {n_frames + 1}] for {scene} (reset plus {n_frames} steps), got {frames}")
    unknown = sorted(set(cameras or ()) - set(rig))
    if unknown:
        raise ValueError(f"cameras {unknown} are not in {scene}'s rig {list(rig)}")
    kinds = sorted(set(observations) - set(IMAGE_KINDS))
    if kinds or not observations:
        raise ValueError(f"observations must be a non-empty subset of {IMAGE_KINDS}, got {list(observations)}")
    for name, value in (("width", width), ("height", height)):
        if not 8 <= value <= 4096:
            raise ValueError(f"{name} must be in [8, 4096] pixels, got {value}")
    if not isinstance(volumes, (bool, np.bool_)):
        raise ValueError(f"volumes must be True or False (record the smoke density volumes or not), got {volumes!r}")
    observations = tuple(kind for kind in IMAGE_KINDS if kind in observations)  # one spelling per configuration
    out = Path(out)
    if split is not None:
        from ..tasks.inference import episode_spec
    tasks = []
    for i in range(episodes):
        reset_seed, params = seed + i, None
        if split is not None:
            spec = episode_spec(scene, split, seed + i)
            reset_seed, params = spec.seed, spec.params
        tasks.append(EpisodeTask(
            scene, reset_seed, quality, width, height, None if cameras is None else tuple(cameras), observations, frames,
            policy, str(out / episode_file_name(scene, quality, reset_seed)), split, params, bool(volumes), budget,
        ))
    return tasks


def has_same_settings(task: EpisodeTask) -> bool:
    """True if the task's file exists and was recorded with the task's settings; False if it is absent or
    unreadable (reported: it is recorded again); raises `GenerationError` if it holds another configuration."""
    path = Path(task.path)
    if not path.exists():
        return False
    try:
        with Episode(path) as episode:
            recorded = episode.metadata.get("generator")
    except EpisodeFormatError as error:
        print(f"physgaia generate: recording {path.name} again: {error}", file=sys.stderr)
        return False
    if recorded != task.settings():
        raise GenerationError(
            f"{path} was generated with other settings ({recorded}) than this run ({task.settings()}); "
            "use another output folder or delete the file"
        )
    return True


def finished(tasks: Sequence[EpisodeTask], processes: int) -> set[str]:
    """Paths of the tasks already recorded with these settings whose checksums all verify (`validate`).

    Verifying reads each existing file once, in `processes` spawned processes when there are
    several files (0 or 1: in this one). A damaged file is reported and left to be recorded again.
    """
    paths = [task.path for task in tasks if has_same_settings(task)]
    if processes > 1 and len(paths) > 1:
        context = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(min(processes, len(paths)), mp_context=context, initializer=init_worker,
                                 initargs=(os.getpid(),)) as pool:
            reports = list(pool.map(validate, paths))
    else:
        reports = [validate(path) for path in paths]
    for report in reports:
        if not report.ok:
            print(f"physgaia generate: {report.path.name} is damaged, recording it again: " + "; ".join(report.problems),
                  file=sys.stderr)
    return {str(report.path) for report in reports if report.ok}


# ---------------------------------------------------------------------------------- executors
def _run_in_process(tasks, on_done) -> None:
    for task in tasks:
        try:
            record_episode(task)
        except Exception as error:  # a failed episode does not stop the others
            on_done(task, error)
        else:
            on_done(task, None)


def _run_process_pool(tasks, on_done, workers: int) -> None:
    context = multiprocessing.get_context("spawn")  # Taichi's runtime does not survive a fork
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=context, initializer=init_worker, initargs=(os.getpid(),))
    futures = {}
    try:
        futures = {pool.submit(_record_in_worker, task): task for task in tasks}
        for future in as_completed(futures):
            on_done(futures[future], future.exception())
    except BaseException:  # interrupted: stop now, not after the episodes queued to the workers
        _stop_workers(pool)
        for future, task in futures.items():
            if not (future.done() and not future.cancelled() and future.exception() is None):
                _discard_leftovers(Path(task.path))
        raise
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _discard_leftovers(path: Path) -> None:
    """Delete the partial and lock files of an episode whose worker had to be ended hard (it was
    stuck in native code past the grace time). Its lock died with it, so taking the lock proves
    no one else writes the episode; if someone does, their files are left alone."""
    try:
        with EpisodeLock(path):
            partial_path(path).unlink(missing_ok=True)
    except EpisodeLockedError:
        pass


def _stop_workers(pool: ProcessPoolExecutor) -> None:
    """SIGTERM every worker (each discards its episode and exits), then kill those still alive after the grace time."""
    processes = list(pool._processes.values())  # the executor has no public handle on its workers before Python 3.14
    for process in processes:
        if process.is_alive():
            process.terminate()
    deadline = time.monotonic() + STOP_GRACE_S
    for process in processes:
        process.join(max(0.0, deadline - time.monotonic()))
        if process.is_alive():
            process.kill()
            process.join()


def _import_ray():
    try:
        import ray
    except ImportError:
        raise GenerationError(RAY_MISSING) from None
    return ray


def _run_ray(tasks, on_done) -> None:
    ray = _import_ray()
    if not ray.is_initialized():
        ray.init()
    remote = ray.remote(num_cpus=1)(record_episode)
    pending = {remote.remote(task): task for task in tasks}
    try:
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            task = pending.pop(done[0])
            try:
                ray.get(done[0])
            except ray.exceptions.RayError as error:
                on_done(task, error)
            else:
                on_done(task, None)
    finally:
        for ref in pending:
            ray.cancel(ref)  # raises KeyboardInterrupt in the task, which discards its partial file


# ---------------------------------------------------------------------------------- entry point
def generate(
    scene: str,
    *,
    episodes: int,
    out: str | os.PathLike,
    seed: int = 0,
    quality: str | Mapping = "default",
    width: int = 640,
    height: int = 720,
    cameras: Sequence[str] | None = None,
    observations: Sequence[str] = ("rgb",),
    frames: int | None = None,
    policy: str = "zero",
    executor: str = "process",
    workers: int | None = None,
    progress: bool = True,
    split: str | None = None,
    volumes: bool = False,
) -> list[Path]:
    """Record `episodes` episodes of `scene` into `out` and return every episode path, in seed order.

    `policy` "zero" replays the canonical scene; "random" draws actions uniformly in [-1, 1]
    from the episode seed. `workers` (process executor): worker processes, default
    ``min(episodes, cpu count)``; 0 runs in this process. `split` records episodes ``seed`` ..
    ``seed + episodes - 1`` of a parameter-inference split instead (see `plan`). `volumes` also records
    the smoke density volumes (``/volumes``, schema 1.5; compressed, off by default). `quality` may be a
    budget instead of a preset name (see `plan`). Raises `GenerationError` after the
    run if some episodes failed (the others are kept).
    """
    from tqdm import tqdm

    if executor not in EXECUTORS:
        raise ValueError(f"executor must be one of {EXECUTORS}, got {executor!r}")
    if executor == "ray":
        _import_ray()  # fail before any work when the extra is missing
    tasks = plan(scene, episodes=episodes, seed=seed, quality=quality, out=out, width=width, height=height,
                 cameras=cameras, observations=observations, frames=frames, policy=policy, split=split, volumes=volumes)
    done = finished(tasks, (os.cpu_count() or 1) if workers is None or executor == "ray" else workers)
    todo = [task for task in tasks if task.path not in done]
    Path(out).mkdir(parents=True, exist_ok=True)
    failures: list[str] = []
    bar = tqdm(total=len(tasks), initial=len(tasks) - len(todo), desc=scene, unit="episode", disable=not progress, file=sys.stderr)

    def on_done(task: EpisodeTask, error: BaseException | None) -> None:
        if error is not None:
            failures.append(f"seed {task.seed}: {type(error).__name__}: {error}")
            bar.write(f"physgaia generate: episode with seed {task.seed} failed: {error}", file=sys.stderr)
            return
        bar.update(1)

    with bar:
        if todo and executor == "ray":
            _run_ray(todo, on_done)
        elif todo and workers == 0:
            _run_in_process(todo, on_done)
        elif todo:
            _run_process_pool(todo, on_done, workers or min(len(todo), os.cpu_count() or 1))
    if failures:
        raise GenerationError(f"{len(failures)} of {len(tasks)} episodes failed:\n" + "\n".join(failures))
    return [Path(task.path) for task in tasks]
