"""The frames of the windows in flight, in one preallocated array (:class:`FrameRing`), for the
label engine (:mod:`labelgen.engine`): every window a contiguous view, every frame decoded once."""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np

from labelgen.windows import Window

#: How often (seconds) a stage waiting on a queue (or for room in the ring) looks at the stop flag.
POLL = 0.05


class _Stopped(Exception):
    """Another stage failed (or the caller stopped): leave quietly."""


@dataclass(frozen=True)
class _Placement:
    """Where a window's frames go in the ring, and what fills them."""

    begin: int  # ring slot of the window's first frame
    loads: tuple[tuple[int, int], ...]  # (ring slot, frame index) to decode
    copies: tuple[tuple[int, int], ...]  # (ring slot, ring slot it copies), in order, after the loads
    need: int  # windows that must be segmented before this one is written


class FrameRing:
    """The frames of the windows in flight, in one preallocated (L, H, W, 3) uint8 array.

    Each window is a contiguous view ``frames[begin:begin + T]`` (what ``WindowInput.images``
    gets; it is valid while the window is in flight: a teacher or segmenter must not keep it).
    A window that starts d frames after the previous one is placed d slots after it, so the
    frames they share are already in place: every frame is decoded once and put in the ring
    once, and no window is stacked; only when a window would run past the end does it start
    over at slot 0, and then its shared frames are copied (once per lap of the ring). The placement of every window is planned up
    front (the windows are known), with what must be decoded or copied, and how many windows
    the segment stage must be done with before a window may be written: no more than
    ``max_windows`` windows are ever in flight, and no window overwrites the frames of one still
    being predicted or segmented. :meth:`wait_for_room` waits for that, or raises
    :class:`_Stopped` once ``stop`` is set; without ``stop`` (the serial engine) it never waits.
    """

    def __init__(self, windows: list[Window], frame_shape: tuple[int, ...], max_windows: int,
                 stop: threading.Event | None = None) -> None:
        self.max_windows, self._stop = max(2, max_windows), stop
        length = max((len(w.indices) for w in windows), default=1)
        steps = [b.start - a.start for a, b in zip(windows, windows[1:])]
        # The windows in flight span at most T + (max_windows - 1) S slots, and a window
        # starting over at slot 0 needs T more that none of them uses.
        capacity = 2 * length + (self.max_windows - 1) * max(steps, default=0)
        while (placements := self._plan(windows, capacity)) is None:
            capacity += length  # ends: with no window starting over, none overwrites another
        self.placements = placements
        self.frames = np.empty((capacity, *frame_shape), np.uint8)
        self._segmented = 0  # windows the segment stage is done with (in order)
        self.peak = 0  # the most windows in flight at once
        self._cond = threading.Condition()

    def _plan(self, windows: list[Window], capacity: int) -> list[_Placement] | None:
        placements: list[_Placement] = []
        for k, window in enumerate(windows):
            previous: tuple[int, ...] = ()  # the previous window's frames, from ring slot ``before``
            before = begin = 0
            if k:
                previous, before = windows[k - 1].indices, placements[k - 1].begin
                begin = before + window.start - windows[k - 1].start
                if begin + len(window.indices) > capacity:
                    begin = 0
            loads, copies, placed = [], [], {}
            for slot, index in enumerate(window.indices):
                position = begin + slot
                if 0 <= position - before < len(previous) and previous[position - before] == index:
                    placed.setdefault(index, position)  # shared with the previous window, in place
                elif index in placed:  # a padded window repeats its last frame
                    copies.append((position, placed[index]))
                elif index in previous:  # shared, but this window starts over at slot 0
                    copies.append((position, before + previous.index(index)))
                    placed[index] = position
                else:
                    loads.append((position, index))
                    placed[index] = position
            written = [position for position, _ in loads + copies]
            conflict = -1
            for j in range(k - 1, max(-1, k - self.max_windows - 1), -1):
                first, count = placements[j].begin, len(windows[j].indices)
                if any(first <= position < first + count for position in written):
                    conflict = j
                    break
            if k and conflict == k - 1:  # it would overwrite the window it shares frames with
                return None
            need = max(conflict + 1, k - self.max_windows + 1, 0)
            placements.append(_Placement(begin, tuple(loads), tuple(copies), need))
        return placements

    def view(self, window: Window) -> np.ndarray:
        """``window``'s frames, (T, H, W, 3) uint8, read-only (teachers see the ring itself)."""
        begin = self.placements[window.number].begin
        view = self.frames[begin : begin + len(window.indices)]
        view.flags.writeable = False
        return view

    def wait_for_room(self, window: Window) -> None:
        """Wait until ``window``'s frames may be written."""
        need = self.placements[window.number].need
        with self._cond:
            while self._segmented < need:
                if self._stop is None:
                    raise RuntimeError(f"window {window.number} waits for window {need - 1}, which is not done")
                if self._stop.is_set():
                    raise _Stopped
                self._cond.wait(POLL)
            self.peak = max(self.peak, window.number + 1 - self._segmented)

    def segmented(self, window: Window) -> None:
        """The segment stage is done with ``window``'s frames."""
        with self._cond:
            self._segmented = window.number + 1
            self._cond.notify_all()
