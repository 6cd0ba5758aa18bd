"""Interrupted `physgaia generate`: workers die with their parent, signals stop the run at once,
a second writer never empties a partial file, and resuming re-records damaged episodes."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
from conftest import start_in_own_session

from physgaia_env.data import Episode, generate, validate
from physgaia_env.data.locking import EpisodeLock, EpisodeLockedError, lock_path
from physgaia_env.data.writer import EpisodeHeader, EpisodeWriter, FrameData, partial_path
from physgaia_env.render.camera import Camera

EPISODES = 8  # ~2 s each: far more than a run can finish while the test watches it


def _command(out: Path) -> list[str]:
    return [sys.executable, "-m", "physgaia_env.data.cli", "generate", "JellyParty", "--episodes", str(EPISODES),
            "--frames", "40", "--quality", "draft", "--width", "32", "--height", "36", "--workers", "1", "--quiet",
            "--out", str(out)]


def _start(out: Path) -> subprocess.Popen:
    """The command in its own session, once its worker has finished the first episode."""
    process = start_in_own_session(_command(out))
    deadline = time.monotonic() + 240
    while not list(out.glob("*.h5")) and process.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert process.poll() is None and list(out.glob("*.h5")), process.stdout.read().decode()
    time.sleep(0.3)  # well inside the next episode
    return process


def _alive(pid: int) -> bool:
    """True while `pid` runs (a zombie nobody reaps counts as dead)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return False
    return state not in ("Z", "X")


def _workers(parent: int) -> list[int]:
    """Pool worker processes of `parent` (spawned interpreters, not the resource tracker)."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
            command = (entry / "cmdline").read_bytes()
        except (OSError, ValueError, IndexError):
            continue
        if ppid == parent and b"spawn_main" in command and b"resource_tracker" not in command:
            found.append(int(entry.name))
    return found


def _hidden(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.suffix != ".h5")


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_workers_die_with_a_killed_parent_and_leave_no_damaged_file(tmp_path):
    process = _start(tmp_path)
    workers = _workers(process.pid)
    assert len(workers) == 1, workers
    process.kill()  # SIGKILL to the parent alone: no handler runs there
    process.wait(timeout=30)
    deadline = time.monotonic() + 30
    while any(map(_alive, workers)) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not any(map(_alive, workers)), "the worker outlived its killed parent"
    finished = sorted(tmp_path.glob("*.h5"))
    assert 1 <= len(finished) < EPISODES and all(validate(path).ok for path in finished)
    assert _hidden(tmp_path) == []  # the orphan discarded its partial file and released its lock


WATCHED_CHILD = """
import os, signal, sys, threading, time
from physgaia_env.data import generation
parent = os.getpid()
child = os.fork()
if child == 0:  # no PR_SET_PDEATHSIG here: only the watchdog can notice the parent is gone
    signal.signal(signal.SIGTERM, lambda *args: os._exit(0))
    threading.Thread(target=generation._watch_parent, args=(parent,), daemon=True).start()
    time.sleep(120)
    os._exit(1)
print(child, flush=True)
time.sleep(120)
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_the_watchdog_alone_stops_an_orphan(tmp_path):
    process = subprocess.Popen([sys.executable, "-c", WATCHED_CHILD], stdout=subprocess.PIPE, start_new_session=True)
    child = int(process.stdout.readline())
    assert _alive(child)
    process.kill()
    process.wait(timeout=30)
    deadline = time.monotonic() + 10  # polls every PARENT_POLL_S = 1 s
    while _alive(child) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not _alive(child), "the watchdog did not notice the parent's death"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_to_the_parent_alone_stops_the_run_at_once(tmp_path, signum):
    process = _start(tmp_path)
    workers = _workers(process.pid)
    finished_before = sorted(tmp_path.glob("*.h5"))
    process.send_signal(signum)  # the parent only, not its process group
    output = process.communicate(timeout=60)[0].decode()
    assert process.returncode == 130, output
    assert "Traceback" not in output, output
    assert not any(map(_alive, workers)), "a worker outlived the interrupted run"
    # the episode being recorded was discarded, not finished (it takes about 2 s, the signal came 0.3 s into it)
    assert sorted(tmp_path.glob("*.h5")) == finished_before
    assert all(validate(path).ok for path in finished_before)
    assert _hidden(tmp_path) == []


# ------------------------------------------------------------------------------ the episode lock
def _header() -> EpisodeHeader:
    return EpisodeHeader(scene="Synthetic", source="physgaia_release", seed=None, quality="release", fps_hz=24.0, body_names=("smoke",))


def _frame(t: int) -> FrameData:
    camera = Camera.from_look_at("train_0", (0.0, 1.0, 3.0), (0.0, 0.0, 0.0), 40.0, 8, 6)
    return FrameData(index=t, time_s=t / 24.0, cameras={"train_0": camera}, images={"rgb": {"train_0": np.full((6, 8, 3), t, np.uint8)}},
                     positions=np.full((4, 3), float(t), np.float32), body_id=np.zeros(4, np.int32), material_id=np.full(4, -1, np.int32))


def test_a_second_writer_fails_before_touching_the_first_ones_partial_file(tmp_path):
    path = tmp_path / "episode.h5"
    first = EpisodeWriter(path, _header())
    for t in range(3):
        first.add_frame(_frame(t))
    first._file.flush()
    size = partial_path(path).stat().st_size
    with pytest.raises(EpisodeLockedError, match=f"pid {os.getpid()}.*is writing this episode"):
        EpisodeWriter(path, _header())
    assert partial_path(path).stat().st_size == size  # not emptied
    first.close()
    assert validate(path).ok and len(Episode(path)) == 3
    assert sorted(p.name for p in tmp_path.iterdir()) == ["episode.h5"]  # lock file removed


def test_a_stale_lock_file_of_a_dead_process_does_not_block(tmp_path):
    path = tmp_path / "episode.h5"
    lock_path(path).write_text("999999")  # left by a killed writer: nobody holds the flock
    partial_path(path).write_bytes(b"half an episode")
    with EpisodeWriter(path, _header()) as writer:
        writer.add_frame(_frame(0))
    assert validate(path).ok and not lock_path(path).exists()


def test_the_lock_is_exclusive_and_reusable(tmp_path):
    path = tmp_path / "episode.h5"
    with EpisodeLock(path):
        with pytest.raises(EpisodeLockedError):
            EpisodeLock(path).acquire()
    with EpisodeLock(path) as lock:
        assert lock.held
    assert not lock_path(path).exists()


# ------------------------------------------------------------------------------ resuming
def test_resume_records_a_damaged_complete_episode_again(tmp_path, capsys):
    options = dict(quality="draft", width=32, height=36, frames=3, workers=0, progress=False)
    path, = generate("JellyParty", episodes=1, out=tmp_path, **options)
    original = Episode(path).positions()
    with h5py.File(path, "r+") as f:  # what an orphaned writer left: complete flag, wrong data
        f["particles/positions"][1] = 0.0
    assert not validate(path).ok
    generate("JellyParty", episodes=1, out=tmp_path, **options)
    assert f"{path.name} is damaged, recording it again" in capsys.readouterr().err
    assert validate(path).ok
    np.testing.assert_array_equal(Episode(path).positions(), original)
    stamp = path.stat().st_mtime_ns
    generate("JellyParty", episodes=1, out=tmp_path, **options)  # now intact: skipped
    assert path.stat().st_mtime_ns == stamp and "damaged" not in capsys.readouterr().err


def test_resume_verifies_existing_files_in_parallel_processes(tmp_path, capsys):
    from physgaia_env.data.generation import finished, plan

    paths = generate("JellyParty", episodes=3, out=tmp_path, quality="draft", width=16, height=18, frames=2, workers=0,
                     progress=False, cameras=["train_0"])
    with h5py.File(paths[1], "r+") as f:
        f["frames/time_s"][1] = 9.0
    tasks = plan("JellyParty", episodes=3, seed=0, quality="draft", out=tmp_path, width=16, height=18, cameras=["train_0"],
                 observations=("rgb",), frames=2, policy="zero")
    assert finished(tasks, 2) == {str(paths[0]), str(paths[2])} == finished(tasks, 0)
    assert capsys.readouterr().err.count(f"{paths[1].name} is damaged") == 2


def test_a_stop_signal_inside_a_callback_still_stops_the_worker():
    """A stop signal that lands in a weakref callback (whose exceptions Python only prints) must not be
    lost: the worker exits at once (the parent discards its partial file) instead of recording on."""
    import subprocess
    import sys

    code = (
        "import signal, types, weakref\n"
        "from physgaia_env.data import generation\n"
        "generation._recorder = types.SimpleNamespace(discard=lambda: None)\n"
        "class Thing: pass\n"
        "thing = Thing()\n"
        "ref = weakref.ref(thing, lambda r: generation._stop_worker(signal.SIGTERM, None))\n"
        "del thing\n"
        "print('recording on')\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert done.returncode == 130
    assert "recording on" not in done.stdout and "Traceback" not in done.stderr


def test_a_stop_signal_inside_a_callback_discards_the_episode_being_recorded(tmp_path):
    """The worker that exits from a callback deletes its partial file and lock itself: a parent
    killed outright is not there to do it."""
    code = (
        "import signal, sys, weakref\n"
        "import gymnasium as gym, physgaia_env\n"
        "from physgaia_env.data import generation\n"
        "from physgaia_env.wrappers import RecordEpisode\n"
        "env = gym.make('PhysGaia/JellyParty-v0', quality='draft', width=16, height=18, cameras=['train_0'])\n"
        "recorder = RecordEpisode(env, sys.argv[1], name='episode.h5')\n"
        "recorder.reset(seed=0)\n"
        "print(sorted(p.name for p in recorder.directory.iterdir()), flush=True)\n"
        "generation._recorder = recorder\n"
        "class Thing: pass\n"
        "thing = Thing()\n"
        "ref = weakref.ref(thing, lambda r: generation._stop_worker(signal.SIGTERM, None))\n"
        "del thing\n"
        "print('recording on')\n"
    )
    done = subprocess.run([sys.executable, "-c", code, str(tmp_path)], capture_output=True, text=True, timeout=300)
    assert done.returncode == 130, done.stderr[-2000:]
    assert done.stdout.splitlines()[-1] == "['.episode.h5.lock', '.episode.h5.partial']"  # it was recording
    assert list(tmp_path.iterdir()) == []
