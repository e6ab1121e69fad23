"""One writer per shard: an exclusive ``flock`` on ``OUT/.<name>.h5.lock`` while a run decides
about a shard and writes it.

The operating system releases the lock when the process ends, however it ends (a SIGKILL, a
crash, a node going down takes the lock with it once the kernel or NFS server notices), so a lock
is never stale; the file only records who holds it (pid, host, since when) for the message a
second run gives. The holder deletes the file before releasing it, and an acquirer checks that the
file it locked is still the one under the name, so two processes never both hold one shard.

``flock`` works on local filesystems and on NFS (Linux emulates it with NFS byte-range locks);
Lustre needs the ``flock`` mount option.
"""

from __future__ import annotations

import fcntl
import json
import os
import socket
import time
from pathlib import Path
from typing import Callable

from labelgen.errors import LabelgenError


def lock_path(shard: Path) -> Path:
    """The lock file of a shard: ``.<name>.lock`` beside it."""
    shard = Path(shard)
    return shard.with_name(f".{shard.name}.lock")


class ShardLocked(LabelgenError):
    """Another process holds the shard's lock."""

    def __init__(self, shard: Path, holder: str):
        self.shard = Path(shard)
        self.holder = holder
        super().__init__(f"{shard}: locked by {holder}")


def describe_holder(path: Path) -> str:
    """"pid N on host H since T" from a lock file, or a plain phrase if it says nothing yet."""
    try:
        info = json.loads(Path(path).read_text())
        return f"pid {int(info['pid'])} on host {info['host']} since {info['since']}"
    except (OSError, ValueError, KeyError, TypeError):
        return "another process"


def is_locked(shard: Path) -> bool:
    """True while some process holds the lock of ``shard`` (e.g. before removing its temp files)."""
    path = lock_path(shard)
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except BlockingIOError:
        return True
    except OSError:
        return False
    finally:
        os.close(fd)
    return False


class ShardLock:
    """``with ShardLock(shard):`` holds the shard's lock; raises :class:`ShardLocked` when another
    process holds it, or with ``wait`` blocks until it is free (``on_wait(holder)`` is called once
    first, to say so)."""

    def __init__(self, shard: Path, wait: bool = False, on_wait: Callable[[str], None] | None = None) -> None:
        self.shard = Path(shard)
        self.path = lock_path(self.shard)
        self.wait = wait
        self.on_wait = on_wait
        self._fd: int | None = None

    def acquire(self) -> None:
        told = False
        while True:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                if not self._try(fd):
                    holder = describe_holder(self.path)
                    if not self.wait:
                        raise ShardLocked(self.shard, holder) from None
                    if not told and self.on_wait is not None:
                        self.on_wait(holder)
                        told = True
                    fcntl.flock(fd, fcntl.LOCK_EX)
                # The holder we waited for deletes the file before it lets go: make sure the file
                # we now hold is still the one under the name, else take the new one.
                try:
                    same = os.stat(self.path).st_ino == os.fstat(fd).st_ino
                except FileNotFoundError:
                    same = False
                if not same:
                    os.close(fd)
                    continue
                info = {
                    "pid": os.getpid(),
                    "host": socket.gethostname(),
                    "since": time.strftime("%Y-%m-%d %H:%M:%S %Z"),
                }
                os.ftruncate(fd, 0)
                os.pwrite(fd, json.dumps(info).encode(), 0)
            except BaseException:
                os.close(fd)
                raise
            self._fd = fd
            return

    @staticmethod
    def _try(fd: int, attempts: int = 4, pause: float = 0.05) -> bool:
        """A non-blocking lock, tried a few times (another run's :func:`is_locked` probe holds
        the lock for an instant)."""
        for attempt in range(attempts):
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                return True
            except BlockingIOError:
                if attempt + 1 < attempts:
                    time.sleep(pause)
        return False

    def release(self) -> None:
        if self._fd is None:
            return
        try:
            self.path.unlink(missing_ok=True)  # while still held: see acquire()
        except OSError:
            pass
        finally:
            os.close(self._fd)  # releases the lock
            self._fd = None

    def __enter__(self) -> "ShardLock":
        self.acquire()
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


def remove_unheld_locks(folder: str | Path) -> list[Path]:
    """Delete the lock files in ``folder`` that no process holds: what a killed run leaves when a
    later run does not take that shard's lock (it skips a current shard). Each is removed the way
    :meth:`ShardLock.release` removes its own, under the lock, so a run waiting on it takes a fresh
    one. Returns the files removed."""
    removed = []
    try:
        entries = sorted(p for p in Path(folder).iterdir() if p.name.startswith(".") and p.name.endswith(".h5.lock"))
    except (FileNotFoundError, NotADirectoryError):
        return removed
    for path in entries:
        try:
            fd = os.open(path, os.O_RDWR)
        except OSError:
            continue  # gone meanwhile, or not ours to touch
        try:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                continue  # held: a live run is writing that shard
            try:
                same = os.stat(path).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if same:
                path.unlink(missing_ok=True)
                removed.append(path)
        finally:
            os.close(fd)
    return removed
