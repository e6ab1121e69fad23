"""Speed and size of the label job on the synthetic demo sequence.

Prints frames per second of the whole job (decode, depth teacher, segmenter, labels, shard)
with the exact ``file`` depth and each stand-in segmenter, the gain of decoding the next
window's images in background threads, and the shard's bytes per frame with and without
``--save-depth``. Run: ``python benchmarks/bench_label_run.py [--frames N]``.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from labelgen.pipeline import RunConfig, run_dataset
from labelgen.synthetic import make_demo_sequence

SEGMENTERS = ("box", "ellipse", "file", "occluder", "grabcut")


def timed_run(root: Path, out: Path, config: RunConfig, repeats: int, decode_workers: int = 2) -> tuple[float, int]:
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        summary = run_dataset(root, out, config, progress=False, force=True, keep_going=False, decode_workers=decode_workers)
        best = min(best, time.perf_counter() - start)
    frames = summary.frames
    return frames / best, (out / "DEMO-01.h5").stat().st_size


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=48)
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=480)
    parser.add_argument("--repeats", type=int, default=2)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "data"
        make_demo_sequence(root, num_frames=args.frames, width=args.width, height=args.height, num_people=9)
        print(f"demo sequence: {args.frames} frames {args.width}x{args.height}, 9 people; window 8 stride 4; best of {args.repeats}")
        print(f"{'segmenter':<10} {'frames/s':>9} {'ratio to box':>13}")
        base = None
        for seg in SEGMENTERS:
            fps, _ = timed_run(root, Path(tmp) / seg, RunConfig(depth="file", segmenter=seg), args.repeats)
            base = base or fps
            print(f"{seg:<10} {fps:>9.1f} {fps / base:>12.2f}x")
        print()
        serial, _ = timed_run(root, Path(tmp) / "d0", RunConfig(depth="groundplane", segmenter="ellipse"), args.repeats, 0)
        ahead, _ = timed_run(root, Path(tmp) / "d2", RunConfig(depth="groundplane", segmenter="ellipse"), args.repeats, 2)
        print(f"decoding ahead (groundplane + ellipse): 0 workers {serial:.1f} frames/s, 2 workers {ahead:.1f} frames/s ({ahead / serial:.2f}x)")
        print()
        print(f"{'shard':<28} {'bytes/frame':>12}")
        for label, cfg in (
            ("labels only", RunConfig(depth="file", segmenter="box")),
            ("--save-depth (gzip)", RunConfig(depth="file", segmenter="box", save_depth=True)),
            ("--save-depth (lzf)", RunConfig(depth="file", segmenter="box", save_depth=True, depth_compression="lzf")),
            ("--save-depth (none)", RunConfig(depth="file", segmenter="box", save_depth=True, depth_compression="none")),
        ):
            _, size = timed_run(root, Path(tmp) / "size", cfg, 1)
            print(f"{label:<28} {size / args.frames:>12.0f}")


if __name__ == "__main__":
    main()
