"""The workers' side of the Ray executor (:mod:`labelgen.run.ray`): the actor that loads the teachers
once and labels the sequences handed to it (:class:`Worker`), what it reports while it works, and
the actor the driver reads frame counts from (:class:`WorkCounter`)."""

from __future__ import annotations

import logging
import os
import socket
import time
from typing import Any

from labelgen.run.job import RunContext, SequenceJob, SequenceResult, build_teachers, label_job


class WorkCounter:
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


class Worker:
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

    def setup(self, ctx: RunContext, log_level: int) -> tuple[tuple[int, str], list[tuple[int, str]]]:
        """Build the teachers; returns (this process's pid, host)."""
        self._ctx, self._level = ctx, log_level

        def build() -> tuple[int, str]:
            self._teachers = build_teachers(ctx.config, ctx.options.device)
            return os.getpid(), socket.gethostname()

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
