"""Scale-out: which sequences a job-array task labels (``--shard I/N``), and where the sequences of
a run are labelled (``--executor local|ray``).

**Shards of a job array.** ``--shard I/N`` is 0-based: tasks ``0/N`` .. ``N-1/N`` together label
every sequence exactly once (Slurm: ``--array=0-<N-1>`` and ``--shard
$SLURM_ARRAY_TASK_ID/$SLURM_ARRAY_TASK_COUNT``). The split (:func:`assign_shards`) balances the
frames to label and depends only on each sequence's path relative to ROOT and its frame count:
sequences sorted longest first (ties by path), each to the task with the fewest frames so far
(ties: fewest sequences, then lowest index). Every task discovers the same list, so every task
computes the same split, on any machine. A sequence that cannot be opened has no frame count: it
goes to task ``sha256(path) mod N``, which reports it failed. The tasks must see the same dataset
and options (ROOT, ``--sequences``/``--seqmap``, filters); a sequence added between tasks may move
others, which the shards' locks and freshness make harmless (a shard already written is skipped,
one being written is skipped or waited for), and a rerun of the array labels what is left.

**Ray.** :func:`run_ray` hands sequences, longest first, to Ray actors as they become free: one
actor per GPU (``--device cuda``; ``--gpus-per-worker`` GPUs each) or ``--workers`` CPU actors.
Each actor builds the teachers once from their specs and labels its sequences through
:func:`labelgen.pipeline._label_job`, the code the local executor runs (the shard's lock, the
freshness check under it, the temp file and rename), so the workers write the shards themselves:
ROOT and ``--out`` must be on a filesystem every node sees at the same path. A sequence that fails
(a data error, or its worker dying) is reported in the summary and the others go on; a dead worker
is replaced. Configuration and storage errors stop the run, as they do locally. Frames done are
sent to the driver's progress bar. Ray is an optional extra, imported only here, only when asked.
"""

from __future__ import annotations

import hashlib
import heapq
import logging
import os
import signal
import socket
import threading
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable

from labelgen.errors import ConfigError, LabelgenError

if TYPE_CHECKING:  # pipeline imports this module; workers import pipeline when they start
    from labelgen.pipeline import SequenceResult, _Job, _RunContext

log = logging.getLogger("labelgen")

EXECUTORS = ("local", "ray")
RAY_EXTRA = 'pip install "labelgen[ray]"  (or: pip install "ray[default]>=2.9")'

_SHARD_RULE = (
    "--shard takes I/N with 0 <= I < N (0-based: --shard 0/N .. --shard N-1/N cover every sequence once; "
    "with Slurm, --array=0-<N-1> and --shard $SLURM_ARRAY_TASK_ID/$SLURM_ARRAY_TASK_COUNT)"
)


# -- --shard I/N -------------------------------------------------------------------------------


def check_shard(shard: tuple[int, int], text: str | None = None) -> tuple[int, int]:
    """``shard`` as (index, count) if 0 <= index < count, else a ConfigError stating the rule."""
    shown = text if text is not None else "/".join(str(v) for v in shard) if isinstance(shard, tuple) else repr(shard)
    try:
        index, count = shard
    except (TypeError, ValueError):
        raise ConfigError(f"--shard {shown}: {_SHARD_RULE}") from None
    if isinstance(index, bool) or isinstance(count, bool) or not isinstance(index, int) or not isinstance(count, int):
        raise ConfigError(f"--shard {shown}: {_SHARD_RULE}")
    if count < 1:
        raise ConfigError(f"--shard {shown}: N must be at least 1; {_SHARD_RULE}")
    if not 0 <= index < count:
        raise ConfigError(f"--shard {shown}: I must be 0..{count - 1}; {_SHARD_RULE}")
    return index, count


def parse_shard(text: str) -> tuple[int, int]:
    """``"I/N"`` -> (I, N), checked (:func:`check_shard`)."""
    parts = str(text).strip().split("/")
    if len(parts) != 2:
        raise ConfigError(f"--shard {text}: {_SHARD_RULE}")
    try:
        index, count = (int(p.strip()) for p in parts)
    except ValueError:
        raise ConfigError(f"--shard {text}: {_SHARD_RULE}") from None
    return check_shard((index, count), text)


def shard_key(path: Path, root: Path) -> str:
    """A sequence's key in the split: its folder relative to ROOT, '/'-separated (the folder's
    name when ROOT is the sequence itself)."""
    path, root = Path(path), Path(root)
    try:
        rel = path.relative_to(root).as_posix()
    except ValueError:
        rel = path.name
    return rel if rel not in ("", ".") else path.name


def hash_shard(key: str, count: int) -> int:
    """The task of a sequence that has no frame count: ``sha256(key) mod count``."""
    return int.from_bytes(hashlib.sha256(key.encode("utf-8")).digest()[:8], "big") % count


def assign_shards(items: list[tuple[str, int]], count: int) -> list[int]:
    """The task (0..count-1) of each (key, frames) item: longest first, ties by key, each to the
    task with the fewest frames so far (then the fewest items, then the lowest index).

    Depends only on the items (not their order, nor the machine); keys must be unique.
    """
    if count < 1:
        raise ConfigError(f"--shard: N must be at least 1; {_SHARD_RULE}")
    order = sorted(range(len(items)), key=lambda k: (-int(items[k][1]), items[k][0]))
    heap = [(0, 0, task) for task in range(count)]  # (frames, items, task)
    out = [0] * len(items)
    for k in order:
        frames, n, task = heapq.heappop(heap)
        out[k] = task
        heapq.heappush(heap, (frames + max(int(items[k][1]), 0), n + 1, task))
    return out


# -- --executor ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class RayOptions:
    """``--ray-address`` (None: $RAY_ADDRESS if set, else a new local Ray instance; ``auto``: the
    running cluster), ``--workers`` (actors; default one per GPU, or one per CPU without
    ``--device cuda``) and ``--gpus-per-worker`` (default 1 with ``--device cuda``)."""

    address: str | None = None
    workers: int | None = None
    gpus_per_worker: float | None = None


def import_ray() -> Any:
    """The ``ray`` module, or one ConfigError with the pip command."""
    try:
        import ray
    except ImportError as exc:
        raise ConfigError(f"--executor ray needs Ray, an optional extra ({exc}): {RAY_EXTRA}") from None
    return ray


def check_executor(executor: str, device: str, options: RayOptions) -> None:
    """ConfigErrors for a bad ``--executor`` combination, before anything runs; with ``ray``,
    also imports Ray (a missing Ray is the pip command)."""
    if executor not in EXECUTORS:
        raise ConfigError(f"--executor {executor}: choose from {', '.join(EXECUTORS)}")
    if executor != "ray":
        for name, value in (("--ray-address", options.address), ("--workers", options.workers),
                            ("--gpus-per-worker", options.gpus_per_worker)):
            if value is not None:
                raise ConfigError(f"{name} is not read by --executor {executor}; it needs --executor ray")
        return
    if options.workers is not None and options.workers < 1:
        raise ConfigError(f"--workers {options.workers}: must be at least 1")
    if options.gpus_per_worker is not None:
        if not device.startswith("cuda"):
            raise ConfigError(f"--gpus-per-worker needs --device cuda (got --device {device})")
        if not options.gpus_per_worker > 0:
            raise ConfigError(f"--gpus-per-worker {options.gpus_per_worker}: must be more than 0")
    import_ray()


class _Progress:
    """A Ray actor the workers send frame counts to; the driver takes them for its bar."""

    def __init__(self) -> None:
        self._done: dict[int, int] = {}

    def add(self, job: int, frames: int) -> None:
        self._done[job] = self._done.get(job, 0) + frames

    def take(self) -> dict[int, int]:
        done, self._done = self._done, {}
        return done


class _Reporter:
    """``on_frame`` inside a worker: counts frames, sends them to the driver at most every
    ``every`` seconds, and stops the sequence (KeyboardInterrupt, so its temp file is removed and
    its lock released) once the driver cancelled it."""

    def __init__(self, progress: Any, job: int, every: float = 0.25) -> None:
        import ray

        self._progress, self._job, self._every = progress, job, every
        self._count = 0
        self._sent = time.monotonic()
        self._context = ray.get_runtime_context()

    def __call__(self) -> None:
        self._count += 1
        now = time.monotonic()
        if now - self._sent >= self._every:
            self.flush()
            if self._cancelled():
                raise KeyboardInterrupt("cancelled by the labelgen driver")

    def _cancelled(self) -> bool:
        try:  # Ray >= 2.4x; unknown outside the task's own thread (an engine's writer thread)
            return bool(self._context.is_canceled())
        except Exception:  # noqa: BLE001 - no flag to read: the driver kills the worker after its grace
            return False

    def flush(self) -> None:
        if self._count:
            self._progress.add.remote(self._job, self._count)
            self._count = 0
        self._sent = time.monotonic()


class _Relay(logging.Handler):
    """Keeps the records a worker logs while it works, for the driver to log in its own stream
    (whole and in order, which Ray's forwarding of the workers' stderr does not promise)."""

    def __init__(self) -> None:
        super().__init__()
        self.records: list[tuple[int, str]] = []

    def emit(self, record: logging.LogRecord) -> None:
        try:
            self.records.append((record.levelno, record.getMessage()))
        except Exception:  # noqa: BLE001 - a bad format string must not fail a sequence
            self.handleError(record)


class _Worker:
    """A Ray actor: the teachers, loaded once, and the sequences handed to it. Each call returns
    its value and the labelgen log records it made."""

    def _relayed(self, level: int, call: Any) -> tuple[Any, list[tuple[int, str]]]:
        logger = logging.getLogger("labelgen")
        relay = _Relay()
        logger.handlers[:] = [relay]
        logger.setLevel(level)
        logger.propagate = False
        try:
            return call(), relay.records
        finally:
            logger.handlers[:] = []

    def setup(self, ctx: "_RunContext", log_level: int) -> tuple[str, list[tuple[int, str]]]:
        from labelgen.pipeline import _build_teachers

        self._ctx, self._level = ctx, log_level

        def build() -> str:
            self._teachers = _build_teachers(ctx.config, ctx.device)
            return f"pid {os.getpid()} on {socket.gethostname()}"

        return self._relayed(log_level, build)

    def ping(self) -> int:
        """Answered once the call before it has returned (an actor runs one call at a time)."""
        return os.getpid()

    def label(self, index: int, job: "_Job", progress: Any) -> tuple["SequenceResult", list[tuple[int, str]]]:
        from labelgen.pipeline import _label_job

        reporter = _Reporter(progress, index)

        def work() -> "SequenceResult":
            try:
                return _label_job(self._ctx, job, *self._teachers, on_frame=reporter)
            finally:
                reporter.flush()

        return self._relayed(self._level, work)


def _describe(need: dict[str, float]) -> str:
    return ", ".join(f"{v:g} {k[4:-1].upper()}" for k, v in need.items() if v)


def _fatal_cause(exc: BaseException) -> BaseException | None:
    """The error a worker raised that must stop the run (as it does locally), else None."""
    cause = getattr(exc, "cause", None)
    if isinstance(cause, (LabelgenError, OSError, KeyboardInterrupt)):
        return cause
    return None


def _connect(ray: Any, address: str | None) -> bool:
    """Connect (or start a local instance); True when this call started Ray (and shuts it down)."""
    if ray.is_initialized():
        return False
    address = address or os.environ.get("RAY_ADDRESS") or "local"
    kwargs: dict[str, Any] = {"log_to_driver": True}
    if address == "local":
        kwargs["include_dashboard"] = False
    started = time.perf_counter()
    # Ray's core installs its own SIGTERM handler (a crash report, then abort): put labelgen's
    # back, so that SIGTERM stops a run as Ctrl-C does (the workers' temp files removed, 143).
    handlers = {}
    if threading.current_thread() is threading.main_thread():
        for name in ("SIGINT", "SIGTERM", "SIGHUP"):
            if hasattr(signal, name):
                handlers[getattr(signal, name)] = signal.getsignal(getattr(signal, name))
    try:
        ray.init(address=address, **kwargs)
    except (ConnectionError, RuntimeError, ValueError) as exc:
        raise ConfigError(f"--ray-address {address}: cannot connect to a Ray cluster: {exc}") from None
    except SystemExit as exc:  # Ray's own SIGTERM handler, while it starts: sys.exit(SIGTERM)
        if exc.code not in handlers:
            raise
        from labelgen.atomic import Interrupted

        ray.shutdown()
        raise Interrupted(int(exc.code)) from None
    finally:
        for signum, handler in handlers.items():
            if handler is not None:
                try:
                    signal.signal(signum, handler)
                except (ValueError, OSError):
                    pass
    log.info("ray: %s in %.1fs", "started a local instance" if address == "local" else f"connected to {address}",
             time.perf_counter() - started)
    return True


def _plan_workers(ray: Any, device: str, options: RayOptions, jobs: int) -> tuple[int, dict[str, float]]:
    """(number of actors, resources of each) for this cluster."""
    resources = ray.cluster_resources()
    cpus, gpus = float(resources.get("CPU", 0)), float(resources.get("GPU", 0))
    if device.startswith("cuda"):
        per = float(options.gpus_per_worker or 1.0)
        if gpus < per:
            raise ConfigError(
                f"--device {device}: the Ray cluster has {gpus:g} GPU(s), a worker needs {per:g} (--gpus-per-worker)"
            )
        default = int(gpus // per)
        need = {"num_cpus": 1.0, "num_gpus": per}
    else:
        default = max(1, int(cpus))
        need = {"num_cpus": 1.0, "num_gpus": 0.0}
    workers = options.workers or default
    if workers > default:
        log.warning(
            "ray: --workers %d, but the cluster has room for %d now (%g CPU, %g GPU); the others start when it grows",
            workers, default, cpus, gpus,
        )
    return max(1, min(workers, jobs)), need


def run_ray(
    ctx: "_RunContext",
    jobs: list["_Job"],
    options: RayOptions,
    bar: Any = None,
    *,
    cancel_grace: float = 30.0,
    poll: float = 0.5,
) -> list["SequenceResult"]:
    """Label ``jobs`` on Ray actors (see the module's docstring); the results in ``jobs``' order.

    ``bar`` (a tqdm bar or None) advances by the frames the workers report. On an error that
    stops the run (or Ctrl-C), the sequences in flight are cancelled (their temp files removed)
    for up to ``cancel_grace`` seconds, then the actors are killed.
    """
    from labelgen.pipeline import SequenceResult

    ray = import_ray()
    from ray.exceptions import RayActorError, RayError, RayTaskError

    if not jobs:
        return []
    started_here = _connect(ray, options.address)
    actors: dict[int, Any] = {}
    pending: dict[Any, tuple[str, int, int]] = {}  # ref -> (kind, actor slot, job index)
    results: dict[int, SequenceResult] = {}
    reported = [0] * len(jobs)
    progress = None
    received: list[int] = []
    restore = _remember_signals(received)
    try:
        count, need = _plan_workers(ray, ctx.device, options, len(jobs))
        Worker = ray.remote(_Worker).options(max_restarts=0, **need)
        progress = ray.remote(_Progress).options(num_cpus=0).remote()
        queue = deque(sorted(range(len(jobs)), key=lambda k: (-jobs[k].seq.num_frames, jobs[k].seq.name)))
        level = logging.getLogger("labelgen").getEffectiveLevel()
        log.info("ray: %d sequences on %d worker(s) (%s each), longest first", len(jobs), count,
                 _describe(need))

        def start(slot: int) -> None:
            actors[slot] = Worker.remote()
            pending[actors[slot].setup.remote(ctx, level)] = ("setup", slot, -1)

        def advance(k: int, frames: int) -> None:
            add = max(0, min(frames, jobs[k].seq.num_frames - reported[k]))
            reported[k] += add
            if bar is not None and add:
                bar.update(add)

        def finish(k: int, result: SequenceResult) -> None:
            results[k] = result
            advance(k, jobs[k].seq.num_frames)

        def give_work(slot: int) -> None:
            if queue:
                k = queue.popleft()
                pending[actors[slot].label.remote(k, jobs[k], progress)] = ("label", slot, k)

        for slot in range(count):
            start(slot)
        setup_deaths = 0
        waited_since = time.monotonic()
        warned = False
        while queue or any(kind == "label" for kind, _, _ in pending.values()):
            ready, _ = ray.wait(list(pending), num_returns=1, timeout=poll)
            try:
                for k, frames in ray.get(progress.take.remote(), timeout=60).items():
                    advance(k, frames)
            except RayError:  # GetTimeoutError, or the progress actor gone: only the bar lags
                pass
            if bar is not None:
                running = [jobs[k].seq.name for kind, _, k in pending.values() if kind == "label"]
                bar.set_description(", ".join(running[:3]) + (f" +{len(running) - 3}" if len(running) > 3 else ""))
            if not ready:
                if not warned and not results and time.monotonic() - waited_since > 120 and all(
                    kind == "setup" for kind, _, _ in pending.values()
                ):
                    log.warning("ray: no worker has started after 2 minutes; does the cluster have %s free?", _describe(need))
                    warned = True
                continue
            for ref in ready:
                kind, slot, k = pending.pop(ref)
                try:
                    value = ray.get(ref)
                except RayTaskError as exc:
                    cause = _fatal_cause(exc)
                    if cause is not None:
                        raise cause from None
                    error = getattr(exc, "cause", None) or exc
                    if kind == "setup":
                        raise LabelgenError(f"ray: a worker failed to load the teachers: {error!r}") from exc
                    # An unexpected error in one sequence: report it (the worker's traceback
                    # in the log), keep the worker.
                    if not ctx.keep_going:
                        raise
                    log.error("failed %s: worker error: %r\n%s", jobs[k].seq.name, error, exc)
                    finish(k, SequenceResult(jobs[k].seq.name, "failed", f"worker error: {error!r}"))
                    give_work(slot)
                    continue
                except (RayActorError, RayError) as exc:
                    why = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
                    if kind == "label":
                        reason = f"its Ray worker died ({type(exc).__name__}: {why})"
                        if not ctx.keep_going:
                            raise LabelgenError(f"{jobs[k].seq.name}: {reason}") from None
                        log.error("failed %s: %s", jobs[k].seq.name, reason)
                        finish(k, SequenceResult(jobs[k].seq.name, "failed", reason))
                    else:
                        setup_deaths += 1
                        if setup_deaths > count + 2:
                            raise LabelgenError(f"ray: workers keep dying while loading the teachers ({why})") from None
                    if queue:
                        start(slot)  # a fresh worker in its place
                    continue
                value, records = value
                for levelno, message in records:
                    log.log(levelno, "%s", message)
                if kind == "setup":
                    log.debug("ray: worker %d ready (%s)", slot, value)
                else:
                    finish(k, value)
                give_work(slot)
        return [results[k] for k in range(len(jobs)) if k in results]
    except KeyboardInterrupt as exc:
        from labelgen.atomic import Interrupted

        # Ray's core turns the Interrupted a stop signal raised inside ray.wait into a plain
        # KeyboardInterrupt: say which signal it was, for the exit status (143 for SIGTERM).
        if received and not isinstance(exc, Interrupted):
            raise Interrupted(received[0]) from None
        raise
    finally:
        try:
            _stop(ray, pending, actors, progress, cancel_grace, started_here)
        finally:
            restore()


def _remember_signals(received: list[int]) -> Callable[[], None]:
    """Record in ``received`` each stop signal (SIGINT, SIGTERM, SIGHUP) that a Python handler
    handles, then call that handler; returns the function that puts the handlers back."""
    previous: dict[int, Any] = {}
    if threading.current_thread() is not threading.main_thread():
        return lambda: None
    for name in ("SIGINT", "SIGTERM", "SIGHUP"):
        signum = getattr(signal, name, None)
        handler = signal.getsignal(signum) if signum is not None else None
        if not callable(handler):
            continue

        def remember(number: int, frame: Any, handler: Callable = handler) -> None:
            received.append(number)
            handler(number, frame)

        previous[signum] = signal.signal(signum, remember)

    def restore() -> None:
        for signum, handler in previous.items():
            signal.signal(signum, handler)

    return restore


def _stop(ray: Any, pending: dict, actors: dict, progress: Any, grace: float, shutdown: bool) -> None:
    """Cancel what is in flight (the workers stop at their next frame, removing their temp files
    and releasing the locks), wait up to ``grace`` seconds for them, then kill the actors (and stop
    a Ray this run started)."""
    try:
        running = [(ref, slot) for ref, (kind, slot, _) in pending.items() if kind == "label"]
        for ref, _ in running:
            try:
                ray.cancel(ref)
            except Exception:  # noqa: BLE001 - already finished, or the actor is gone
                pass
        # A cancelled ref is ready at once; a worker's next call is answered only once the
        # cancelled one has returned.
        pings = []
        for _, slot in running:
            try:
                pings.append(actors[slot].ping.remote())
            except Exception:  # noqa: BLE001 - the actor is gone
                pass
        if pings:
            ray.wait(pings, num_returns=len(pings), timeout=grace)
        for actor in [*actors.values(), progress]:
            if actor is not None:
                try:
                    ray.kill(actor)
                except Exception:  # noqa: BLE001 - already dead
                    pass
    finally:
        if shutdown:
            ray.shutdown()


def label_locally(ctx: "_RunContext", jobs: list["_Job"], teachers: tuple[Any, Any], bar: Any = None) -> list["SequenceResult"]:
    """The local executor: the sequences one after another here, with ``teachers`` (depth,
    segmenter) built once by the caller."""
    from labelgen.pipeline import _label_job

    results = []
    for job in jobs:
        done = 0

        def on_frame() -> None:
            nonlocal done
            done += 1
            if bar is not None:
                bar.update()

        if bar is not None:
            bar.set_description(job.seq.name)
        results.append(_label_job(ctx, job, *teachers, on_frame=on_frame))
        if bar is not None and job.seq.num_frames > done:
            bar.update(job.seq.num_frames - done)
    return results
