"""``make demo``: synthetic sequence -> shards with each stand-in segmenter -> error table; and
``labelgen demo --profile deptr-mot``: the same kind of sequence -> a deptr-mot shard, offline."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from labelgen.labels import count_flagged
from labelgen.pipeline import DefaultProfile, DeptrMotProfile, RunConfig, run_dataset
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
        config = RunConfig(depth="file", segmenter=segmenter, save_depth=True, profile=DefaultProfile(window=8, stride=4))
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


#: The deptr-mot demo's teachers: both stand-ins (random-weight VDA network, the exact masks on disk).
DEPTR_DEPTH, DEPTR_SEGMENTER = "vda-random", "file"


@dataclass
class DeptrDemo:
    """What ``labelgen demo --profile deptr-mot`` made: the shard and what it holds."""

    data: Path
    shard: Path
    frames: int
    instances: int
    clips: int
    clip_length: int
    clip_interval: int
    inputs: list[tuple[str, tuple[int, int], int, list[str]]]  # (name, (H, W), clip targets, "layer_2 (48, 15, 20)" ...)
    teachers: dict[str, str]  # role -> "name [STAND-IN]"


def run_deptr_demo(out_dir: Path, num_frames: int = 12, seed: int = 0, progress: bool = True) -> DeptrDemo:
    """Label a small synthetic sequence (scene ``seed``) with the deptr-mot profile into ``out_dir/shards``
    with the stand-ins :data:`DEPTR_DEPTH` (its default weights seed) and :data:`DEPTR_SEGMENTER`, at the native
    trainer input (fast on a CPU); returns what the shard holds."""
    out_dir = Path(out_dir)
    seq_dir = make_demo_sequence(out_dir / "data", num_frames=num_frames, width=160, height=120, num_people=6, seed=seed)
    config = RunConfig(depth=DEPTR_DEPTH, segmenter=DEPTR_SEGMENTER, profile=DeptrMotProfile(trainer_inputs=("native",)))
    run_dataset(out_dir / "data", out_dir / "shards", config, progress=progress, force=True, keep_going=False)
    path = out_dir / "shards" / f"{seq_dir.name}.h5"
    with open_shard(path) as shard:
        inputs = []
        for name in shard.trainer_inputs:
            trainer = shard.trainer(name)
            maps = [f"{f} {tuple(trainer.group[f'aligned/{f}'].shape[1:])}" for f in trainer.feature_names("aligned")]
            inputs.append((name, tuple(trainer.input_hw), int(trainer.targets["depth"].size), maps))
        teachers = {role: t["name"] + (" [STAND-IN]" if t.get("stand_in") else "") for role, t in shard.attrs["teachers"].items()}
        return DeptrDemo(out_dir / "data", path, shard.num_frames, int(shard.instances["depth"].shape[0]),
                         int(shard.clip_rows.shape[0]), int(shard.attrs["clip_length"]), int(shard.attrs["clip_interval"]),
                         inputs, teachers)


def format_deptr(demo: DeptrDemo) -> str:
    """The lines ``labelgen demo --profile deptr-mot`` prints."""
    lines = [
        f"Synthetic sequence: {demo.data}   ({demo.frames} frames)",
        f"Teachers: depth {demo.teachers['depth']} (the Video Depth Anything network with RANDOM weights: real code, "
        f"meaningless depth), segmenter {demo.teachers['segmenter']} (the sequence's exact instance masks)",
        f"deptr-mot shard: {demo.shard}",
        f"  {demo.clips} training clips of {demo.clip_length} frames {demo.clip_interval} apart, {demo.instances} boxes",
    ]
    for name, (height, width), targets, maps in demo.inputs:
        lines.append(f"  trainer input {name} ({height}x{width}): {targets} clip targets; loss-ready features "
                     + ", ".join(maps))
    lines += [
        f"Next: labelgen inspect {demo.shard}",
        "      the trainer's side: docs/deptr_trainer.md; a training step on such a shard: "
        ".venv/bin/python examples/train_deptr_step.py --quick",
    ]
    return "\n".join(lines)


def default_demo(out_dir: Path, num_frames: int | None, seed: int) -> str:
    """``labelgen demo``: the error table of each stand-in segmenter, as printed."""
    rows = run_demo(out_dir, num_frames=num_frames or 24, seed=seed, progress=False)
    return "\n".join([
        f"Synthetic sequence: {out_dir / 'data'}   (depth teacher: file = exact metric depth)",
        "Soft-label error against the exact labels (mean true depth over the visible mask):",
        format_table(rows),
        f"Shards: {out_dir / 'shards'}/<segmenter>/DEMO-01.h5   (try: labelgen inspect {rows[-2].shard})",
    ])


def deptr_demo(out_dir: Path, num_frames: int | None, seed: int) -> str:
    """``labelgen demo --profile deptr-mot``: a deptr-mot shard under ``out_dir/deptr-mot``, as printed."""
    return format_deptr(run_deptr_demo(out_dir / "deptr-mot", num_frames=num_frames or 12, seed=seed, progress=False))


#: The embedded default job of each profile that has one, by profile name.
DEMOS = {"default": default_demo, "deptr-mot": deptr_demo}
