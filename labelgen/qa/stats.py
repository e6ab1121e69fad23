"""Streaming statistics in bounded memory for the label QA: top-k, reservoirs, fixed histograms,
and rank correlation."""

from __future__ import annotations

import itertools
from typing import Any, Callable, Hashable

import numpy as np


class TopK:
    """The ``k`` records with the largest score (ties: first seen); bounded memory.

    ``key``: a function of a record; then at most one record per key is kept, the one with the
    largest score (the outlier galleries keep one record per (sequence, track): distinct tracks,
    not one track's frames k times). Exact: a key's record dropped to make room scored below the
    ``k`` kept keys, so only a better record of it can come back.
    """

    def __init__(self, k: int, key: Callable[[dict], Hashable] | None = None) -> None:
        self.k = k
        self.key = key
        self._items: dict[Hashable, tuple[float, int, dict]] = {}  # key -> (score, -arrival, record)
        self._count = itertools.count()
        self._low: tuple[Hashable, tuple[float, int, dict]] | None = None  # the lowest kept item, when known

    def _lowest(self) -> tuple[Hashable, tuple[float, int, dict]]:
        if self._low is None:
            self._low = min(self._items.items(), key=lambda kv: kv[1][:2])
        return self._low

    def push(self, score: float, record: dict) -> None:
        if not np.isfinite(score) or self.k <= 0:
            return
        number = next(self._count)
        item = (float(score), -number, record)
        key = number if self.key is None else self.key(record)
        held = self._items.get(key)
        if held is not None:
            if item[:2] > held[:2]:
                self._items[key] = item
                self._low = None
            return
        if len(self._items) < self.k:
            self._items[key] = item
            self._low = None
            return
        low_key, low = self._lowest()
        if item[:2] > low[:2]:
            del self._items[low_key]
            self._items[key] = item
            self._low = None

    def would_keep(self, score: float) -> bool:
        if self.k <= 0:
            return False
        return len(self._items) < self.k or score > self._lowest()[1][0]

    def items(self) -> list[dict]:
        return [rec for _, _, rec in sorted(self._items.values(), key=lambda t: (t[0], t[1]), reverse=True)]


def first_per_group(order: np.ndarray, groups: np.ndarray, k: int) -> np.ndarray:
    """The first ``k`` entries of ``order`` (indices, best first) keeping only the first of each
    group (``groups[order[i]]``): each group's best, the best ``k`` groups, in order."""
    order = np.asarray(order, np.int64)
    if order.size == 0:
        return order
    _, first = np.unique(np.asarray(groups)[order], return_index=True)
    return order[np.sort(first)[:k]]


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
