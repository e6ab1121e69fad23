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
from labelgen.run.executor import Executor, FrameProgress
from labelgen.run.job import RunContext, SequenceJob, SequenceResult
from labelgen.run.ray_worker import Worker, WorkCounter

log = logging.getLogger("labelgen")

RAY_EXTRA = 'pip install "labelgen[ray]"  (or: pip install "ray[default]>=2.9")'


class RayExecutor(Executor):
    """The sequences on Ray actors (see the module docstring)."""

    name = "ray"
    reads = frozenset({"address", "workers", "gpus_per_worker", "cpus_per_worker", "runtime_env", "retries"})

    def check(self, options: RunOptions) -> None:
        check_ray_options(options.device, options.ray)

    def run(self, ctx: RunContext, jobs: list[SequenceJob], progress: FrameProgress,
            on_result: Any = None) -> list[SequenceResult]:
        return run_ray(ctx, jobs, progress, on_result)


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
    if options.cpus_per_worker is not None and not options.cpus_per_worker >= 0:
        raise ConfigError(f"--cpus-per-worker {options.cpus_per_worker}: must be 0 or more")
    _runtime_env(options.runtime_env)  # a file that cannot be read is an error now, not after discovery
    import_ray()


def _describe(need: dict[str, float]) -> str:
    return ", ".join(f"{v:g} {k[4:-1].upper()}" for k, v in need.items() if v)


def _fatal_cause(exc: BaseException) -> BaseException | None:
    """The error a worker raised that must stop the run (as it does locally), else None."""
    cause = getattr(exc, "cause", None)
    if isinstance(cause, (LabelgenError, OSError, KeyboardInterrupt)):
        return cause
    return None


#: Seconds a ``host:port`` address may take to answer before the run gives up on it (Ray itself
#: would retry forever).
CONNECT_TIMEOUT = 30.0


def probe_address(address: str, timeout: float | None = None) -> None:
    """A ConfigError naming ``address`` unless something listens there within ``timeout`` seconds
    (default :data:`CONNECT_TIMEOUT`; ``host:port``, optionally ``ray://host:port``; ``auto`` and
    ``local`` are Ray's to resolve)."""
    timeout = CONNECT_TIMEOUT if timeout is None else timeout
    target = address.removeprefix("ray://")
    if address in ("auto", "local") or ":" not in target:
        return
    host, _, port_text = target.rpartition(":")
    try:
        port = int(port_text)
    except ValueError:
        raise ConfigError(f"--ray-address {address}: expected host:port (or auto)") from None
    deadline = time.monotonic() + timeout
    last: OSError | None = None
    while time.monotonic() < deadline:
        try:
            with socket.create_connection((host.strip("[]"), port), timeout=min(5.0, max(0.1, deadline - time.monotonic()))):
                return
        except OSError as exc:
            last = exc
            time.sleep(min(1.0, max(0.0, deadline - time.monotonic())))
    why = last.strerror if last is not None and last.strerror else str(last or "no answer")
    raise ConfigError(f"--ray-address {address}: no Ray cluster answers there within {timeout:g} s ({why})")


def _runtime_env(value: Any) -> dict | None:
    """``--ray-runtime-env``: a dict, or a JSON file holding one (a ConfigError naming the file)."""
    if value is None or isinstance(value, dict):
        return value
    import json
    from pathlib import Path

    path = Path(value)
    try:
        loaded = json.loads(path.read_text())
    except OSError as exc:
        raise ConfigError(f"--ray-runtime-env {path}: cannot read it: {exc.strerror or exc}") from None
    except ValueError as exc:
        raise ConfigError(f"--ray-runtime-env {path}: not JSON: {exc}") from None
    if not isinstance(loaded, dict):
        raise ConfigError(f"--ray-runtime-env {path}: expected a JSON object (e.g. {{\"py_modules\": [...]}})")
    base = path.resolve().parent  # relative py_modules / working_dir: relative to the file
    for key in ("working_dir",):
        if isinstance(loaded.get(key), str) and "://" not in loaded[key]:
            loaded[key] = str((base / loaded[key]).resolve())
    if isinstance(loaded.get("py_modules"), list):
        loaded["py_modules"] = [str((base / m).resolve()) if isinstance(m, str) and "://" not in m else m
                                for m in loaded["py_modules"]]
    return loaded


def _connect(ray: Any, address: str | None, runtime_env: dict | None = None) -> bool:
    """Connect (or start a local instance) with the job's ``runtime_env``; True when this call
    started Ray (and shuts it down); False when Ray was already initialised in this process."""
    if ray.is_initialized():
        return False
    address = address or os.environ.get("RAY_ADDRESS") or "local"
    probe_address(address)
    kwargs: dict[str, Any] = {"log_to_driver": True}
    if runtime_env:
        kwargs["runtime_env"] = runtime_env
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


def _plan_workers(ray: Any, options: RunOptions, jobs: int) -> tuple[int, dict[str, float]]:
    """(number of actors, resources each asks for) for this cluster: a GPU share with ``--device
    cuda``, and the CPUs it keeps busy (its decode threads and its main thread, or
    ``--cpus-per-worker``). A cluster without the resources yet (autoscaling from zero) is waited
    for: the actors start when they appear."""
    resources = ray.cluster_resources()
    cpus, gpus = float(resources.get("CPU", 0)), float(resources.get("GPU", 0))
    ray_options = options.ray
    if ray_options.cpus_per_worker is not None:
        per_cpu = float(ray_options.cpus_per_worker)
    else:  # its threads, but never more than a node of the cluster has (it would never be placed)
        largest = max((float(n.get("Resources", {}).get("CPU", 0)) for n in ray.nodes() if n.get("Alive")), default=0.0)
        per_cpu = float(options.decode_workers + 1)
        per_cpu = min(per_cpu, largest) if largest > 0 else per_cpu
    if options.device.startswith("cuda"):
        per = float(ray_options.gpus_per_worker or 1.0)
        room = int(gpus // per)
        need = {"num_cpus": per_cpu, "num_gpus": per}
    else:
        room = int(cpus // per_cpu) if per_cpu > 0 else int(cpus)
        need = {"num_cpus": per_cpu, "num_gpus": 0.0}
    workers = ray_options.workers or max(1, room)
    if workers > room:
        log.warning(
            "ray: %d worker(s) of %s each, but the cluster has room for %d now (%g CPU, %g GPU); the others start "
            "when it grows (an autoscaling cluster: waiting for it)", workers, _describe(need), room, cpus, gpus,
        )
    return max(1, min(workers, jobs)), need


def run_ray(ctx: RunContext, jobs: list[SequenceJob], progress: FrameProgress, on_result: Any = None, *,
            cancel_grace: float = 30.0, poll: float = 0.5) -> list[SequenceResult]:
    """Label ``jobs`` on Ray actors (see the module's docstring); the results in ``jobs``' order.

    A sequence whose worker dies is started again on a fresh worker up to ``--retries`` times. On
    an error that stops the run (or Ctrl-C), the sequences in flight are cancelled (their temp
    files removed) for up to ``cancel_grace`` seconds, then the actors are killed.
    """
    if not jobs:
        return []
    return _RayRun(ctx, jobs, progress, on_result, cancel_grace, poll).run()


class _RayRun:
    """The driver's side of one Ray run: actors, what each is doing, the queue of jobs."""

    def __init__(self, ctx: RunContext, jobs: list[SequenceJob], progress: FrameProgress, on_result: Any,
                 cancel_grace: float, poll: float) -> None:
        self.ray = import_ray()
        self.ctx, self.jobs, self.progress, self.on_result = ctx, jobs, progress, on_result
        self.cancel_grace, self.poll = cancel_grace, poll
        self.actors: dict[int, Any] = {}
        self.pids: dict[int, int] = {}  # actor slot -> its process id, once it is ready
        self.pending: dict[Any, tuple[str, int, int]] = {}  # ref -> (kind, actor slot, job index)
        self.results: dict[int, SequenceResult] = {}
        self.attempts = [0] * len(jobs)
        self.queue = deque(sorted(range(len(jobs)), key=lambda k: (-jobs[k].seq.num_frames, jobs[k].seq.name)))
        self.counter = None  # the actor the workers send frame counts to
        self.setup_deaths = 0

    def run(self) -> list[SequenceResult]:
        ray, options = self.ray, self.ctx.options
        runtime_env = _runtime_env(options.ray.runtime_env)  # read before Ray starts: a bad file is one error
        started_here = _connect(ray, options.ray.address, runtime_env)
        received: list[int] = []
        restore = _remember_signals(received)
        try:
            count, self.need = _plan_workers(ray, options, len(self.jobs))
            # Joining a Ray this process had already started (a notebook): the runtime environment
            # goes on the actors, where Ray takes env_vars, pip and remote URIs but not local folders.
            extra = {"runtime_env": runtime_env} if runtime_env and not started_here else {}
            self.worker = ray.remote(Worker).options(max_restarts=0, **self.need, **extra)
            self.counter = ray.remote(WorkCounter).options(num_cpus=0).remote()
            self.level = logging.getLogger("labelgen").getEffectiveLevel()
            log.info("ray: %d sequences on %d worker(s) (%s each), longest first, up to %d retr%s each",
                     len(self.jobs), count, _describe(self.need), options.retries, "y" if options.retries == 1 else "ies")
            self.count = count
            for slot in range(count):
                self._start(slot)
            self._loop()
            return [self.results[k] for k in range(len(self.jobs)) if k in self.results]
        except KeyboardInterrupt as exc:
            from labelgen.atomic import Interrupted

            # Ray's core turns the Interrupted a stop signal raised inside ray.wait into a plain
            # KeyboardInterrupt: say which signal it was, for the exit status (143 for SIGTERM).
            if received and not isinstance(exc, Interrupted):
                raise Interrupted(received[0]) from None
            raise
        finally:
            try:
                _stop(ray, self.pending, self.actors, self.counter, self.cancel_grace, started_here)
            finally:
                restore()

    def _start(self, slot: int) -> None:
        try:
            self.actors[slot] = self.worker.remote()
        except ValueError as exc:  # Ray refuses the actors' runtime_env
            raise ConfigError(
                f"--ray-runtime-env: {exc} (Ray was already running in this process: give local py_modules or "
                "working_dir to its ray.init)") from None
        self.pending[self.actors[slot].setup.remote(self.ctx, self.level)] = ("setup", slot, -1)

    def _give_work(self, slot: int) -> None:
        if self.queue:
            k = self.queue.popleft()
            self.attempts[k] += 1
            self.pending[self.actors[slot].label.remote(k, self.jobs[k], self.counter)] = ("label", slot, k)

    def _finish(self, k: int, result: SequenceResult) -> None:
        self.results[k] = result
        self.progress.finished(k, result)
        if self.on_result is not None:
            self.on_result(result)

    def _loop(self) -> None:
        ray = self.ray
        from ray.exceptions import RayError

        waited_since, warned = time.monotonic(), False
        while self.queue or any(kind == "label" for kind, _, _ in self.pending.values()):
            ready, _ = ray.wait(list(self.pending), num_returns=1, timeout=self.poll)
            try:
                for k, frames in ray.get(self.counter.take.remote(), timeout=60).items():
                    self.progress.advance(k, frames)
            except RayError:  # GetTimeoutError, or the progress actor gone: only the bar lags
                pass
            self.progress.describe([self.jobs[k].seq.name for kind, _, k in self.pending.values() if kind == "label"])
            if not ready:
                if not warned and not self.results and time.monotonic() - waited_since > 120 and all(
                    kind == "setup" for kind, _, _ in self.pending.values()
                ):
                    log.warning("ray: no worker has started after 2 minutes; waiting for the cluster to have %s free",
                                _describe(self.need))
                    warned = True
                continue
            for ref in ready:
                self._collect(ref, *self.pending.pop(ref))

    def _collect(self, ref: Any, kind: str, slot: int, k: int) -> None:
        """What came back on ``ref``: a worker ready, a result, a task error, or a worker's death."""
        from ray.exceptions import RayActorError, RayError, RayTaskError

        try:
            value, records = self.ray.get(ref)
        except RayTaskError as exc:
            cause = _fatal_cause(exc)
            if cause is not None and kind == "setup" and isinstance(cause, ConfigError) and "cannot import" in str(cause):
                raise ConfigError(f"on a Ray worker: {cause}; a plugin reaches the workers through "
                                  "--ray-runtime-env (README, Scale out)") from None
            if cause is not None:
                raise cause from None
            error = getattr(exc, "cause", None) or exc
            if kind == "setup":
                raise LabelgenError(f"ray: a worker failed to load the teachers: {error!r}") from exc
            # An unexpected error in one sequence: report it (the worker's traceback in the log), keep the worker.
            if not self.ctx.options.keep_going:
                raise
            log.error("failed %s: worker error: %r\n%s", self.jobs[k].seq.name, error, exc)
            self._failed(k, f"worker error: {error!r}")
            self._give_work(slot)
            return
        except (RayActorError, RayError) as exc:
            self._worker_died(kind, slot, k, exc)
            return
        for levelno, message in records:
            log.log(levelno, "%s", message)
        if kind == "setup":
            self.pids[slot] = value[0]
            log.debug("ray: worker %d ready (pid %d on %s)", slot, *value)
        else:
            self._finish(k, value)
        self._give_work(slot)

    def _worker_died(self, kind: str, slot: int, k: int, exc: BaseException) -> None:
        """A worker is gone (a lost node, an OOM kill): its sequence goes back to the queue while it
        has retries left; a fresh worker takes the slot."""
        why = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        if kind == "label":
            name, retries = self.jobs[k].seq.name, self.ctx.options.retries
            reason = f"its Ray worker died ({type(exc).__name__}: {why})"
            self._remove_partial(slot, k)
            if self.attempts[k] <= retries:
                log.warning("retry %s (attempt %d of %d): %s", name, self.attempts[k] + 1, retries + 1, reason)
                self.progress.restart(k)
                self.queue.appendleft(k)
            else:
                if not self.ctx.options.keep_going:
                    raise LabelgenError(f"{name}: {reason}") from None
                log.error("failed %s: %s (after %d attempt%s)", name, reason, self.attempts[k], "" if self.attempts[k] == 1 else "s")
                self._failed(k, f"{reason}, {self.attempts[k]} attempt(s)")
        else:
            self.setup_deaths += 1
            if self.setup_deaths > self.count + 2:
                raise LabelgenError(f"ray: workers keep dying while loading the teachers ({why})") from None
        if self.queue:
            self._start(slot)  # a fresh worker in its place

    def _remove_partial(self, slot: int, k: int) -> None:
        """Delete the temp file the dead worker of ``slot`` left for job ``k`` (the OS released its
        lock). Named by the worker's pid: Ray says the process is gone, though this host may not
        have reaped it yet or may not be the one it ran on."""
        from labelgen.atomic import partial_path
        from labelgen.run.freshness import shard_name

        pid = self.pids.pop(slot, None)
        if pid is None:
            return
        partial = partial_path(self.ctx.out_dir / shard_name(self.jobs[k].seq), pid)
        try:
            partial.unlink(missing_ok=True)
        except OSError as exc:
            log.warning("cannot remove %s, the temp file of a dead worker: %s", partial, exc)

    def _failed(self, k: int, reason: str) -> None:
        from labelgen.run.freshness import record_failure, shard_name

        record_failure(self.ctx.out_dir / shard_name(self.jobs[k].seq), reason, self.attempts[k])
        self._finish(k, SequenceResult(self.jobs[k].seq.name, "failed", reason))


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
