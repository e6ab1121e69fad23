"""The report's figures (matplotlib, Agg, no pyplot: PNG bytes) and outlier thumbnails (OpenCV)."""

from __future__ import annotations

import io
from pathlib import Path

import cv2
import numpy as np

from labelgen.mot.images import FrameCache
from labelgen.qa.aggregate import DatasetQA
from labelgen.qa.stats import BINS
from labelgen.shard.reader import find_sequence_dir

DPI = 100
WIDTH = 11.5  # inches: 1150 px figures
PALETTE = ["#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#17becf"]


def require_matplotlib() -> None:
    from labelgen.errors import ConfigError

    try:
        import matplotlib  # noqa: F401
    except ImportError:
        raise ConfigError("labelgen qa draws its figures with matplotlib: pip install 'labelgen[viz]'") from None


def _figure(height: float, ncols: int):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(WIDTH, height), layout="constrained", dpi=DPI)
    FigureCanvasAgg(fig)  # rendered with Agg, no pyplot and no global figure
    axes = fig.subplots(1, ncols, squeeze=False)[0]
    for ax in axes:
        ax.grid(True, alpha=0.3, linewidth=0.6)
        ax.tick_params(labelsize=9)
        for side in ("top", "right"):
            ax.spines[side].set_visible(False)
    return fig, axes


def png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI)
    return buf.getvalue()


def _log_hist(ax, counts: np.ndarray, colour: str, label: str, density: bool = False) -> None:
    """A histogram over BINS['step'] on a log x axis; the [0, 1e-5) bin is drawn left of 1e-5, ticked "0"."""
    from matplotlib.ticker import FixedLocator, NullLocator

    edges = BINS["step"].copy()
    edges[0] = edges[1] / 10  # the [0, 1e-5) bin: one decade wide, ticked "0"
    total = counts.sum()
    values = counts / total if density and total else counts
    ax.stairs(values, edges, color=colour, label=label, linewidth=1.6)
    ax.set_xscale("log")
    ax.xaxis.set_major_locator(FixedLocator([10 ** -5.5, 1e-4, 1e-3, 1e-2, 1e-1, 1.0]))
    ax.xaxis.set_minor_locator(NullLocator())  # minor log ticks cost seconds of text layout
    ax.set_xticklabels(["0", "1e-4", "0.001", "0.01", "0.1", "1"])
    ax.set_xlim(edges[0], 1.0)


def temporal(ds: DatasetQA) -> bytes | None:
    if not ds.hist["step"].sum():
        return None
    fig, (a, b) = _figure(3.8, 2)
    _log_hist(a, ds.hist["step"], PALETTE[0], "all steps")
    p95 = ds.metrics.get("temporal_change_p95")
    if p95:
        a.axvline(p95, color="0.3", linestyle="--", linewidth=1)
        a.text(p95, a.get_ylim()[1] * 0.95, f" p95 {p95:.3g}", fontsize=9, va="top")
    a.set_xlabel("|change of normalised depth| between consecutive frames of a track")
    a.set_ylabel("steps")
    a.set_title("frame-to-frame change (all tracks)", fontsize=11)
    for k, t in enumerate(ds.worst_tracks.items()):
        frames = np.asarray(t["frames"], np.float64)
        vals = np.asarray([np.nan if v is None else v for v in t["depth_norm"]], np.float64)
        b.plot(frames, vals, "-o" if frames.size <= 120 else "-", markersize=2.5, linewidth=1.2, color=PALETTE[k % len(PALETTE)],
               label=f"{t['sequence']} #{t['track']} (mean {t['mean_change']:.3g})")
    from matplotlib.ticker import MaxNLocator

    b.xaxis.set_major_locator(MaxNLocator(integer=True))
    b.set_xlabel("frame")
    b.set_ylabel("normalised depth (0 = near)")
    b.set_title("the jitteriest tracks over time", fontsize=11)
    if ds.worst_tracks.items():
        b.legend(fontsize=8, loc="best", framealpha=0.85)
    return png(fig)


def seams(ds: DatasetQA) -> bytes | None:
    if ds.any_clips and not ds.hist["boundary"].sum() and not ds.window_series.items():
        if not ds.hist["spread"].sum():
            return None
        fig, (a,) = _figure(3.4, 1)
        _log_hist(a, ds.hist["spread"], PALETTE[4], "instances")
        a.set_xlabel("max - min of a box's clip targets across the clips that hold it (normalisation range = 1)")
        a.set_ylabel("instances")
        a.set_title("deptr-mot: spread of each box's targets across clips", fontsize=11)
        return png(fig)
    series = [w for w in ds.window_series.items() if len(w["starts"]) > 1]
    has_boundary = bool(ds.hist["boundary"].sum())
    if not has_boundary and not series:
        return None  # one window per sequence: nothing to show (the report says so)
    fig, axes = _figure(3.8, 3 if has_boundary else 1)
    if has_boundary:
        a, b, c = axes
        _log_hist(a, ds.hist["within"], PALETTE[0], "within a window region", density=True)
        _log_hist(a, ds.hist["boundary"], PALETTE[1], "across a window boundary", density=True)
        a.legend(fontsize=8)
        a.set_xlabel("|change of normalised depth|")
        a.set_ylabel("share of steps")
        a.set_title("boundary vs within-window steps", fontsize=11)
        has = ds.offset_n > 0
        pos = np.flatnonzero(has)
        mean = ds.offset_sum[has] / ds.offset_n[has]
        from matplotlib.ticker import MaxNLocator

        b.bar(pos, mean, color=[PALETTE[1] if p == 0 else PALETTE[0] for p in pos], width=0.8)
        b.xaxis.set_major_locator(MaxNLocator(nbins=10, integer=True))
        b.set_xlabel("step position in its window region (0 = the boundary)")
        b.set_ylabel("mean |change|")
        b.set_title("a seam is a spike at 0", fontsize=11)
    else:
        (c,) = axes
    c2 = c.twinx()
    for k, w in enumerate(series):
        colour = PALETTE[k % len(PALETTE)]
        c.plot(w["starts"], [np.nan if v is None else v for v in w["scale"]], "-o", markersize=3, color=colour,
               label=w["sequence"])
        c2.plot(w["starts"], [np.nan if v is None else v for v in w["shift"]], ":", color=colour)
    c.set_xlabel("window start frame")
    c.set_ylabel("scale (solid)")
    c2.set_ylabel("shift (dotted)")
    c2.tick_params(labelsize=9)
    c.set_title("stored per-window scale / shift", fontsize=11)
    if series:
        c.legend(fontsize=7, loc="best")
    return png(fig)


def geometry(ds: DatasetQA) -> bytes | None:
    if not ds.hist["corr"].sum():
        return None
    fig, (a, b) = _figure(3.4, 2)
    edges = BINS["corr"]
    colours = [PALETTE[1] if e < 0 else PALETTE[2] for e in edges[:-1]]
    a.bar(edges[:-1], ds.hist["corr"], width=np.diff(edges), align="edge", color=colours, edgecolor="white", linewidth=0.4)
    med = ds.metrics.get("geometry_corr_median")
    if med is not None:
        a.axvline(med, color="0.2", linestyle="--", linewidth=1)
        a.text(med, a.get_ylim()[1] * 0.95, f" median {med:+.2f} ", fontsize=9, va="top", ha="right" if med > 0 else "left")
    a.set_xlim(-1.02, 1.02)
    a.set_xlabel("per-frame rank correlation: box bottom vs nearness (+1 = lower is nearer)")
    a.set_ylabel("frames")
    a.set_title("geometry sanity", fontsize=11)
    seqs = [(q.sequence, q.metrics.get("geometry_corr_median")) for q in ds.sequences]
    seqs = sorted([s for s in seqs if s[1] is not None], key=lambda s: s[1])[:30]
    if seqs:
        names, vals = zip(*seqs)
        b.barh(range(len(vals)), vals, color=[PALETTE[1] if v < 0.5 else PALETTE[2] for v in vals])
        b.set_yticks(range(len(vals)), names, fontsize=8 if len(vals) < 15 else 6)
        b.axvline(0.5, color="0.4", linestyle=":", linewidth=1)
        b.set_xlim(min(-0.1, min(vals) - 0.05), 1.05)
        b.set_ylim(max(len(vals), 6) - 0.5, -0.5)  # thin bars for a few sequences, weakest on top
    b.set_xlabel("median per-frame correlation (weakest first)")
    b.set_title("per sequence", fontsize=11)
    return png(fig)


def masks(ds: DatasetQA) -> bytes | None:
    rows = [r for r in ds.per_class() if r["fill_median"] is not None]
    if not rows and not ds.hist["gap"].sum():
        return None
    fig, (a, b) = _figure(3.4, 2)
    if rows:
        stats = [{"label": f"class {r['class']}\n({r['with_mask']})", "whislo": r["fill_p05"], "q1": r["fill_p25"],
                  "med": r["fill_median"], "q3": r["fill_p75"], "whishi": r["fill_p95"], "fliers": []} for r in rows]
        style = {"showfliers": False, "patch_artist": True, "boxprops": {"facecolor": "#c6dbef"},
                 "medianprops": {"color": PALETTE[1]}}
        try:
            a.bxp(stats, orientation="horizontal", **style)  # matplotlib >= 3.10
        except TypeError:
            a.bxp(stats, vert=False, **style)
        a.tick_params(axis="y", labelsize=8)
    a.set_xlabel("mask pixels / box area (whiskers: 5th and 95th percentile)")
    a.set_title("mask fill per class", fontsize=11)
    if ds.hist["gap"].sum():
        _log_hist(b, ds.hist["gap"], PALETTE[3], "instances")
    b.set_xlabel("|mean - median| of the depth over the mask (normalisation range = 1)")
    b.set_ylabel("instances")
    b.set_title("where the mask held two depths", fontsize=11)
    return png(fig)


# -- thumbnails ------------------------------------------------------------------------------


def image_cache(capacity: int = 16) -> FrameCache:
    """A few decoded frames (BGR) by path for the thumbnails; None for an image that cannot be read."""
    return FrameCache(lambda path: cv2.imread(str(path), cv2.IMREAD_COLOR) if Path(path).is_file() else None, capacity)


def thumbnail(record: dict, cache: FrameCache, image_root, height: int = 120) -> tuple[bytes | None, str]:
    """PNG of the frame around ``record``'s box (box outline, label written below), or None and why."""
    source = record.get("source") or None
    seq_dir = find_sequence_dir(record["sequence"], source, image_root)
    if seq_dir is None:
        return None, "image not found (pass --image-root)"
    image = cache.get(seq_dir / record["image"])
    if image is None:
        return None, f"cannot read {record['image']}"
    x, y, w, h = record["box"]
    if not np.all(np.isfinite([x, y, w, h])):
        return None, "box not finite"
    img_h, img_w = image.shape[:2]
    margin_y = max(0.25 * h, 10.0)
    margin_x = max(0.25 * w, 10.0, (0.8 * (h + 2 * margin_y) - w) / 2)  # crops at least 0.8 as wide as high
    x0, y0 = int(max(0, np.floor(x - margin_x))), int(max(0, np.floor(y - margin_y)))
    x1, y1 = int(min(img_w, np.ceil(x + w + margin_x))), int(min(img_h, np.ceil(y + h + margin_y)))
    if x1 <= x0 or y1 <= y0:
        return None, "box outside the image"
    crop = image[y0:y1, x0:x1].copy()
    zoom = height / crop.shape[0]
    if crop.shape[1] * zoom > 2.2 * height:
        zoom = 2.2 * height / crop.shape[1]
    size = (max(1, round(crop.shape[1] * zoom)), max(1, round(crop.shape[0] * zoom)))
    crop = cv2.resize(crop, size, interpolation=cv2.INTER_AREA if zoom < 1 else cv2.INTER_LINEAR)
    p0 = (int(round((x - x0) * zoom)), int(round((y - y0) * zoom)))
    p1 = (int(round((x + w - x0) * zoom)), int(round((y + h - y0) * zoom)))
    cv2.rectangle(crop, p0, p1, (255, 255, 255), 3, cv2.LINE_AA)
    cv2.rectangle(crop, p0, p1, (40, 40, 230), 1, cv2.LINE_AA)
    norm = record.get("depth_norm")
    text = f"#{record['track']} d={norm:.2f}" if norm is not None else f"#{record['track']} no depth"
    strip = np.full((18, crop.shape[1], 3), 30, np.uint8)
    cv2.putText(strip, text, (3, 13), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (255, 255, 255), 1, cv2.LINE_AA)
    out = np.concatenate([crop, strip], axis=0)
    ok, data = cv2.imencode(".png", out)
    return (data.tobytes(), "") if ok else (None, "PNG encoding failed")
