"""Pictures of a shard for notebooks and ``labelgen preview`` (needs the ``viz`` extra).

Every function takes an open :class:`~labelgen.shard.reader.Shard` or a shard path and returns a
``matplotlib.figure.Figure`` (built without pyplot, so no global figure is left open). Colours
encode the normalised depth (0 = near, 1 = far) with one colormap throughout.
"""

from __future__ import annotations

from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Iterator

import numpy as np

from labelgen.errors import ShardError
from labelgen.shard.reader import ImageRoot, find_sequence_dir, shard_image_size
from labelgen.labels import FLAG_NAMES
from labelgen.shard.reader import Shard, open_shard
from teachers.base import DepthKind

if TYPE_CHECKING:
    from matplotlib.figure import Figure

CMAP = "turbo"
NO_DEPTH_COLOUR = "0.6"
UNITS = {
    DepthKind.METRIC: "depth (m)",
    DepthKind.RELATIVE_DISPARITY: "relative disparity (larger = nearer)",
    DepthKind.PSEUDO: "pseudo depth (larger = farther)",
}


@contextmanager
def _opened(shard: Shard | str | Path) -> Iterator[Shard]:
    if isinstance(shard, Shard):
        yield shard
    else:
        with open_shard(shard) as opened:
            yield opened


def _require_matplotlib() -> None:
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        raise ImportError("plotting needs matplotlib: pip install 'labelgen[viz]'") from None


def _figure(**kwargs) -> "Figure":
    from matplotlib.figure import Figure

    return Figure(layout="constrained", **kwargs)


def _colormap():
    import matplotlib

    return matplotlib.colormaps[CMAP]


def _raw_at(shard: Shard, norm: float) -> float:
    """The raw depth value that normalises to ``norm``."""
    low, high = shard.norm
    return high - norm * (high - low) if shard.depth_kind.nearer_is_larger else low + norm * (high - low)


def _load_image(shard: Shard, row: int, image_root: ImageRoot) -> tuple[np.ndarray | None, str]:
    """(H, W, 3) uint8 RGB of frame ``row`` (or None) and a note saying why not."""
    from labelgen.errors import DataError
    from labelgen.mot.images import load_rgb

    seq_dir = find_sequence_dir(shard.sequence, shard.attrs.get("source"), image_root)
    if seq_dir is None:
        return None, f"image not found: pass image_root (a folder containing {shard.sequence}/)"
    try:
        return load_rgb(seq_dir / shard.frames["image"][row]), ""
    except DataError as exc:
        return None, f"image not readable: {exc}"


def plot_frame(
    shard: Shard | str | Path, frame_index: int, image_root: ImageRoot = None, width: float = 14.0
) -> "Figure":
    """Frame row ``frame_index``: its image with boxes coloured by soft depth, and its depth map.

    Boxes with a flag set are dashed; boxes without valid depth are grey. Without the image the
    boxes are drawn on a blank canvas with a note; without depth maps the right panel says so.
    ``width`` is the figure width in inches.
    """
    _require_matplotlib()
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import Normalize
    from matplotlib.lines import Line2D
    from matplotlib.patches import Rectangle

    with _opened(shard) as sh:
        if not 0 <= frame_index < sh.num_frames:
            raise ShardError(f"{sh.path}: no frame row {frame_index} (the shard has rows 0..{sh.num_frames - 1})")
        img_w, img_h = shard_image_size(sh.attrs, sh.path)
        inst = sh.frame_instances(frame_index)
        depth_norm = sh.normalised_depth(inst["depth"])
        image, note = _load_image(sh, frame_index, image_root)
        depth_map = sh.depth(frame_index) if sh.has_depth else None
        cmap_norm = Normalize(0.0, 1.0)
        fig = _figure(figsize=(width, width / 2 * img_h / img_w + 1.0))
        ax_img, ax_depth = fig.subplots(1, 2)
        frame_no = int(sh.frames["frame"][frame_index])
        fig.suptitle(f"{sh.sequence} frame {frame_no} (row {frame_index}): {inst.num_rows} instances")
        if image is not None:
            ax_img.imshow(image, extent=(0, img_w, img_h, 0))
        else:
            ax_img.set_facecolor("0.92")
            ax_img.text(img_w / 2, img_h * 0.05, note, ha="center", va="top", wrap=True, fontsize=8,
                        bbox={"facecolor": "white", "edgecolor": "0.5"})
        cmap = _colormap()
        for (x, y, w, h), track, value, flags in zip(
            inst["box"].tolist(), inst["track_id"].tolist(), depth_norm.tolist(), inst["flags"].tolist()
        ):
            colour = cmap(value) if np.isfinite(value) else NO_DEPTH_COLOUR
            style = "--" if flags else "-"
            ax_img.add_patch(Rectangle((x, y), w, h, fill=False, edgecolor=colour, linewidth=1.5, linestyle=style))
            ax_img.text(x, y, str(track), color="white", fontsize=6, va="bottom",
                        bbox={"facecolor": colour, "edgecolor": "none", "pad": 0.5})
            ax_depth.add_patch(Rectangle((x, y), w, h, fill=False, edgecolor="white", linewidth=0.6, linestyle=style))
        ax_img.set_title("gt boxes coloured by soft depth label")
        if depth_map is not None:
            ax_depth.imshow(sh.normalised_depth(depth_map), cmap=CMAP, norm=cmap_norm, extent=(0, img_w, img_h, 0))
            ax_depth.set_title(f"teacher depth map {depth_map.shape[1]}x{depth_map.shape[0]} (normalised)")
        else:
            ax_depth.set_facecolor("0.92")
            ax_depth.text(img_w / 2, img_h / 2, "no depth maps in this shard\n(written without --save-depth)",
                          ha="center", va="center", fontsize=10)
            ax_depth.set_title("teacher depth map")
        for ax in (ax_img, ax_depth):
            ax.set_xlim(0, img_w)
            ax.set_ylim(img_h, 0)
            ax.set_aspect("equal")
            ax.set_xticks([])
            ax.set_yticks([])
        bar = fig.colorbar(ScalarMappable(cmap_norm, CMAP), ax=[ax_img, ax_depth], shrink=0.8, pad=0.01)
        bar.set_ticks([0.0, 0.5, 1.0])
        bar.set_ticklabels([f"near\n{_raw_at(sh, 0.0):.3g}", f"{_raw_at(sh, 0.5):.3g}", f"far\n{_raw_at(sh, 1.0):.3g}"])
        bar.set_label(f"normalised depth (ticks: {sh.depth_kind.value} values)")
        ax_img.legend(
            handles=[
                Line2D([], [], color=cmap(0.1), label="near"),
                Line2D([], [], color=cmap(0.9), label="far"),
                Line2D([], [], color="k", linestyle="--", label="flagged"),
                Line2D([], [], color=NO_DEPTH_COLOUR, label="no valid depth"),
            ],
            loc="lower left", fontsize=7, framealpha=0.8,
        )
    return fig


def plot_track(shard: Shard | str | Path, track_id: int) -> "Figure":
    """One track's soft depth over its frames: raw (top) and normalised (bottom); flagged
    points are marked per flag."""
    _require_matplotlib()
    from matplotlib.ticker import MaxNLocator

    with _opened(shard) as sh:
        inst = sh.instances
        rows = np.flatnonzero(inst["track_id"] == track_id)
        if rows.size == 0:
            ids = np.unique(inst["track_id"])
            raise ShardError(f"{sh.path}: no track {track_id} (tracks: {_preview(ids)})")
        frames = inst["frame"][rows]
        depth = inst["depth"][rows]
        norm = sh.normalised_depth(depth)
        flags = inst["flags"][rows]
        fig = _figure(figsize=(9.0, 5.5))
        ax_raw, ax_norm = fig.subplots(2, 1, sharex=True)
        fig.suptitle(f"{sh.sequence} track {track_id}: {rows.size} frames")
        ax_raw.plot(frames, depth, "-o", markersize=3, label="depth (mean over mask)")
        ax_raw.plot(frames, inst["depth_median"][rows], ":", color="0.4", label="median over mask")
        ax_raw.set_ylabel(UNITS[sh.depth_kind])
        ax_norm.plot(frames, norm, "-o", markersize=3, color="tab:green", label="normalised")
        ax_norm.set_ylim(-0.05, 1.05)
        ax_norm.set_ylabel("normalised (0 = near, 1 = far)")
        ax_norm.set_xlabel("frame")
        ax_norm.xaxis.set_major_locator(MaxNLocator(integer=True))
        markers = ("x", "s", "^")
        for (bit, name), marker in zip(FLAG_NAMES.items(), markers):
            hit = (flags & bit) != 0
            if hit.any():
                ax_raw.plot(frames[hit], depth[hit], marker, color="tab:red", linestyle="none", label=f"flag: {name}")
                ax_norm.plot(frames[hit], norm[hit], marker, color="tab:red", linestyle="none")
        ax_raw.legend(fontsize=7)
        ax_norm.legend(fontsize=7)
    return fig


def _preview(ids: np.ndarray, limit: int = 10) -> str:
    shown = ", ".join(str(i) for i in ids[:limit].tolist())
    return shown + (f", ... ({ids.size} in all)" if ids.size > limit else "")


def plot_distributions(shard: Shard | str | Path) -> "Figure":
    """The shard's label distributions: raw and normalised depth, mean histogram, flag counts."""
    _require_matplotlib()
    with _opened(shard) as sh:
        inst = sh.instances
        depth = inst["depth"]
        valid = np.isfinite(depth)
        norm = sh.normalised_depth(depth)
        fig = _figure(figsize=(11.0, 7.0))
        (ax_raw, ax_norm), (ax_hist, ax_flags) = fig.subplots(2, 2)
        fig.suptitle(f"{sh.sequence}: {depth.size} instances, {sh.num_frames} frames, depth_kind={sh.depth_kind.value}")
        ax_raw.hist(depth[valid], bins=40, color="tab:blue")
        ax_raw.set_xlabel(UNITS[sh.depth_kind])
        ax_raw.set_ylabel("instances")
        ax_raw.set_title("soft depth labels")
        ax_norm.hist(norm[valid], bins=40, range=(0.0, 1.0), color="tab:green")
        ax_norm.set_xlabel("normalised (0 = near, 1 = far)")
        ax_norm.set_title(f"normalised with [{sh.norm[0]:.3g}, {sh.norm[1]:.3g}]")
        hist = inst["depth_hist"][valid]
        mean_hist = hist.mean(axis=0) if hist.size else np.zeros(inst["depth_hist"].shape[1])
        ax_hist.bar(np.arange(mean_hist.size), mean_hist, color=_colormap()(np.linspace(0.05, 0.95, mean_hist.size)))
        ax_hist.set_xticks(np.arange(mean_hist.size))
        ax_hist.set_xlabel("histogram bin (near -> far)")
        ax_hist.set_ylabel("mean fraction")
        ax_hist.set_title("mean per-instance depth histogram")
        flags = inst["flags"]
        names = ["none"] + list(FLAG_NAMES.values()) + ["no valid depth"]
        counts = [int(np.count_nonzero(flags == 0))]
        counts += [int(np.count_nonzero(flags & bit)) for bit in FLAG_NAMES]
        counts.append(int(np.count_nonzero(~valid)))
        bars = ax_flags.bar(names, counts, color=["tab:green", "tab:orange", "tab:red", "tab:purple", "0.5"])
        ax_flags.bar_label(bars, fontsize=8)
        ax_flags.set_ylabel("instances")
        ax_flags.set_title("flags")
        ax_flags.tick_params(axis="x", labelrotation=20, labelsize=8)
    return fig
