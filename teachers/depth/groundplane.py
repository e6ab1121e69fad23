"""Stand-in depth teacher ``groundplane``: geometric pseudo-depth of a flat ground seen by a level camera,
its horizon and camera height fitted per sequence from the gt boxes unless given."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from teachers.base import DepthKind, DepthPrediction, DepthTeacher, Option, SequenceInfo, WindowInput

PERSON_HEIGHT = 1.7  # pseudo-metres: the height the fit assumes of every person
DEFAULT_HORIZON = 0.4  # fraction of the image height, when neither given nor fitted
DEFAULT_CAMERA_HEIGHT = 1.6  # pseudo-metres, likewise
MIN_BOXES = 10  # the fewest usable boxes a fit is made from
MIN_VISIBILITY = 0.5  # boxes at least this visible are preferred, when MIN_BOXES of them remain
MAX_PAIRS_POINTS = 1000  # Theil-Sen's pairwise slopes are taken over at most this many boxes
MIN_ROW_GAP = 1.0  # pixels: boxes whose foot rows are closer than this give no slope
HORIZON_RANGE = (-10.0, 1.0)  # [min, max) of the horizon fraction, given or fitted
DEFAULT_MAX_DEPTH = 80.0  # pseudo-metres, when neither given nor fitted
FAR_FACTOR = 2.0  # a fitted clamp is this many times the ground depth under the farthest feet
FAR_QUANTILE = 0.01  # "the farthest feet": this quantile of the foot rows below the horizon


@dataclass(frozen=True)
class GroundFit:
    """The horizon (fraction of the image height, negative above the image) and camera height
    (pseudo-metres) a sequence is labelled with, and where they came from: ``source`` is
    ``options``, ``gt boxes`` or ``defaults`` (then ``fallback`` says why)."""

    horizon: float
    camera_height: float
    source: str
    boxes: int = 0  # usable gt boxes (not clipped, visible enough where that leaves MIN_BOXES)
    inliers: int = 0  # of those, the ones the robust fit kept
    fitted: tuple[str, ...] = ()
    fallback: str | None = None
    # The clamp: rows above ``clamp_row`` (fraction of the image height, fitted) get the ground depth of
    # that row; None: a constant ``max_depth`` (given, or DEFAULT_MAX_DEPTH).
    clamp_row: float | None = None
    max_depth: float = DEFAULT_MAX_DEPTH

    def clamp(self, focal: float, width: int, height: int) -> float:
        """The largest depth of a (height, width) map: ``max_depth``, or the ground depth at ``clamp_row``."""
        if self.clamp_row is None:
            return self.max_depth
        return focal * width * self.camera_height / ((self.clamp_row - self.horizon) * height)

    def record(self) -> dict[str, Any]:
        """JSON-able record for the teacher's provenance."""
        out: dict[str, Any] = {"horizon": self.horizon, "camera_height": self.camera_height, "source": self.source}
        out |= {"clamp_row": self.clamp_row} if self.clamp_row is not None else {"max_depth": self.max_depth}
        if self.source == "gt boxes":
            out |= {"fitted": list(self.fitted), "boxes": self.boxes, "inliers": self.inliers}
        if self.fallback is not None:
            out |= {"fallback": self.fallback, "boxes": self.boxes}
        return out


def fit_ground(info: SequenceInfo | None, horizon: float | None = None, camera_height: float | None = None,
               max_depth: float | None = None) -> GroundFit:
    """The ground model for a sequence: :func:`fit_line_model` for the horizon and camera height,
    then the clamp: ``max_depth`` if given, else rows above the one whose ground depth is
    ``FAR_FACTOR`` times that under the farthest feet (``FAR_QUANTILE`` of the foot rows below the
    horizon) keep that row's depth, so that only people standing above that row could saturate;
    without boxes below the horizon, ``DEFAULT_MAX_DEPTH``."""
    import dataclasses

    ground = fit_line_model(info, horizon, camera_height)
    if max_depth is not None:
        return dataclasses.replace(ground, max_depth=float(max_depth))
    if info is None or ground.source == "defaults":  # no camera to place a clamp row with
        return ground
    height = info.image_size[1]
    v_h = ground.horizon * height
    foot = (info.boxes[:, 1] + info.boxes[:, 3]).astype(np.float64)
    foot = foot[~info.clipped & np.isfinite(foot) & (foot > v_h)]  # (visibility aside: a gt box covers the whole body)
    if foot.size < MIN_BOXES:
        return ground
    far = float(np.quantile(foot, FAR_QUANTILE, method="lower"))
    clamp_row = (v_h + (far - v_h) / FAR_FACTOR) / height
    return dataclasses.replace(ground, clamp_row=round(clamp_row, 6))


def usable_boxes(info: SequenceInfo) -> np.ndarray:
    """(N,) bool: the boxes a fit reads: not clipped, a height, and visible enough when ``MIN_BOXES``
    of them are (MOT15's visibility -1 leaves none visible: then every unclipped box)."""
    h, foot = info.boxes[:, 3].astype(np.float64), (info.boxes[:, 1] + info.boxes[:, 3]).astype(np.float64)
    usable = ~info.clipped & (h > 0) & np.isfinite(foot)
    visible = usable & (info.visibility >= MIN_VISIBILITY)
    return visible if visible.sum() >= MIN_BOXES else usable


def fit_line_model(info: SequenceInfo | None, horizon: float | None = None, camera_height: float | None = None) -> GroundFit:
    """The horizon and camera height of a sequence: each of ``horizon`` / ``camera_height`` that is
    None is fitted from ``info``'s gt boxes, assuming people ``PERSON_HEIGHT`` tall standing on the ground.

    A box's height h (pixels) is then ``(v_foot - v_horizon) * PERSON_HEIGHT / camera_height``,
    v_foot its bottom row: a robust line fit h = a * v_foot + b gives the horizon row -b / a and the
    camera height PERSON_HEIGHT / a. When the fit fails (too few usable boxes, a <= 0, a horizon
    below the image or outside ``HORIZON_RANGE``), the defaults 0.4 and 1.6 stand in for what was
    not given, and ``fallback`` says why.
    """
    if horizon is not None and camera_height is not None:
        return GroundFit(horizon, camera_height, "options")

    def fallback(reason: str, boxes: int = 0) -> GroundFit:
        h = DEFAULT_HORIZON if horizon is None else horizon
        c = DEFAULT_CAMERA_HEIGHT if camera_height is None else camera_height
        return GroundFit(h, c, "defaults", boxes=boxes, fallback=reason)

    if info is None:
        return fallback("no SequenceInfo given (teacher used outside the pipeline), so no gt boxes")
    height = info.image_size[1]
    boxes = info.boxes.astype(np.float64)
    h, foot = boxes[:, 3], boxes[:, 1] + boxes[:, 3]
    usable = usable_boxes(info)
    n = int(usable.sum())
    if n < MIN_BOXES:
        return fallback(f"{n} usable gt boxes (not clipped at the image border), fewer than {MIN_BOXES}", n)
    h, foot = h[usable], foot[usable]
    if horizon is None and camera_height is None:
        line = _robust_line(foot, h)
        if line is None:
            return fallback("the usable gt boxes' foot rows do not spread: no line to fit", n)
        a, b, inliers = line
        v_h = -b / a if a > 0 else np.nan
    elif camera_height is None:  # horizon given: the slope alone
        v_h = horizon * height
        ahead = foot > v_h
        if ahead.sum() < MIN_BOXES:
            return fallback(f"{int(ahead.sum())} usable gt boxes have their feet below the given horizon, fewer than {MIN_BOXES}", n)
        a, inliers = float(np.median(h[ahead] / (foot[ahead] - v_h))), int(ahead.sum())
    else:  # camera height given: the horizon alone
        a = PERSON_HEIGHT / camera_height
        v_h, inliers = float(np.median(foot - h / a)), n
    if not (np.isfinite(a) and a > 0):
        return fallback(f"fitted slope {a:.4g} is not > 0: box heights do not grow toward the image bottom", n)
    fraction = v_h / height
    if not np.isfinite(fraction):
        return fallback("the fitted horizon is not finite", n)
    low, high = HORIZON_RANGE
    if fraction >= high:
        return fallback(f"fitted horizon {fraction:.4g} of the image height is at or below the image's bottom", n)
    if fraction < low:
        return fallback(f"fitted horizon {fraction:.4g} of the image height is above {low:g} (the option's range)", n)
    fitted = tuple(k for k, v in (("horizon", horizon), ("camera_height", camera_height)) if v is None)
    # Rounded, so that the recorded values given as options reproduce the labels.
    return GroundFit(
        horizon if horizon is not None else round(float(fraction), 6),
        camera_height if camera_height is not None else round(PERSON_HEIGHT / a, 6),
        "gt boxes", boxes=n, inliers=inliers, fitted=fitted,
    )


def _robust_line(x: np.ndarray, y: np.ndarray, rounds: int = 20) -> tuple[float, float, int] | None:
    """(a, b, inliers) of y ~ a * x + b: Theil-Sen on at most ``MAX_PAIRS_POINTS`` points spread
    evenly over x (deterministic), then least squares of the relative residual (y - a x - b) / y
    over the points within 3 robust deviations of the line, refitted until they stay the same.
    None when the x do not spread by ``MIN_ROW_GAP``."""
    order = np.argsort(x, kind="stable")
    pick = order[np.unique(np.linspace(0, len(x) - 1, min(len(x), MAX_PAIRS_POINTS)).round().astype(np.int64))]
    i, j = np.triu_indices(len(pick), 1)
    dx, dy = x[pick][j] - x[pick][i], y[pick][j] - y[pick][i]
    spread = dx >= MIN_ROW_GAP
    if not spread.any():
        return None
    a = float(np.median(dy[spread] / dx[spread]))
    b = float(np.median(y - a * x))
    keep = np.ones(len(x), bool)
    for _ in range(rounds):
        # Relative residuals: people's heights vary by a fraction of themselves. The floor on the
        # scale keeps nearly exact data whole.
        r = (y - (a * x + b)) / y
        scale = max(1.4826 * float(np.median(np.abs(r))), 0.01)
        inside = np.abs(r) <= 3 * scale
        if inside.sum() < 2 or np.ptp(x[inside]) < MIN_ROW_GAP:
            break
        keep = inside
        design = np.stack([x[keep] / y[keep], 1 / y[keep]], axis=1)
        (a_new, b_new), *_unused = np.linalg.lstsq(design, np.ones(int(keep.sum())), rcond=None)
        if float(a_new) == a and float(b_new) == b:
            break
        a, b = float(a_new), float(b_new)
    return a, b, int(keep.sum())


class GroundPlaneDepth(DepthTeacher):
    """Row-only pseudo-depth: a pinhole camera at height ``camera_height`` looking level at flat
    ground, focal length ``focal`` x image width. Row v below the horizon row gets depth
    ``f * camera_height / (v - horizon)``, at most the clamp: ``max_depth`` if given, else the depth
    of a row fitted above the farthest feet (``FAR_FACTOR`` times their ground depth), so that
    far people are not all clamped to one value; rows at or above the horizon get the clamp.
    ``horizon``, ``camera_height`` and the clamp not given are fitted per sequence from its gt
    boxes (:func:`fit_ground`, recorded in the provenance as ``fitted``).
    Ignores the image content entirely: deterministic and free, but no instance detail.
    """

    name = "groundplane"
    description = (
        "STAND-IN: flat-ground camera model, depth grows toward the horizon row, fitted per sequence "
        "from the gt boxes (kind pseudo)"
    )
    stand_in = True
    frames_are_independent = True
    kind = DepthKind.PSEUDO
    options = {
        "horizon": Option(
            float, None,
            "horizon row as a fraction of the image height, negative above the image (a camera looking down); "
            f"default: fitted per sequence from the gt boxes, else {DEFAULT_HORIZON}",
            min=HORIZON_RANGE[0], max=HORIZON_RANGE[1], max_exclusive=True,
        ),
        "camera_height": Option(
            float, None,
            f"camera height above the ground (pseudo-metres; the fit takes people as {PERSON_HEIGHT} tall); "
            f"default: fitted per sequence from the gt boxes, else {DEFAULT_CAMERA_HEIGHT}",
            min=0.0, min_exclusive=True,
        ),
        "focal": Option(float, 1.0, "focal length as a fraction of the image width", min=0.0, min_exclusive=True),
        "max_depth": Option(
            float, None,
            "largest depth (rows at and above the horizon get it); default: the ground depth of a row fitted per "
            f"sequence above the farthest gt feet ({FAR_FACTOR:g} x their depth), else {DEFAULT_MAX_DEPTH:g}",
            min=0.0, min_exclusive=True,
        ),
    }

    def __init__(self, device: str = "cpu", **options) -> None:
        super().__init__(device, **options)
        self._cache: dict[tuple[int, int], np.ndarray] = {}
        self.start_sequence()

    def start_sequence(self) -> None:
        """Fit the ground to ``self.sequence`` (the defaults without one) and forget the maps."""
        c = self.config
        self.ground = fit_ground(self.sequence, c["horizon"], c["camera_height"], c["max_depth"])
        self._cache = {}

    def provenance(self) -> dict[str, Any]:
        record = super().provenance()
        record["fitted"] = self.ground.record()
        if self.ground.clamp_row is not None and self.sequence is not None:  # the clamp at the frames' own size
            record["fitted"]["max_depth"] = round(self.ground.clamp(self.config["focal"], *self.sequence.image_size), 4)
        return record

    def depth_map(self, width: int, height: int) -> np.ndarray:
        """(height, width) float32 pseudo-depth."""
        key = (width, height)
        if key not in self._cache:
            c, ground = self.config, self.ground
            horizon = ground.horizon * height
            rows = np.arange(height, dtype=np.float64) + 0.5
            below = rows - horizon
            with np.errstate(divide="ignore"):
                depth = np.where(below > 0, c["focal"] * width * ground.camera_height / below, np.inf)
            column = np.minimum(depth, ground.clamp(c["focal"], width, height)).astype(np.float32)
            self._cache[key] = np.repeat(column[:, None], width, axis=1)
        return self._cache[key]

    def _predict(self, window: WindowInput, features: tuple[str, ...]) -> DepthPrediction:
        t, h, w, _ = window.images.shape
        return DepthPrediction(np.repeat(self.depth_map(w, h)[None], t, axis=0), self.kind)
