"""``labelgen validate``'s checks beyond the structure (schemas/shard_v2.md, "Validation").

* **contents** (:func:`content_errors`, the default): invariants over the instance and frame
  tables: ordering, duplicates, frames strictly increasing, histogram sums, flag bits, boxes
  finite and within the image, track ids >= 0, the normalisation defined wherever labels are
  (a NaN normalisation with finite labels is an error), the clip targets.
* **deep** (:func:`deep_errors`, ``--deep``): every chunk of every dataset is read (a checksum
  mismatch, a corrupt gzip chunk, a truncated chunk is found), and values are checked against each
  other and against plausible ranges.
"""

from __future__ import annotations

import json
from typing import Any

import h5py
import numpy as np

from labelgen.labels import FLAG_EMPTY_MASK, FLAG_NAMES
from labelgen.shard.layout import READ_ERRORS, check_feature_scales, decode_attr, read_or_report, why

KNOWN_FLAGS = sum(FLAG_NAMES)  # every bit labelgen.labels defines (0-2); any other is an error

# --deep plausibility limits (schemas/shard_v2.md, "Validation")
METRIC_MAX = 1e4  # metres: a metric depth d must satisfy 0 < d < METRIC_MAX (labels), 0 <= d (maps)
VALUE_MAX = 1e6  # |d| of relative disparity and pseudo depth
RELATIVE_SLACK = 0.05  # stitched relative disparity may dip below 0 by this fraction of depth_norm_high
HIST_TOLERANCE = 1e-3  # float32 histogram rows sum to 1 within this
BLOCK_BYTES = 64 << 20  # --deep reads datasets in blocks of whole chunks of about this size


# ---------------------------------------------------------------------------------- contents


def _tables(f: h5py.File, errors: list[str]) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]] | None:
    inst = {k: read_or_report(f, f"instances/{k}", errors) for k in f["instances"]}
    frames = {k: read_or_report(f, f"frames/{k}", errors) for k in ("frame", "instance_start", "instance_count")}
    if any(v is None for v in (*inst.values(), *frames.values())):
        return None
    return inst, frames  # type: ignore[return-value]


def content_errors(f: h5py.File) -> list[str]:
    """The default ``validate`` checks beyond :func:`structure_errors` (run on a file that passes it)."""
    errors: list[str] = []
    try:
        tables = _tables(f, errors)
        if tables is None:
            return errors
        errors += _check_contents(f, *tables)
        errors += check_feature_scales(f)
        if "clips" in f and "trainer" in f:  # the clip part
            errors += _check_trainer_contents(f)
    except READ_ERRORS as exc:
        errors.append(f"cannot read: {why(exc)}")
    return errors


def _norm(f: h5py.File) -> tuple[float, float, str]:
    return float(f.attrs["depth_norm_low"]), float(f.attrs["depth_norm_high"]), str(decode_attr(f.attrs["depth_kind"]))


def _check_contents(f: h5py.File, inst: dict[str, np.ndarray], frames: dict[str, np.ndarray]) -> list[str]:
    """Invariants beyond types and shapes: ordering, histogram sums, flags, boxes, normalisation."""
    from labelgen.labels import normalise
    from teachers.base import DepthKind

    errors: list[str] = []
    n = inst["frame"].shape[0]
    order = np.lexsort((inst["track_id"], inst["frame"]))
    if np.any(order != np.arange(n)):
        errors.append("instances are not sorted by (frame, track_id)")
    key = np.stack([inst["frame"], inst["track_id"]], 1)
    if n and np.unique(key, axis=0).shape[0] != n:
        errors.append("instances has duplicate (frame, track_id) rows")
    if np.any(inst["track_id"] < 0):
        errors.append("instances/track_id has negative ids")
    count = frames["instance_count"]
    if np.any(np.repeat(frames["frame"], count) != inst["frame"]):
        errors.append("instances/frame disagrees with the frame rows that point to it")
    if np.any(np.diff(frames["frame"]) <= 0):
        errors.append("frames/frame is not strictly increasing")
    hist = inst["depth_hist"]
    sums = hist.sum(1)
    if (
        not np.all(np.isfinite(hist))
        or np.any(hist < -1e-6)
        or np.any((np.abs(sums - 1) > HIST_TOLERANCE) & (np.abs(sums) > 1e-6))
    ):
        errors.append("instances/depth_hist rows must be non-negative and sum to 1 (or 0 without valid depth)")
    if np.any(inst["flags"] & ~np.uint8(KNOWN_FLAGS)):
        errors.append(f"instances/flags uses bits other than 0-{KNOWN_FLAGS.bit_length() - 1}")
    if np.any(inst["mask_pixels"] < 0):
        errors.append("instances/mask_pixels has negative counts")
    empty = (inst["flags"] & FLAG_EMPTY_MASK).astype(bool)
    if np.any(empty != (inst["mask_pixels"] == 0)):
        errors.append("instances/flags bit 0 (empty mask) must be set exactly where mask_pixels == 0")
    box = inst["box"]
    if n and not np.all(np.isfinite(box)):
        errors.append("instances/box has non-finite coordinates")
    elif n and (np.any(box[:, 2:] <= 0) or np.any(box[:, :2] < 0)):
        errors.append("instances/box has non-positive width/height or negative x/y")
    size = f.attrs["image_size"]
    if n and np.all(np.isfinite(box)):
        if np.any(box[:, 0] + box[:, 2] > size[0] + 1e-3) or np.any(box[:, 1] + box[:, 3] > size[1] + 1e-3):
            errors.append("instances/box extends beyond image_size")
    scales, shifts = f.attrs["window_scale"], f.attrs["window_shift"]
    if len(scales) != len(shifts):
        errors.append("window_scale and window_shift have different lengths")
    elif not (np.all(np.isfinite(scales)) and np.all(np.isfinite(shifts))):
        errors.append("window_scale / window_shift hold non-finite values")
    low, high, kind = _norm(f)
    finite = np.isfinite(inst["depth"])
    if finite.any():
        probe = normalise(inst["depth"][finite][:1].astype(np.float32), low, high, DepthKind(kind))
        if not np.all(np.isfinite(probe)):
            why = "high == low, as a constant depth gives" if low == high else "NaN or high < low"
            errors.append(
                f"depth_norm_low/high = ({low:.6g}, {high:.6g}) ({why}): depth_norm is NaN for every instance "
                f"although {int(finite.sum())} labels are finite"
            )
    return errors


def _check_trainer_contents(f: h5py.File) -> list[str]:
    """deptr-mot invariants: every target points at a box of the frame its (clip, slot) names,
    every frame's boxes have one target per clip holding it, and the targets are finite and
    non-negative (0 exactly for an empty mask). The clip table itself is part of the structure."""
    errors: list[str] = []
    length = int(f.attrs["clip_length"])
    rows = f["clips/rows"][()]
    num_frames = f["frames/frame"].shape[0]
    names = json.loads(decode_attr(f.attrs["trainer_inputs"]))
    count = f["frames/instance_count"][()]
    start = f["frames/instance_start"][()]
    row_of_instance = np.repeat(np.arange(num_frames), count)
    per_clip = count[rows].sum()
    fmt = decode_attr(f.attrs["feature_format"])
    for name in names:
        g = f[f"trainer/{name}"]
        where = f"trainer/{name}"
        cols = {k: read_or_report(f, f"{where}/targets/{k}", errors) for k in ("clip", "slot", "instance", "depth")}
        area = read_or_report(f, f"{where}/mask_area", errors)
        if any(v is None for v in cols.values()) or area is None:
            continue
        clip, slot, inst, depth = cols["clip"], cols["slot"], cols["instance"], cols["depth"]
        if clip.size != per_clip:
            errors.append(f"{where}/targets has {clip.size} rows, the clips hold {per_clip} boxes")
            continue
        if np.any((clip < 0) | (clip >= rows.shape[0])) or np.any((slot < 0) | (slot >= length)) or np.any(
            (inst < 0) | (inst >= row_of_instance.size)
        ):
            errors.append(f"{where}/targets: clip, slot or instance out of range")
            continue
        if np.any(row_of_instance[inst] != rows[clip, slot]):
            errors.append(f"{where}/targets: an instance is not a box of the frame its (clip, slot) names")
        want = np.concatenate([np.arange(start[r], start[r] + count[r]) for r in rows.ravel()]) if per_clip else inst
        if np.any(inst != want):
            errors.append(f"{where}/targets: rows are not every box of every (clip, slot), in order")
        if not np.all(np.isfinite(depth)) or np.any(depth < 0):
            errors.append(f"{where}/targets/depth: values must be finite and >= 0")
        height, width = (int(v) for v in g.attrs["input_hw"])
        if np.any(area < 0) or np.any(area > height * width):
            errors.append(f"{where}/mask_area: values must lie in [0, {height * width}]")
        elif np.any((area[inst] == 0) & (depth != 0)):
            errors.append(f"{where}/targets/depth: an empty mask must give 0, as the trainer computes")
        for sub, allowed in (("aligned", ("loss-ready", "both")), ("features", ("raw", "both"))):
            if sub in g and len(g[sub]) and fmt not in allowed:
                errors.append(f"{where}: holds {sub}/ maps, which feature_format {fmt} does not write")
    return errors


# ---------------------------------------------------------------------------------- deep


def _datasets(f: h5py.File) -> list[tuple[str, h5py.Dataset]]:
    found: list[tuple[str, h5py.Dataset]] = []
    f.visititems(lambda name, obj: found.append((name, obj)) if isinstance(obj, h5py.Dataset) else None)
    return found


def _blocks(ds: h5py.Dataset) -> list[slice]:
    """Row ranges of whole chunks (about BLOCK_BYTES each) covering ``ds``'s first axis."""
    rows = ds.shape[0]
    per_row = max(1, int(np.prod(ds.shape[1:], dtype=np.int64)) * ds.dtype.itemsize)
    step = max(1, BLOCK_BYTES // per_row)
    if ds.chunks:
        step = max(ds.chunks[0], step // ds.chunks[0] * ds.chunks[0])
    return [slice(i, min(i + step, rows)) for i in range(0, rows, step)]


class _MapCheck:
    """Range checks of one dense map dataset, block by block; one message per problem."""

    def __init__(self, name: str, what: str, kind: str, high: float) -> None:
        self.name, self.what, self.kind = name, what, kind
        self.slack = RELATIVE_SLACK * abs(high) if np.isfinite(high) else 0.0
        self.problems: dict[str, int] = {}

    def add(self, block: np.ndarray) -> None:
        values = block.astype(np.float32, copy=False)
        if self.what == "features":
            self._count("non-finite values", ~np.isfinite(values))
            return
        self._count("infinite values", np.isinf(values))
        finite = values[np.isfinite(values)]
        if self.kind == "metric":
            self._count(f"metric depth outside [0, {METRIC_MAX:g}) m", (finite < 0) | (finite >= METRIC_MAX))
        elif self.kind == "relative_disparity":
            self._count(f"relative disparity below 0 (beyond {self.slack:.3g}) or above {VALUE_MAX:g}",
                        (finite < -self.slack) | (finite > VALUE_MAX))
        else:
            self._count(f"pseudo depth beyond +-{VALUE_MAX:g}", np.abs(finite) > VALUE_MAX)

    def _count(self, problem: str, hits: np.ndarray) -> None:
        k = int(np.count_nonzero(hits))
        if k:
            self.problems[problem] = self.problems.get(problem, 0) + k

    def messages(self) -> list[str]:
        return [f"{self.name}: {k} {problem}" for problem, k in self.problems.items()]


def _map_kind(name: str) -> str | None:
    parts = name.split("/")
    if name == "depth" or (parts[0] == "trainer" and parts[-1] == "depth" and len(parts) == 3):
        return "depth"
    if parts[0] == "features" or (parts[0] == "trainer" and len(parts) == 4 and parts[2] in ("aligned", "features")):
        return "features"
    return None


def deep_errors(f: h5py.File) -> list[str]:
    """``validate --deep``: every chunk of every dataset read, and values checked (schemas/shard_v2.md).

    * every dataset is read whole, in blocks of chunks: an unreadable chunk (checksum mismatch,
      corrupt gzip stream, truncated data) is an error naming the dataset and its rows;
    * labels (``instances/``): ``depth`` and ``depth_median`` finite wherever ``mask_pixels``
      > 0 (deptr-mot: ``depth`` finite everywhere, 0 for an empty mask); finite labels within
      the kind's range: metric 0 < d < 1e4 m; relative disparity >= -5 % of depth_norm_high
      (stitched windows may dip below 0) and <= 1e6; pseudo |d| <= 1e6; ``depth_hist`` rows sum to
      1 wherever the label is finite (0 where it is not); ``visibility`` finite in [0, 1];
      ``mask_pixels`` at most the image's pixels (default profile); metric normalisation
      constants within [0, 1e4);
    * depth maps (``depth``, ``trainer/<input>/depth``): no infinite value; finite values
      within the kind's range (metric: [0, 1e4) m, 0 and NaN meaning no reading);
    * feature maps (``features/``, ``trainer/<input>/aligned|features``): finite (bfloat16
      decoded first; int8 maps are finite by construction, their scales are checked by contents).
    """
    errors: list[str] = []
    try:
        low, high, kind = _norm(f)
        for name, ds in _datasets(f):
            errors += _read_every_chunk(name, ds, kind, high)
        tables = _tables(f, [])
        if tables is not None:
            errors += _check_labels(f, tables[0], low, high, kind)
    except READ_ERRORS as exc:
        errors.append(f"cannot read: {why(exc)}")
    return errors


def _read_every_chunk(name: str, ds: h5py.Dataset, kind: str, high: float) -> list[str]:
    if ds.shape is None:
        return []  # an empty (null dataspace) dataset: nothing to read
    if ds.ndim == 0 or ds.shape[0] == 0:
        try:
            ds[()]
        except READ_ERRORS as exc:
            return [f"{name}: cannot read: {why(exc)}"]
        return []
    bfloat16 = ds.dtype == np.uint16 and decode_attr(ds.attrs.get("encoding")) == "bfloat16"
    what = _map_kind(name) if ds.dtype.kind == "f" or bfloat16 else None
    check = _MapCheck(name, what, kind, high) if what else None
    bad: list[str] = []
    blocks = _blocks(ds)
    step = ds.chunks[0] if ds.chunks else 1
    for rows in blocks:
        try:
            parts = [ds[rows]]
        except READ_ERRORS:  # find the chunks at fault, one chunk row at a time
            parts = []
            for i in range(rows.start, rows.stop, step):
                part = slice(i, min(i + step, rows.stop))
                try:
                    parts.append(ds[part])
                except READ_ERRORS as exc:
                    bad.append(f"rows {part.start}..{part.stop - 1}: {why(exc)}")
        if check is not None:
            for block in parts:
                check.add((block.astype(np.uint32) << np.uint32(16)).view(np.float32) if bfloat16 else block)
    out = check.messages() if check is not None else []
    if bad:
        chunks = -(-ds.shape[0] // step)
        more = f" ({len(bad)} of {chunks} chunk rows; first: {bad[0]})" if len(bad) > 1 else f" ({bad[0]})"
        out.insert(0, f"{name}: cannot read every chunk{more}")
    return out


def _label_range(kind: str, high: float) -> tuple[str, Any]:
    if kind == "metric":
        return f"outside (0, {METRIC_MAX:g}) m", lambda d: (d <= 0) | (d >= METRIC_MAX)
    if kind == "relative_disparity":
        slack = RELATIVE_SLACK * abs(high) if np.isfinite(high) else 0.0
        return (f"below 0 (beyond {slack:.3g}) or above {VALUE_MAX:g}",
                lambda d: (d < -slack) | (d > VALUE_MAX))
    return f"beyond +-{VALUE_MAX:g}", lambda d: np.abs(d) > VALUE_MAX


def _check_labels(f: h5py.File, inst: dict[str, np.ndarray], low: float, high: float, kind: str) -> list[str]:
    errors: list[str] = []
    deptr = "clips" in f  # clip shards (deptr-mot) label an empty mask with the trainer's 0
    depth, median, pixels = inst["depth"], inst["depth_median"], inst["mask_pixels"]
    has_mask = pixels > 0
    for col, values in (("depth", depth), ("depth_median", median)):
        bad = has_mask & ~np.isfinite(values)
        if bad.any():
            errors.append(f"instances/{col}: {int(bad.sum())} non-finite labels where mask_pixels > 0 (the depth was valid)")
    if deptr:
        if not np.all(np.isfinite(depth)):
            errors.append("instances/depth: deptr-mot labels must be finite (0 for an empty mask)")
        elif np.any(~has_mask & (depth != 0)):
            errors.append("instances/depth: deptr-mot labels must be 0 for an empty mask (flag bit 0), as the trainer")
    labelled = has_mask if deptr else np.isfinite(depth)  # rows with a real label (deptr: 0 for empty)
    what, outside = _label_range(kind, high)
    for col, values in (("depth", depth), ("depth_median", median)):
        rows = labelled & np.isfinite(values)
        k = int(np.count_nonzero(outside(values[rows].astype(np.float64))))
        if k:
            errors.append(f"instances/{col}: {k} {kind} labels {what}")
    sums = inst["depth_hist"].sum(1)
    missing = labelled & np.isfinite(depth) & (np.abs(sums - 1) > HIST_TOLERANCE)
    if missing.any():
        errors.append(
            f"instances/depth_hist: {int(missing.sum())} rows with a finite label do not sum to 1 "
            "(all-zero histograms: the normalisation range is empty)"
        )
    stray = ~np.isfinite(depth) & (np.abs(sums) > 1e-6)
    if stray.any():
        errors.append(f"instances/depth_hist: {int(stray.sum())} rows without a finite label are not all zero")
    vis = inst["visibility"]
    if not np.all(np.isfinite(vis)) or np.any((vis < 0) | (vis > 1)):
        errors.append("instances/visibility: values must be finite and in [0, 1]")
    width, height = (int(v) for v in f.attrs["image_size"])
    if not deptr and np.any(pixels > width * height):
        errors.append(f"instances/mask_pixels: counts above the image's {width * height} pixels")
    if kind == "metric":
        for key, value in (("depth_norm_low", low), ("depth_norm_high", high)):
            if np.isfinite(value) and not 0 <= value < METRIC_MAX:
                errors.append(f"attribute {key}: {value:.6g} m is outside [0, {METRIC_MAX:g}) m")
    return errors


