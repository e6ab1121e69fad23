"""The ``ray`` executor (:class:`RayExecutor`) hands sequences, longest first, to Ray actors as they become free: one
actor per GPU (``--device cuda``; ``--gpus-per-worker`` GPUs each) or ``--workers`` CPU actors.
Each actor builds the teachers once from their specs and labels its sequences through
:func:`labelgen.run.job.label_job`, the code the local executor runs (the shard's lock, the
freshness check under it, the temp file and rename), so the workers write the shards themselves:
ROOT and ``--out`` must be on a filesystem every node sees at the same path. A sequence that fails
(a data error, or its worker dying) is reported in the summary and the others go on; a dead worker
is replaced. Configuration and storage errors stop the run, as they do locally. Frames done are
sent to the driver's progress bar. Ray is an optional extra, imported only here, only when asked.
"""

from __future__ import annotations

import logging
import os
import signal
import socket
import threading
import time
from collections import deque
from typing import Any, Callable

from labelgen.errors import ConfigError, LabelgenError
from labelgen.run.config import RayOptions, RunOptions
from labelgen.run.executor import Executor
from labelgen.run.job import RunContext, SequenceJob, SequenceResult, build_teachers, label_job

log = logging.getLogger("labelgen")

RAY_EXTRA = 'pip install "labelgen[ray]"  (or: pip install "ray[default]>=2.9")'


class RayExecutor(Executor):
    """The sequences on Ray actors (see the module docstring)."""

    name = "ray"
    reads = frozenset({"address", "workers", "gpus_per_worker"})

    def check(self, options: RunOptions) -> None:
        check_ray_options(options.device, options.ray)

    def run(self, ctx: RunContext, jobs: list[SequenceJob], bar: Any = None) -> list[SequenceResult]:
        return run_ray(ctx, jobs, ctx.options.ray, bar)


def import_ray() -> Any:
    """The ``ray`` module, or one ConfigError with the pip command."""
    try:
        import ray
    except ImportError as exc:
        raise ConfigError(f"--executor ray needs Ray, an optional extra ({exc}): {RAY_EXTRA}") from None
    return ray


def check_ray_options(device: str, options: RayOptions) -> None:
    """ConfigErrors for bad Ray options, before anything runs; imports Ray (a missing Ray is the
    pip command)."""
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

    def setup(self, ctx: RunContext, log_level: int) -> tuple[str, list[tuple[int, str]]]:
        self._ctx, self._level = ctx, log_level

        def build() -> str:
            self._teachers = build_teachers(ctx.config, ctx.options.device)
            return f"pid {os.getpid()} on {socket.gethostname()}"

        return self._relayed(log_level, build)

    def ping(self) -> int:
        """Answered once the call before it has returned (an actor runs one call at a time)."""
        return os.getpid()

    def label(self, index: int, job: SequenceJob, progress: Any) -> tuple[SequenceResult, list[tuple[int, str]]]:
        reporter = _Reporter(progress, index)

        def work() -> SequenceResult:
            try:
                return label_job(self._ctx, job, *self._teachers, on_frame=reporter)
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
    ctx: RunContext,
    jobs: list[SequenceJob],
    options: RayOptions,
    bar: Any = None,
    *,
    cancel_grace: float = 30.0,
    poll: float = 0.5,
) -> list[SequenceResult]:
    """Label ``jobs`` on Ray actors (see the module's docstring); the results in ``jobs``' order.

    ``bar`` (a tqdm bar or None) advances by the frames the workers report. On an error that
    stops the run (or Ctrl-C), the sequences in flight are cancelled (their temp files removed)
    for up to ``cancel_grace`` seconds, then the actors are killed.
    """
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
        count, need = _plan_workers(ray, ctx.options.device, options, len(jobs))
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
                    if not ctx.options.keep_going:
                        raise
                    log.error("failed %s: worker error: %r\n%s", jobs[k].seq.name, error, exc)
                    finish(k, SequenceResult(jobs[k].seq.name, "failed", f"worker error: {error!r}"))
                    give_work(slot)
                    continue
                except (RayActorError, RayError) as exc:
                    why = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
                    if kind == "label":
                        reason = f"its Ray worker died ({type(exc).__name__}: {why})"
                        if not ctx.options.keep_going:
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
