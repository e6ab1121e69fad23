"""``make demo``: synthetic sequence -> shards with each stand-in segmenter -> error table."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from labelgen.labels import count_flagged
from labelgen.pipeline import RunConfig, run_dataset
from labelgen.shard.reader import open_shard
from labelgen.synthetic import make_demo_sequence, truth_labels

DEMO_SEGMENTERS = ("box", "ellipse", "grabcut", "occluder", "file")


@dataclass
class ErrorRow:
    """Soft-label error of one segmenter against the exact labels, in metres."""

    segmenter: str
    instances: int
    mae: float
    median_abs: float
    mean_rel_pct: float
    within_5pct: float  # fraction of instances within 5 % of the truth
    flagged: int
    shard: Path


def label_errors(shard_path: Path, truth: dict[tuple[int, int], float], segmenter: str) -> ErrorRow:
    with open_shard(shard_path) as shard:
        inst = shard.instances
        keys = list(zip(inst["frame"].tolist(), inst["track_id"].tolist()))
        pred = inst["depth"].astype(np.float64)
        flagged = count_flagged(inst["flags"])
    have = np.array([k in truth for k in keys])
    ref = np.array([truth.get(k, np.nan) for k in keys])
    err = np.abs(pred[have] - ref[have])
    rel = err / ref[have]
    return ErrorRow(
        segmenter, int(have.sum()), float(err.mean()), float(np.median(err)),
        float(100 * rel.mean()), float(np.mean(rel <= 0.05)), flagged, shard_path,
    )


def run_demo(out_dir: Path, segmenters: tuple[str, ...] = DEMO_SEGMENTERS, progress: bool = True, **sequence_args) -> list[ErrorRow]:
    """Generate the demo sequence under ``out_dir/data``, label it with exact (``file``) depth
    and each segmenter into ``out_dir/shards/<segmenter>/``, and measure the label error."""
    out_dir = Path(out_dir)
    seq_dir = make_demo_sequence(out_dir / "data", **sequence_args)
    truth = truth_labels(seq_dir)
    rows = []
    for segmenter in segmenters:
        config = RunConfig(depth="file", segmenter=segmenter, window=8, stride=4, save_depth=True)
        shard_dir = out_dir / "shards" / segmenter
        run_dataset(out_dir / "data", shard_dir, config, progress=progress, force=True, keep_going=False)
        rows.append(label_errors(shard_dir / f"{seq_dir.name}.h5", truth, segmenter))
    return rows


def format_table(rows: list[ErrorRow]) -> str:
    head = f"{'segmenter':<10} {'instances':>9} {'MAE m':>7} {'median m':>8} {'rel err %':>9} {'within 5%':>9} {'flagged':>7}"
    lines = [head, "-" * len(head)]
    for r in rows:
        lines.append(
            f"{r.segmenter:<10} {r.instances:>9d} {r.mae:>7.3f} {r.median_abs:>8.3f} "
            f"{r.mean_rel_pct:>9.2f} {100 * r.within_5pct:>8.1f}% {r.flagged:>7d}"
        )
    return "\n".join(lines)
