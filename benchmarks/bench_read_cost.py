"""Read cost of a shard on the training side, and the feature compression trade-off.

Builds a shard of ``--frames`` frames (default 500) with ~20 random instances per frame and the
feature pair of Video Depth Anything ViT-S on 1080p input (518 x 924 network input):
``layer_2`` (96, 74, 132) at stride 7 and ``layer_3`` (192, 37, 66) at stride 14, float16.
Then reports median milliseconds to read one frame's labels and one frame's features, with a
cold handle (open the file, read, close) and a warm one (file already open), and per sample
through :class:`labelgen.dataset.ShardWindowDataset` (window 2, stride 1) with 0 and 2 workers.
Finally writes ``--compare-frames`` frames with each compression (none, lzf, gzip) and reports
bytes per frame and write/read times, for choosing the default.

The feature maps are smooth random fields plus noise (not real teacher output: compression
ratios on real features should be confirmed on a real shard). "Cold" is a cold *handle*: the
file is in the OS page cache after writing. Run: ``python benchmarks/bench_read_cost.py``.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path
from typing import Callable

import h5py
import numpy as np
import torch
from torch.utils.data import DataLoader, Subset

from labelgen.dataset import ShardWindowDataset, collate_windows, read_frame_labels
from labelgen.labels import QUANTILES, InstanceLabels
from labelgen.mot.boxes import Boxes
from labelgen.shard.storage import COMPRESSIONS
from labelgen.shard.writer import ShardWriter
from teachers.base import DepthKind

FEATURES = {"layer_2": ((96, 74, 132), 7.0), "layer_3": ((192, 37, 66), 14.0)}  # name -> ((C, h, w), stride)
WIDTH, HEIGHT = 1920, 1080
INSTANCES = 20
POOL = 6  # distinct feature frames, cycled (compression works per frame chunk)


def feature_pool(rng: np.random.Generator) -> list[dict[str, np.ndarray]]:
    """POOL frames of features: bilinearly upsampled coarse noise (1/4 size) plus 10 % noise."""
    pool = []
    for _ in range(POOL):
        maps = {}
        for name, ((c, h, w), _) in FEATURES.items():
            coarse = torch.from_numpy(rng.normal(0, 1, (1, c, h // 4 + 1, w // 4 + 1)).astype(np.float32))
            smooth = torch.nn.functional.interpolate(coarse, size=(h, w), mode="bilinear", align_corners=False)[0]
            maps[name] = (smooth.numpy() + rng.normal(0, 0.1, (c, h, w))).astype(np.float16)
        pool.append(maps)
    return pool


def frame_labels(rng: np.random.Generator, n: int) -> tuple[Boxes, InstanceLabels]:
    xy = rng.uniform(0, [WIDTH - 200, HEIGHT - 400], (n, 2))
    wh = rng.uniform([20, 50], [200, 400], (n, 2))
    depth = rng.uniform(2, 40, n).astype(np.float32)
    boxes = Boxes(
        track_id=np.sort(rng.choice(1000, n, replace=False)).astype(np.int32),
        xywh=np.concatenate([xy, wh], 1).astype(np.float32),
        cls=np.ones(n, np.int32),
        visibility=rng.uniform(0, 1, n).astype(np.float32),
        clipped=np.zeros(n, bool),
    )
    labels = InstanceLabels(
        depth=depth,
        depth_median=depth,
        mask_pixels=rng.integers(1, 10_000, n).astype(np.int32),
        quantiles=np.sort(depth[:, None] + rng.normal(0, 1, (n, QUANTILES)), 1).astype(np.float32),
        flags=np.zeros(n, np.uint8),
    )
    return boxes, labels


def write_shard(path: Path, frames: int, compression: str, pool: list[dict[str, np.ndarray]], seed: int = 0) -> float:
    """Write the benchmark shard; returns seconds per frame spent in ``add_frame``."""
    rng = np.random.default_rng(seed)
    spent = 0.0
    with ShardWriter(path, frames, feature_compression=compression) as writer:
        for k in range(frames):
            boxes, labels = frame_labels(rng, int(rng.integers(INSTANCES - 5, INSTANCES + 6)))
            features = {name: (pool[k % POOL][name], stride) for name, (_, stride) in FEATURES.items()}
            start = time.perf_counter()
            writer.add_frame(k + 1, f"img1/{k + 1:06d}.jpg", boxes, labels, features=features)
            spent += time.perf_counter() - start
        writer.finish(
            {
                "sequence": path.stem, "dataset": "BENCH/train", "window": 2, "stride": 1,
                "window_scale": np.ones(1), "window_shift": np.zeros(1),
                "image_size": np.asarray([WIDTH, HEIGHT], np.int64), "teachers": {"depth": {"name": "bench"}},
                "labelgen_version": "bench", "config_hash": "bench", "input_fingerprint": "{\"version\": 1}", "source": str(path.parent / path.stem),
            },
            DepthKind.METRIC,
            (2.0, 40.0),
        )
    return spent / frames


def median_ms(fn: Callable[[int], object], rows: np.ndarray) -> float:
    times = []
    for row in rows.tolist():
        start = time.perf_counter()
        fn(row)
        times.append(time.perf_counter() - start)
    return 1000 * statistics.median(times)


def read_features(h5: h5py.File, row: int) -> list[np.ndarray]:
    return [h5[f"features/{name}"][row] for name in FEATURES]


def handle_costs(path: Path, rows: np.ndarray) -> dict[str, float]:
    """Median ms per frame: labels and features, cold (open + read + close) and warm."""
    with h5py.File(path, "r") as h5:
        start, count = h5["frames/instance_start"][()], h5["frames/instance_count"][()]

    def cold(read: Callable[[h5py.File, int], object]) -> Callable[[int], object]:
        def run(row: int) -> object:
            with h5py.File(path, "r") as h5:
                return read(h5, row)
        return run

    def labels(h5: h5py.File, row: int) -> object:
        return read_frame_labels(h5, int(start[row]), int(count[row]))

    out = {"labels cold": median_ms(cold(labels), rows), "features cold": median_ms(cold(read_features), rows)}
    with h5py.File(path, "r") as h5:
        out["labels warm"] = median_ms(lambda row: labels(h5, row), rows)
        out["features warm"] = median_ms(lambda row: read_features(h5, row), rows)
    return out


def loader_ms(path: Path, features: tuple[str, ...], workers: int, samples: int, batch: int = 8) -> float:
    """Steady-state ms per sample (a window of 2 frames) through the Dataset and DataLoader."""
    ds = ShardWindowDataset(path, window=2, stride=1, features=features)
    subset = Subset(ds, range(min(samples + batch, len(ds))))
    loader = DataLoader(subset, batch_size=batch, num_workers=workers, collate_fn=collate_windows)
    it = iter(loader)
    next(it)  # worker start-up and first batch are not counted
    start = time.perf_counter()
    counted = sum(len({t["window_index"] for t in targets}) for _, targets in it)
    return 1000 * (time.perf_counter() - start) / counted


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=500, help="frames of the main shard")
    parser.add_argument("--compare-frames", type=int, default=60, help="frames per compression shard")
    parser.add_argument("--compression", default="none", choices=COMPRESSIONS, help="feature compression of the main shard (labelgen's default: none)")
    parser.add_argument("--reads", type=int, default=40, help="random frames timed per measurement")
    parser.add_argument("--samples", type=int, default=160, help="dataset samples timed per loader setting")
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    pool = feature_pool(rng)
    raw_mb = sum(np.prod(shape) * 2 for shape, _ in FEATURES.values()) / 1e6
    feats = " + ".join(f"{n} {shape}" for n, (shape, _) in FEATURES.items())
    with tempfile.TemporaryDirectory() as tmp:
        main_path = Path(tmp) / "BENCH-500.h5"
        started = time.perf_counter()
        write_shard(main_path, args.frames, args.compression, pool)
        print(f"shard: {args.frames} frames, ~{INSTANCES} instances/frame, features {feats} float16 "
              f"({raw_mb:.2f} MB/frame raw), {args.compression}; {os.path.getsize(main_path) / 1e9:.2f} GB, "
              f"written in {time.perf_counter() - started:.0f} s; {os.cpu_count()} CPUs")
        rows = rng.choice(args.frames, min(args.reads, args.frames), replace=False)
        costs = handle_costs(main_path, rows)
        loaders = {
            (what, workers): loader_ms(main_path, names, workers, args.samples)
            for what, names in (("labels", ()), ("labels+features", tuple(FEATURES)))
            for workers in (0, 2)
        }
        print()
        print(f"{'read cost (median)':<58} {'ms':>8}")
        for key, value in costs.items():
            print(f"{key + ', one frame':<58} {value:>8.3f}")
        for (what, workers), value in loaders.items():
            print(f"{f'dataset {what}, {workers} workers, per sample (2 frames)':<58} {value:>8.3f}")
        print()
        ratios = {
            "labels cold / warm": costs["labels cold"] / costs["labels warm"],
            "features cold / warm": costs["features cold"] / costs["features warm"],
            "features warm / labels warm": costs["features warm"] / costs["labels warm"],
        }
        for what in ("labels", "labels+features"):
            ratios[f"dataset {what}: 0 workers / 2 workers (speed-up)"] = loaders[(what, 0)] / loaders[(what, 2)]
        for key, value in ratios.items():
            print(f"{key:<58} {value:>7.2f}x")

        print()
        print(f"compression ({args.compare_frames} frames each)  {'MB/frame':>9} {'of raw':>7} {'write ms':>9} "
              f"{'feat warm ms':>13} {'feat cold ms':>13}")
        rows = rng.choice(args.compare_frames, min(args.reads, args.compare_frames), replace=False)
        for compression in COMPRESSIONS:
            path = Path(tmp) / f"BENCH-{compression}.h5"
            write_s = write_shard(path, args.compare_frames, compression, pool)
            size = os.path.getsize(path) / args.compare_frames / 1e6
            cost = handle_costs(path, rows)
            print(f"{compression:<31} {size:>9.3f} {size / raw_mb:>6.0%} {1000 * write_s:>9.1f} "
                  f"{cost['features warm']:>13.2f} {cost['features cold']:>13.2f}")


if __name__ == "__main__":
    main()
