"""Where a run's sequences are labelled: an :class:`Executor` runs :func:`labelgen.run.job.label_job`
for each job; the job knows no executor.

``local`` (:class:`LocalExecutor`) labels the sequences one after another in this process with
teachers built once; ``ray`` (:class:`labelgen.run.ray.RayExecutor`, imported only when asked)
hands them to Ray actors. An executor checks its own options before anything runs.
"""

from __future__ import annotations

import importlib
from typing import Any, ClassVar

from labelgen.errors import ConfigError
from labelgen.run.config import RunOptions
from labelgen.run.job import RunContext, SequenceJob, SequenceResult, build_teachers, label_job

#: Every executor: name -> "module:Class" (imported when used).
EXECUTORS = {"local": "labelgen.run.executor:LocalExecutor", "ray": "labelgen.run.ray:RayExecutor"}


class Executor:
    """Runs the jobs of a run and returns their results in the jobs' order."""

    name: ClassVar[str] = ""
    #: RunOptions.ray fields only this executor reads (refused with any other).
    reads: ClassVar[frozenset[str]] = frozenset()

    def check(self, options: RunOptions) -> None:
        """ConfigErrors for options this executor cannot take, before anything runs."""

    def run(self, ctx: RunContext, jobs: list[SequenceJob], bar: Any = None) -> list[SequenceResult]:
        raise NotImplementedError


class LocalExecutor(Executor):
    """The sequences one after another in this process, with teachers built once."""

    name = "local"

    def run(self, ctx: RunContext, jobs: list[SequenceJob], bar: Any = None) -> list[SequenceResult]:
        teachers = build_teachers(ctx.config, ctx.options.device)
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
            results.append(label_job(ctx, job, *teachers, on_frame=on_frame))
            if bar is not None and job.seq.num_frames > done:
                bar.update(job.seq.num_frames - done)
        return results


_RAY_FLAGS = {"address": "--ray-address", "workers": "--workers", "gpus_per_worker": "--gpus-per-worker"}


def get_executor(options: RunOptions) -> Executor:
    """The executor ``options.executor`` names, its options checked (a ConfigError otherwise)."""
    if options.executor not in EXECUTORS:
        raise ConfigError(f"--executor {options.executor}: choose from {', '.join(EXECUTORS)}")
    module_name, _, class_name = EXECUTORS[options.executor].partition(":")
    executor: Executor = getattr(importlib.import_module(module_name), class_name)()
    for key, flag in _RAY_FLAGS.items():
        if getattr(options.ray, key) is not None and key not in executor.reads:
            raise ConfigError(f"{flag} is not read by --executor {executor.name}; it needs --executor ray")
    executor.check(options)
    return executor
