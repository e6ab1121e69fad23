"""Where a run's sequences are labelled: an :class:`Executor` runs :func:`labelgen.run.job.label_job`
for each job; the job knows no executor.

``local`` (:class:`LocalExecutor`) labels the sequences one after another in this process with
teachers built once; ``ray`` (:class:`labelgen.run.ray.RayExecutor`, imported only when asked)
hands them to Ray actors. An executor checks its own options before anything runs, and reports
each result as it comes (``on_result``) and the frames labelled (:class:`FrameProgress`).
"""

from __future__ import annotations

import importlib
from typing import Any, Callable, ClassVar

from labelgen.errors import ConfigError
from labelgen.run.config import RunOptions
from labelgen.run.job import RunContext, SequenceJob, SequenceResult, build_teachers, label_job

#: Every executor: name -> "module:Class" (imported when used).
EXECUTORS = {"local": "labelgen.run.executor:LocalExecutor", "ray": "labelgen.run.ray:RayExecutor"}

OnResult = Callable[[SequenceResult], None]


class FrameProgress:
    """The progress bar of a run (a tqdm bar, or None) in frames actually labelled: a job's frames
    count as they are reported, and come off the total when the job ends without labelling
    (failed, locked, written by another run meanwhile), so a failure never counts as done."""

    def __init__(self, bar: Any, jobs: list[SequenceJob]) -> None:
        self.bar, self.jobs = bar, jobs
        self.reported = [0] * len(jobs)

    def advance(self, k: int, frames: int) -> None:
        add = max(0, min(frames, self.jobs[k].seq.num_frames - self.reported[k]))
        self.reported[k] += add
        if self.bar is not None and add:
            self.bar.update(add)

    def restart(self, k: int) -> None:
        """Job ``k`` starts again (a retry): what it reported is undone."""
        if self.bar is not None and self.reported[k]:
            self.bar.update(-self.reported[k])
        self.reported[k] = 0

    def finished(self, k: int, result: SequenceResult) -> None:
        if result.status == "done":
            self.advance(k, self.jobs[k].seq.num_frames)
            return
        self.restart(k)
        if self.bar is not None and self.bar.total is not None:
            self.bar.total -= self.jobs[k].seq.num_frames
            self.bar.refresh()

    def describe(self, names: list[str]) -> None:
        if self.bar is not None:
            self.bar.set_description(", ".join(names[:3]) + (f" +{len(names) - 3}" if len(names) > 3 else ""))


class Executor:
    """Runs the jobs of a run; returns their results in the jobs' order."""

    name: ClassVar[str] = ""
    #: RunOptions fields (and RayOptions fields, by their flags) only this executor reads.
    reads: ClassVar[frozenset[str]] = frozenset()

    def check(self, options: RunOptions) -> None:
        """ConfigErrors for options this executor cannot take, before anything runs."""

    def run(self, ctx: RunContext, jobs: list[SequenceJob], progress: FrameProgress,
            on_result: OnResult | None = None) -> list[SequenceResult]:
        raise NotImplementedError


class LocalExecutor(Executor):
    """The sequences one after another in this process, with teachers built once."""

    name = "local"

    def run(self, ctx: RunContext, jobs: list[SequenceJob], progress: FrameProgress,
            on_result: OnResult | None = None) -> list[SequenceResult]:
        teachers = build_teachers(ctx.config, ctx.options.device)
        results = []
        for k, job in enumerate(jobs):
            progress.describe([job.seq.name])
            result = label_job(ctx, job, *teachers, on_frame=lambda k=k: progress.advance(k, 1))
            progress.finished(k, result)
            results.append(result)
            if on_result is not None:
                on_result(result)
        return results


#: The options only some executors read, by their flags (RunOptions.ray's fields and RunOptions').
_EXECUTOR_FLAGS = {"address": "--ray-address", "workers": "--workers", "gpus_per_worker": "--gpus-per-worker",
                   "cpus_per_worker": "--cpus-per-worker", "runtime_env": "--ray-runtime-env"}
_OPTION_FLAGS = {"retries": "--retries"}


def get_executor(options: RunOptions, given: set[str] = frozenset()) -> Executor:
    """The executor ``options.executor`` names, its options checked (a ConfigError otherwise).
    ``given``: RunOptions fields set by the caller (others are at their defaults)."""
    if options.executor not in EXECUTORS:
        raise ConfigError(f"--executor {options.executor}: choose from {', '.join(EXECUTORS)}")
    module_name, _, class_name = EXECUTORS[options.executor].partition(":")
    executor: Executor = getattr(importlib.import_module(module_name), class_name)()
    for key, flag in _EXECUTOR_FLAGS.items():
        if getattr(options.ray, key) is not None and key not in executor.reads:
            raise ConfigError(f"{flag} is not read by --executor {executor.name}; it needs --executor ray")
    for key, flag in _OPTION_FLAGS.items():
        if key in given and key not in executor.reads:
            raise ConfigError(f"{flag} is not read by --executor {executor.name} (a local run has no worker to lose); "
                              "it needs --executor ray")
    executor.check(options)
    return executor
