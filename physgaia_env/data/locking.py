"""`EpisodeLock`: one writer per episode file, taken before any file is opened for writing.

Two processes recording the same episode (a rerun of ``physgaia generate`` while workers of
an interrupted run are still alive, two runs sharing an output folder) must not both open the
partial file: HDF5's create mode empties the file before its own locking can refuse, which
damages the other writer's file. The lock is an advisory ``flock`` on ``.<name>.lock`` next to
the episode, taken without waiting: a second writer fails at once with `EpisodeLockedError`
naming the file and the holder's process id. The kernel drops the lock when its holder dies
(even by SIGKILL), so a stale lock file never blocks a later run.

The lock file is removed on release. Removing it while another process may be opening it is
the classic race of lock files; it is closed by checking, after locking, that the locked file
is still the one at the path (same inode), and retrying otherwise. ``flock`` makes this POSIX
only (Linux, macOS), like the rest of the generator's process handling.
"""

from __future__ import annotations

import fcntl
import os
from pathlib import Path


class EpisodeLockedError(RuntimeError):
    """Another process is writing this episode."""


def lock_path(path: Path) -> Path:
    """The lock file of the episode destined for `path`."""
    return path.with_name(f".{path.name}.lock")


class EpisodeLock:
    """Exclusive, non-blocking lock on one episode path: `acquire`, then `release` (or ``with``)."""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self.file = lock_path(self.path)
        self._fd: int | None = None

    def acquire(self) -> "EpisodeLock":
        if self._fd is not None:
            raise RuntimeError(f"{self.file}: lock already held by this object")
        while True:
            fd = os.open(self.file, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "unknown"
                os.close(fd)
                raise EpisodeLockedError(
                    f"{self.path}: another process (pid {holder}) is writing this episode; wait for it to finish or stop it "
                    f"(a stale {self.file.name} left by a dead process does not block)"
                ) from None
            except BaseException:
                os.close(fd)
                raise
            self._fd = fd  # held from here on: an interrupt below is cleaned up by release()
            try:
                try:
                    same = os.fstat(fd).st_ino == os.stat(self.file).st_ino
                except FileNotFoundError:
                    same = False
                if same:
                    os.ftruncate(fd, 0)
                    os.pwrite(fd, str(os.getpid()).encode(), 0)
                    return self
            except BaseException:
                self.release()
                raise
            self._fd = None
            os.close(fd)  # the holder removed the file between our open and flock: lock the new one

    def release(self) -> None:
        """Remove the lock file and unlock (safe to call twice)."""
        if self._fd is None:
            return
        fd, self._fd = self._fd, None
        try:
            self.file.unlink(missing_ok=True)
        finally:
            os.close(fd)

    @property
    def held(self) -> bool:
        return self._fd is not None

    def __enter__(self) -> "EpisodeLock":
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()
