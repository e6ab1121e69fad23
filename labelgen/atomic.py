"""Writing a file so that it appears under its final name only when complete, and what goes
with it: clean failure when the storage is full, temp files of dead runs, and signals.

A file is written as ``.<name>.<pid>.partial`` beside its final name, flushed to disk
(``fsync``), renamed into place (``os.replace``, atomic on one filesystem), and the folder is
fsynced so that the rename survives a power loss. Whatever goes wrong, the partial file is
deleted; only a process killed outright (SIGKILL, a node failure) leaves one, and
:func:`remove_stale_partials` removes those at the start of the next run.
"""

from __future__ import annotations

import errno
import logging
import os
import re
import signal
import sys
import threading
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Iterable, Iterator

from labelgen.errors import ConfigError

log = logging.getLogger("labelgen")

#: errno values meaning "the output storage cannot take more": what a user sees for each.
STORAGE_ERRNOS = {
    errno.ENOSPC: "disk full",
    errno.EFBIG: "file size limit reached",
    errno.EDQUOT: "disk quota exceeded",
}
_PARTIAL = re.compile(r"^\.(?P<name>.+)\.(?P<pid>[0-9]+)\.partial$")
_ERRNO_IN_TEXT = re.compile(r"errno = ([0-9]+)")  # how HDF5 reports the OS error inside its message


def partial_path(path: Path, pid: int | None = None) -> Path:
    """The temporary name a file is written under by process ``pid`` (default: this one):
    ``.<name>.<pid>.partial`` beside it."""
    return path.with_name(f".{path.name}.{os.getpid() if pid is None else pid}.partial")


class StorageError(OSError):
    """The output storage is full or a size limit was reached (ENOSPC, EFBIG, EDQUOT).

    An ``OSError`` (with ``errno`` and ``filename`` set), not a ``LabelgenError``: a run stops
    at the first one instead of failing every remaining sequence the same way. ``str()`` is the
    one line shown to the user.
    """

    def __init__(self, code: int, path: str | Path, message: str) -> None:
        super().__init__(code, os.strerror(code), str(path))
        self.message = message

    def __str__(self) -> str:
        return self.message

    def __reduce__(self):
        return (type(self), (self.errno, self.filename, self.message))


def storage_errno(exc: BaseException) -> int | None:
    """The errno of ``exc`` if it means the storage is full or a size limit was reached.

    h5py sets ``errno`` on most of its ``OSError``s, but some failures (closing a file whose
    metadata cannot be flushed) arrive as ``RuntimeError`` with the OS error only in the text.
    """
    code = getattr(exc, "errno", None)
    if code in STORAGE_ERRNOS:
        return code
    if isinstance(exc, (OSError, RuntimeError)):
        for match in _ERRNO_IN_TEXT.finditer(str(exc)):
            if int(match.group(1)) in STORAGE_ERRNOS:
                return int(match.group(1))
    return None


def storage_message(code: int, path: str | Path, what: str = "cannot write") -> str:
    """``<path>: <what>: disk full (No space left on device, 0 B free)``: one line."""
    reason = os.strerror(code)
    if code == errno.EFBIG:
        import resource

        limit = resource.getrlimit(resource.RLIMIT_FSIZE)[0]
        if limit != resource.RLIM_INFINITY:
            reason += f": this process may write files of at most {_size(limit)} (`ulimit -f`)"
        else:
            reason += ": larger than the filesystem's largest file"
    elif code == errno.ENOSPC:
        try:
            import shutil

            reason += f", {_size(shutil.disk_usage(Path(path).parent).free)} free"
        except OSError:
            pass
    return f"{path}: {what}: {STORAGE_ERRNOS[code]} ({reason})"


def _size(n: int) -> str:
    for unit in ("B", "KB", "MB", "GB"):
        if n < 1000 or unit == "GB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1000
    return f"{n} B"  # pragma: no cover


def fsync_file(path: str | Path) -> None:
    """Flush a file's data to the storage device (the page cache alone does not survive a crash)."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def fsync_dir(folder: str | Path) -> None:
    """Make a rename in ``folder`` durable. Best effort: some filesystems cannot fsync a folder."""
    try:
        fd = os.open(folder, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError as exc:
        log.debug("cannot open %s to fsync it: %s", folder, exc)
        return
    try:
        os.fsync(fd)
    except OSError as exc:
        log.debug("cannot fsync folder %s: %s", folder, exc)
    finally:
        os.close(fd)


@contextmanager
def atomic_write(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path to write; on success fsync it, rename it to ``path`` and fsync the
    folder; on error (or an interrupt) delete it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = partial_path(path)
    track_partial(partial)
    try:
        yield partial
        fsync_file(partial)
        os.replace(partial, path)
        fsync_dir(path.parent)
    finally:
        with signals_deferred():
            try:
                partial.unlink(missing_ok=True)
            except OSError as exc:
                log.warning("cannot remove the temp file %s: %s", partial, exc)
            untrack_partial(partial)


# -- this process's temp files -----------------------------------------------------------------

#: The temp files this process is writing. A stop signal can arrive where no context manager
#: has taken charge of one yet (inside a writer's constructor, or between it and ``__enter__``):
#: :func:`remove_own_partials` deletes what is left of them on the way out.
_own_partials: set[Path] = set()
_own_lock = threading.Lock()


def check_output_file(path: Path, option: str, suffix: str) -> None:
    """A ConfigError, before any work, unless ``path`` can be written as a ``suffix`` file: it must end
    in ``suffix`` (whose format it will hold) and not be a folder; its folder is created if needed
    and must be writable."""
    path = Path(path)
    if path.suffix.lower() != suffix:
        raise ConfigError(f"{option} {path}: the file is written as {suffix[1:].upper()}; give a name ending in {suffix}")
    if path.is_dir():
        raise ConfigError(f"{option} {path}: is a folder, not a file")
    folder = path.parent
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"{option} {path}: cannot create its folder {folder}: {exc.strerror or exc}") from None
    if not os.access(folder, os.W_OK | os.X_OK):
        raise ConfigError(f"{option} {path}: cannot write in its folder {folder}")


def track_partial(path: Path) -> None:
    """Note that this process is about to create the temp file ``path``."""
    with _own_lock:
        _own_partials.add(Path(path))


def untrack_partial(path: Path) -> None:
    """``path`` was renamed into place or deleted."""
    with _own_lock:
        _own_partials.discard(Path(path))


def remove_own_partials() -> list[Path]:
    """Delete every temp file of this process still on disk (an interrupted run on its way out);
    returns those removed."""
    with _own_lock:
        paths = sorted(_own_partials)
        _own_partials.clear()
    removed = []
    for path in paths:
        try:
            if path.exists():
                path.unlink()
                removed.append(path)
        except OSError as exc:
            log.warning("cannot remove the temp file %s: %s", path, exc)
    return removed


# -- temp files of dead runs -------------------------------------------------------------------


def _pid_alive(pid: int) -> bool:
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # alive, another user's
    except (OverflowError, OSError):
        return False
    return True


def _held_elsewhere(partial: Path, name: str) -> bool:
    """True if a run holds the lock of the shard this temp file belongs to (``labelgen.lock``):
    a live run on another host, whose pid means nothing here, on a shared filesystem."""
    try:
        from labelgen.lock import is_locked
    except ImportError:  # pragma: no cover - labelgen.lock ships with labelgen
        return False
    return is_locked(partial.with_name(name))


def _stale_partials(folder: Path) -> Iterator[Path]:
    try:
        entries = sorted(folder.iterdir())
    except (FileNotFoundError, NotADirectoryError):
        return
    for entry in entries:
        match = _PARTIAL.match(entry.name)
        if match is None or entry.is_symlink() or not entry.is_file():
            continue
        pid = int(match.group("pid"))
        if pid == os.getpid() or _pid_alive(pid) or _held_elsewhere(entry, match.group("name")):
            continue
        yield entry


def remove_stale_partials(folder: str | Path) -> list[Path]:
    """Delete the temp files ``.<name>.<pid>.partial`` in ``folder`` left by dead runs.

    A temp file is a dead run's when its pid is not alive on this host and no run holds the
    lock of its shard (``labelgen.lock``: a run on another host sharing the folder keeps its
    files). Returns the files removed; a missing folder has none.
    """
    removed = []
    for entry in _stale_partials(Path(folder)):
        try:
            entry.unlink()
        except FileNotFoundError:
            continue  # another run cleaned it up first
        except OSError as exc:
            log.warning("cannot remove %s, a temp file of a dead run: %s", entry, exc)
            continue
        removed.append(entry)
    return removed


def clean_up_dead_runs(folder: str | Path) -> list[Path]:
    """:func:`remove_stale_partials`, saying what it removed (one log line): call it once at the
    start of a run on its output folder."""
    folder = Path(folder)
    sizes = {}
    for entry in _stale_partials(folder):
        try:
            sizes[entry] = entry.stat().st_size
        except OSError:
            pass
    removed = remove_stale_partials(folder)
    if removed:
        freed = sum(sizes.get(p, 0) for p in removed)
        log.warning(
            "removed %d temp file%s of dead runs in %s (%s): %s", len(removed), "" if len(removed) == 1 else "s",
            folder, _size(freed), ", ".join(p.name for p in removed),
        )
    return removed


# -- signals -----------------------------------------------------------------------------------

#: The signals that stop a run the way Ctrl-C does.
STOP_SIGNALS = tuple(getattr(signal, name) for name in ("SIGINT", "SIGTERM", "SIGHUP") if hasattr(signal, name))


class Interrupted(KeyboardInterrupt):
    """A stop signal (SIGINT, SIGTERM, SIGHUP) turned into an exception, so that every writer on
    the stack deletes its temp file on the way out. The conventional exit status is 128 + signal."""

    def __init__(self, signum: int) -> None:
        self.signum = int(signum)
        super().__init__(f"interrupted by {signal_name(signum)}")

    @property
    def exit_code(self) -> int:
        return 128 + self.signum

    def __reduce__(self):
        return (type(self), (self.signum,))


def signal_name(signum: int) -> str:
    try:
        return signal.Signals(signum).name
    except ValueError:
        return f"signal {signum}"


_deferring = 0
_pending: int | None = None


_in_unraisable_hook = False  # _on_unraisable is running (a signal then waits for its redelivery)
_raised = 0  # Interrupted exceptions the handler has raised


def _on_signal(signum: int, frame) -> None:
    global _pending, _raised
    if _deferring:
        if _pending is None:
            _pending = signum
        return
    if _in_unraisable_hook:  # an exception raised here would be ignored too: the hook delivers it again
        return
    _raised += 1
    raise Interrupted(signum)


def _on_unraisable(unraisable: "sys.UnraisableHookArgs") -> None:
    """Python runs a signal handler wherever the main thread is, and that may be a weakref callback
    or a ``__del__`` (an object freed mid-run), where an exception cannot propagate: Python
    reports it as "Exception ignored" and goes on, and the stop signal would be lost. Deliver it
    again instead, a moment later, from a helper thread (:func:`_deliver_again`)."""
    global _in_unraisable_hook
    exc = unraisable.exc_value
    if not isinstance(exc, Interrupted):
        _previous_unraisablehook(unraisable)
        return
    _in_unraisable_hook = True
    try:
        thread = threading.Thread(
            target=_deliver_again, args=(exc.signum, _raised), name="labelgen-signal", daemon=True,
        )
        thread.start()
    finally:
        _in_unraisable_hook = False


def _deliver_again(signum: int, raised_before: int, attempts: int = 50) -> None:
    """Run the main thread's handler for ``signum`` again (``_thread.interrupt_main``: as if the
    signal came; nothing if the handler is no longer Python's) until it has raised once more:
    each try may land where Python ignores exceptions again (then the hook starts another)."""
    import _thread

    for attempt in range(attempts):
        time.sleep(0.001 * (attempt + 1))
        if _raised > raised_before:
            return
        _thread.interrupt_main(signum)


_previous_unraisablehook = sys.unraisablehook


@contextmanager
def signals_deferred() -> Iterator[None]:
    """Hold back the signals :func:`stop_signals_interrupt` handles while a temp file is being
    removed, so that a second Ctrl-C cannot leave it behind; a signal that came meanwhile is
    raised afterwards (unless an exception is already on its way out)."""
    global _deferring, _pending
    if threading.current_thread() is not threading.main_thread():  # handlers run in the main thread only
        yield
        return
    _deferring += 1
    try:
        yield
    finally:
        _deferring -= 1
        if not _deferring and _pending is not None:
            signum, _pending = _pending, None
            if sys.exc_info()[1] is None:
                raise Interrupted(signum)


@contextmanager
def stop_signals_interrupt(signums: Iterable[int] = STOP_SIGNALS) -> Iterator[None]:
    """While active, SIGINT, SIGTERM and SIGHUP raise :class:`Interrupted` (a KeyboardInterrupt)
    in the main thread. A signal that was ignored when the process started (``nohup``, a
    background job) stays ignored. One whose exception Python had to ignore (it came while a
    destructor or weakref callback ran) is delivered again (:func:`_on_unraisable`). Outside the
    main thread it does nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    global _previous_unraisablehook
    previous = {}
    for signum in signums:
        current = signal.getsignal(signum)
        if current == signal.SIG_IGN or current is None:
            continue
        previous[signum] = signal.signal(signum, _on_signal)
    hook, _previous_unraisablehook = sys.unraisablehook, sys.unraisablehook
    sys.unraisablehook = _on_unraisable
    try:
        yield
    except KeyboardInterrupt:
        with signals_deferred():
            remove_own_partials()
        raise
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
        sys.unraisablehook = hook
