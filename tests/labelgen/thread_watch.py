"""Which threads a piece of code starts: for tests that check it joins them all.

Comparing ``threading.active_count()`` before and after counts every thread of the process, so
the leftovers of other tests (Ray's, tqdm's monitor), starting or ending meanwhile, make such a
check flaky. :func:`threads_started` records only the threads started by the calling thread
while the block runs, and by the threads those start (a ThreadPoolExecutor's workers, ...).
"""

from __future__ import annotations

import threading
from contextlib import contextmanager
from typing import Iterator


@contextmanager
def threads_started() -> Iterator[list[threading.Thread]]:
    """Yields a list that fills with the threads started, while the block runs, by the calling
    thread or by a thread in the list (recorded as they start; other threads' starts are not)."""
    caller = threading.current_thread()
    started: list[threading.Thread] = []
    lock = threading.Lock()
    real_start = threading.Thread.start

    def start(self: threading.Thread) -> None:
        parent = threading.current_thread()
        with lock:
            if parent is caller or any(parent is t for t in started):
                started.append(self)  # before it runs: the threads it starts count too
        real_start(self)

    threading.Thread.start = start  # type: ignore[method-assign]
    try:
        yield started
    finally:
        threading.Thread.start = real_start  # type: ignore[method-assign]


def still_running(threads: list[threading.Thread]) -> list[str]:
    """The names of those of ``threads`` that are still alive."""
    return [t.name for t in threads if t.is_alive()]
