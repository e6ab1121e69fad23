"""Streaming statistics in bounded memory for the label QA: top-k, reservoirs, fixed histograms,
and rank correlation."""

from __future__ import annotations

import heapq
import itertools
from typing import Any

import numpy as np


class TopK:
    """The ``k`` records with the largest score (ties: first seen); bounded memory."""

    def __init__(self, k: int) -> None:
        self.k = k
        self._heap: list[tuple[float, int, dict]] = []
        self._count = itertools.count()

    def push(self, score: float, record: dict) -> None:
        if not np.isfinite(score):
            return
        item = (float(score), -next(self._count), record)
        if len(self._heap) < self.k:
            heapq.heappush(self._heap, item)
        elif item[:2] > self._heap[0][:2]:
            heapq.heapreplace(self._heap, item)

    def would_keep(self, score: float) -> bool:
        return len(self._heap) < self.k or score > self._heap[0][0]

    def items(self) -> list[dict]:
        return [rec for _, _, rec in sorted(self._heap, key=lambda t: (t[0], t[1]), reverse=True)]


class Reservoir:
    """A uniform sample of at most ``capacity`` values of a stream (exact while it holds all of
    them), for dataset-level quantiles in bounded memory. Deterministic (seeded)."""

    def __init__(self, capacity: int = 100_000, seed: int = 0) -> None:
        self.capacity = capacity
        self.seen = 0
        self._data = np.zeros(0, np.float64)
        self._rng = np.random.default_rng(seed)

    def add(self, values: np.ndarray) -> None:
        values = np.asarray(values, np.float64).ravel()
        values = values[np.isfinite(values)]
        if values.size == 0:
            return
        room = self.capacity - self._data.size
        if room > 0:
            take = values[:room]
            self._data = np.concatenate([self._data, take])
            self.seen += take.size
            values = values[room:]
        if values.size:
            # Algorithm R, vectorised: item number i (0-based, i >= capacity) replaces slot j ~ U[0, i] if j < capacity.
            numbers = self.seen + np.arange(values.size)
            slots = (self._rng.random(values.size) * (numbers + 1)).astype(np.int64)
            keep = slots < self.capacity
            self._data[slots[keep]] = values[keep]  # repeated slots: the later item wins
            self.seen += values.size

    @property
    def exact(self) -> bool:
        return self.seen == self._data.size

    def quantile(self, q: float) -> float | None:
        return float(np.quantile(self._data, q)) if self._data.size else None

    def median(self) -> float | None:
        return self.quantile(0.5)


def step_bins() -> np.ndarray:
    """Histogram edges for changes in normalised units: 0, then log-spaced 1e-5 .. 1."""
    return np.concatenate([[0.0], np.logspace(-5, 0, 51)])


BINS = {
    "step": step_bins(),
    "corr": np.linspace(-1.0, 1.0, 41),
    "fill": np.linspace(0.0, 1.5, 61),
}


def histogram(values: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Counts over ``edges``, values beyond them in the end bins, non-finite values left out."""
    values = np.asarray(values, np.float64)
    values = values[np.isfinite(values)]
    clipped = np.clip(values, edges[0], edges[-1])
    return np.histogram(clipped, bins=edges)[0].astype(np.int64)


def average_ranks(values: np.ndarray) -> np.ndarray:
    """1-based ranks, tied values sharing the mean of the ranks they span."""
    values = np.asarray(values, np.float64)
    order = np.argsort(values, kind="stable")
    ordered = values[order]
    n = ordered.size
    starts = np.flatnonzero(np.concatenate([[True], ordered[1:] != ordered[:-1]]))
    ends = np.concatenate([starts[1:], [n]])  # exclusive
    mean_rank = (starts + ends + 1) / 2.0  # ranks start+1 .. end, averaged
    ranks = np.empty(n, np.float64)
    ranks[order] = np.repeat(mean_rank, ends - starts)
    return ranks


def spearman(a: np.ndarray, b: np.ndarray) -> float | None:
    """Spearman's rank correlation (Pearson's of the average ranks); None if either is constant."""
    return pearson(average_ranks(a), average_ranks(b))


def pearson(ra: np.ndarray, rb: np.ndarray) -> float | None:
    ra = ra - ra.mean()
    rb = rb - rb.mean()
    denom = float(np.sqrt((ra * ra).sum() * (rb * rb).sum()))
    if denom == 0.0:
        return None
    return float((ra * rb).sum() / denom)


def json_float(value: Any) -> float | None:
    """A JSON-safe float (None for NaN/Inf/None)."""
    if value is None:
        return None
    value = float(value)
    return value if np.isfinite(value) else None
