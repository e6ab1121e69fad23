"""What "degenerate labels" means: the one definition, used by ``labelgen qa``'s default gates and
by ``labelgen run``'s end-of-sequence warnings.

A labelling job can finish without an error and still hold labels nobody should train on: a
depth teacher with a wrong checkpoint that outputs zeros (or one constant), a stand-in whose
clamp (``groundplane``'s ``max_depth``) holds most of the labels, labels frozen along each track.
:func:`label_health` reduces one sequence's labels to a :class:`LabelHealth`;
:meth:`LabelHealth.problems` says, one line each, what is degenerate and the likely cause.

The thresholds live here once (:data:`MAX_SATURATED_RATE` ... and :data:`DEFAULT_GATES`, the
same thresholds written as ``--fail-on`` rules). They are set far from healthy labels (see
docs/qa.md, "Default gates", for the values measured on healthy and degenerate labels): they
catch labels that are plainly broken, not labels that are merely poor.

Pure numpy: no h5py, no torch, nothing of labelgen.qa or labelgen.pipeline.

Example (what ``labelgen run`` does at the end of a sequence)::

    usable = usable_labels(depth, flags, empty_is_placeholder=profile.empty_label_is_placeholder)
    health = label_health(depth, usable, track_id, teacher_range=(low, high))
    for line in health.problems():
        log.warning("%s: %s", sequence, line)
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from labelgen.labels import FLAG_EMPTY_MASK

#: Two labels hold "the same value" when they differ by at most this share of the larger magnitude.
SAME_RTOL = 1e-6
#: Denominator floor of the relative tolerances and of :attr:`LabelHealth.label_spread` (teacher units).
TINY = 1e-12
#: A track is tested for a constant label when it has at least this many usable labels.
MIN_TRACK_LABELS = 3
#: Fewest usable labels :attr:`LabelHealth.label_spread` and :attr:`LabelHealth.saturated_rate`
#: are computed from (below it they are None: too few labels to call anything degenerate).
MIN_LABELS = 2

#: Degenerate: more than this share of the usable labels sits at one extreme value (a clamp).
MAX_SATURATED_RATE = 0.5
#: Degenerate: the labels' relative spread (p95 - p5) / |median| is below this.
MIN_LABEL_SPREAD = 1e-3
#: Degenerate: more than this share of the tested tracks keeps one constant label.
MAX_CONSTANT_TRACK_RATE = 0.5
#: Degenerate: the teacher's depth range (max - min over the normalisation sample) is at most this.
MAX_TEACHER_DEPTH_RANGE = 0.0
#: Degenerate: at least this share of the labels is not usable (1: none is).
MAX_NO_DEPTH_RATE = 1.0

#: The thresholds above as ``(metric, op, threshold)`` rules, op one of > >= < <=; a rule is
#: broken where ``value op threshold`` holds. ``labelgen qa`` applies them as its default gates
#: (metric names as in labelgen.qa.metrics.METRICS); :meth:`LabelHealth.broken` tests them.
DEFAULT_GATES: tuple[tuple[str, str, float], ...] = (
    ("teacher_depth_range", "<=", MAX_TEACHER_DEPTH_RANGE),
    ("no_depth_rate", ">=", MAX_NO_DEPTH_RATE),
    ("label_spread", "<", MIN_LABEL_SPREAD),
    ("saturated_rate", ">", MAX_SATURATED_RATE),
    ("constant_track_rate", ">", MAX_CONSTANT_TRACK_RATE),
)

#: What breaking each default gate means, by metric (for help texts and reports).
GATE_MEANING: dict[str, str] = {
    "teacher_depth_range": "the teacher's depth is one constant value (all zeros: a wrong or missing checkpoint)",
    "no_depth_rate": "no label is usable (no valid depth in any box)",
    "label_spread": "the labels (nearly) do not vary: one constant value",
    "saturated_rate": "most labels sit at one extreme value: a clamp (e.g. groundplane's max_depth)",
    "constant_track_rate": "most tracks keep one constant label along the whole track",
}

_OPS = {">": np.greater, ">=": np.greater_equal, "<": np.less, "<=": np.less_equal}


def usable_labels(depth: np.ndarray, flags: np.ndarray, *, empty_is_placeholder: bool = False,
                  norm: np.ndarray | None = None) -> np.ndarray:
    """(N,) bool: which labels are *usable*: finite (and ``norm``, the normalised label, finite
    when given) and, where ``empty_is_placeholder`` (deptr-mot shards, whose empty masks hold
    the target 0), not an empty mask (:data:`labelgen.labels.FLAG_EMPTY_MASK`)."""
    ok = np.isfinite(np.asarray(depth, np.float64))
    if norm is not None:
        ok &= np.isfinite(np.asarray(norm, np.float64))
    if empty_is_placeholder:
        ok &= (np.asarray(flags) & FLAG_EMPTY_MASK) == 0
    return ok


@dataclass(frozen=True)
class LabelHealth:
    """One sequence's labels, reduced to what says whether they are degenerate. Every field is a
    JSON value (None where it does not apply); :meth:`as_dict` adds the derived rates."""

    instances: int  # labels (instances) in the sequence
    usable: int  # of those, usable (see usable_labels)
    #: share of the usable labels at the sequence's extreme label value: the largest (or the
    #: smallest) usable label, with every label within SAME_RTOL of it; counted only when at least
    #: 2 labels are there (else 0.0), the side with more of them (the largest on a tie). None below
    #: MIN_LABELS usable labels.
    saturated_rate: float | None
    saturated_value: float | None  # that extreme value (teacher units); None when saturated_rate is 0 or None
    saturated_side: str | None  # "largest" or "smallest", as saturated_value
    #: (p95 - p5) / max(|median|, TINY) of the usable labels (teacher units): 0 when every label is
    #: equal. None below MIN_LABELS usable labels.
    label_spread: float | None
    tracks_tested: int  # tracks with at least MIN_TRACK_LABELS usable labels
    constant_tracks: int  # of those, tracks whose usable labels span at most SAME_RTOL of their magnitude
    teacher_depth_min: float | None  # the shard's teacher_depth_min attribute (None: absent or NaN)
    teacher_depth_max: float | None
    all_equal: bool = False  # every usable label holds the same value (within SAME_RTOL), at least MIN_LABELS of them

    @property
    def no_depth_rate(self) -> float | None:
        """Share of the labels that are not usable (None without instances)."""
        return 1.0 - self.usable / self.instances if self.instances else None

    @property
    def constant_track_rate(self) -> float | None:
        """constant_tracks / tracks_tested (None when no track has MIN_TRACK_LABELS usable labels)."""
        return self.constant_tracks / self.tracks_tested if self.tracks_tested else None

    @property
    def teacher_depth_range(self) -> float | None:
        """teacher_depth_max - teacher_depth_min (None when the shard does not record them)."""
        if self.teacher_depth_min is None or self.teacher_depth_max is None:
            return None
        return self.teacher_depth_max - self.teacher_depth_min

    def values(self) -> dict[str, float | None]:
        """The value of each :data:`DEFAULT_GATES` metric."""
        return {"teacher_depth_range": self.teacher_depth_range, "no_depth_rate": self.no_depth_rate,
                "label_spread": self.label_spread, "saturated_rate": self.saturated_rate,
                "constant_track_rate": self.constant_track_rate}

    def broken(self) -> list[tuple[str, str, float]]:
        """The :data:`DEFAULT_GATES` these labels break (a None value breaks nothing)."""
        values = self.values()
        return [g for g in DEFAULT_GATES if values[g[0]] is not None and bool(_OPS[g[1]](values[g[0]], g[2]))]

    def problems(self) -> list[str]:
        """One readable line per degenerate finding (empty when healthy), naming the likely cause.
        A finding another one implies is left out: a constant teacher makes every label equal,
        and equal labels are 100% "saturated" and constant along every track."""
        broken = {g[0] for g in self.broken()}
        out: list[str] = []
        if "teacher_depth_range" in broken:
            if self.teacher_depth_min == 0.0:
                out.append("all teacher depth is 0: check the depth checkpoint (a wrong or missing checkpoint "
                           "can output zeros)")
            else:
                out.append(f"the teacher's depth is one constant value ({self.teacher_depth_min:.6g}) in every "
                           "frame: check the depth checkpoint and its options")
        if "no_depth_rate" in broken:
            out.append(f"none of the {self.instances} labels is usable (no valid depth in any box: NaN, or 0 / "
                       "negative metric depth, which means 'no reading'; in deptr-mot also every mask empty): "
                       "check the depth checkpoint")
        if out:
            return out  # what follows is implied
        if self.all_equal:
            value = self.saturated_value if self.saturated_value is not None else float("nan")
            clamp = ""
            for side, bound in (("largest", self.teacher_depth_max), ("smallest", self.teacher_depth_min)):
                if bound is not None and abs(value - bound) <= SAME_RTOL * max(abs(bound), TINY):
                    example = "e.g. groundplane's max_depth" if side == "largest" else "a floor"
                    clamp = f", the teacher's {side} depth (a clamp, {example}: check the teacher's range options)"
                    break
            out.append(f"labels do not vary (spread 0): all {self.usable} usable labels equal {value:.6g}"
                       + (clamp or ": check the depth teacher (a constant output)"))
            return out
        if "saturated_rate" in broken:
            assert self.saturated_rate is not None and self.saturated_value is not None
            example = "e.g. groundplane's max_depth" if self.saturated_side == "largest" else "a floor"
            out.append(f"{100 * self.saturated_rate:.0f}% of labels equal the {self.saturated_side} label value "
                       f"{self.saturated_value:.6g} (a clamp, {example}: check the teacher's range options)")
        elif "label_spread" in broken:
            out.append(f"labels barely vary (spread {self.label_spread:.3g} < {MIN_LABEL_SPREAD:g}: the middle 90% of "
                       f"them span less than {100 * MIN_LABEL_SPREAD:g}% of their median): check the depth teacher")
        if "constant_track_rate" in broken:
            assert self.constant_track_rate is not None
            out.append(f"{100 * self.constant_track_rate:.0f}% of tracks keep one constant label ({self.constant_tracks} "
                       f"of {self.tracks_tested} with >= {MIN_TRACK_LABELS} usable labels): a label that does not follow "
                       "its track (frozen depth, a clamp, or one depth map reused)")
        return out

    def as_dict(self) -> dict[str, Any]:
        """The fields and the derived rates, as JSON values."""
        return asdict(self) | {"no_depth_rate": self.no_depth_rate, "constant_track_rate": self.constant_track_rate,
                               "teacher_depth_range": self.teacher_depth_range}


def _finite_or_none(value: Any) -> float | None:
    try:
        value = float(value)
    except (TypeError, ValueError):
        return None
    return value if np.isfinite(value) else None


def label_health(
    depth: np.ndarray,
    usable: np.ndarray,
    track_id: np.ndarray,
    teacher_range: tuple[float, float] | None = None,
) -> LabelHealth:
    """The health of one sequence's labels.

    ``depth`` (N,): the labels in the teacher's units (``instances/depth``); ``usable`` (N,) bool
    (:func:`usable_labels`); ``track_id`` (N,); ``teacher_range``: the shard's
    ``(teacher_depth_min, teacher_depth_max)`` attributes, None where the shard lacks them (NaN
    values, a teacher that gave no finite depth, are recorded as None as well).
    """
    depth = np.asarray(depth, np.float64).ravel()
    usable = np.asarray(usable, bool).ravel()
    track_id = np.asarray(track_id).ravel()
    if not depth.size == usable.size == track_id.size:
        raise ValueError(f"label_health: depth, usable and track_id differ in length "
                         f"({depth.size}, {usable.size}, {track_id.size})")
    usable = usable & np.isfinite(depth)
    values = depth[usable]
    n = int(values.size)
    low, high = (None, None) if teacher_range is None else (_finite_or_none(teacher_range[0]), _finite_or_none(teacher_range[1]))

    saturated_rate = saturated_value = saturated_side = label_spread = None
    all_equal = False
    if n >= MIN_LABELS:
        top, bottom = float(values.max()), float(values.min())
        at_top = int(np.count_nonzero(values >= top - SAME_RTOL * max(abs(top), TINY)))
        at_bottom = int(np.count_nonzero(values <= bottom + SAME_RTOL * max(abs(bottom), TINY)))
        count, value, side = (at_top, top, "largest") if at_top >= at_bottom else (at_bottom, bottom, "smallest")
        if count >= 2:
            saturated_rate, saturated_value, saturated_side = count / n, value, side
        else:
            saturated_rate = 0.0
        all_equal = top - bottom <= SAME_RTOL * max(abs(top), abs(bottom), TINY)
        p5, median, p95 = np.quantile(values, [0.05, 0.5, 0.95])
        label_spread = 0.0 if all_equal else float(max(p95 - p5, 0.0) / max(abs(median), TINY))

    tracks_tested = constant_tracks = 0
    if n:
        ids = track_id[usable]
        order = np.argsort(ids, kind="stable")
        ids, ordered = ids[order], values[order]
        starts = np.flatnonzero(np.concatenate([[True], ids[1:] != ids[:-1]]))
        counts = np.diff(np.concatenate([starts, [ids.size]]))
        tested = counts >= MIN_TRACK_LABELS
        if tested.any():
            hi = np.maximum.reduceat(ordered, starts)[tested]
            lo = np.minimum.reduceat(ordered, starts)[tested]
            scale = np.maximum(np.maximum(np.abs(hi), np.abs(lo)), TINY)
            tracks_tested = int(tested.sum())
            constant_tracks = int(np.count_nonzero(hi - lo <= SAME_RTOL * scale))
    return LabelHealth(
        instances=int(depth.size), usable=n, saturated_rate=saturated_rate, saturated_value=saturated_value,
        saturated_side=saturated_side, label_spread=label_spread, tracks_tested=tracks_tested,
        constant_tracks=constant_tracks, teacher_depth_min=low, teacher_depth_max=high, all_equal=bool(all_equal),
    )
