"""DeptrClipDataset throughput: training clips per second per DataLoader worker, and where the time goes.

On a generated 1920x1080 sequence (JPEGs, ``--frames`` frames) labelled with ``--profile
deptr-mot`` at the trainer input 480x2048 with loss-ready layer_2..layer_4 (the epochs 0-71
setting), by the ``vda-random`` stand-in (random weights: the feature bytes, not their values,
matter here), stored twice: float16 (the default) and int8-token with gzip (the compact choice).
It prints, for each, one worker's clips per second of ``DeptrClipDataset(...)[i]`` over every
clip (one process, one thread: what a DataLoader worker does), and its parts per clip: JPEG
decode (L frames), the stretch to 480x2048 (value / 255, bilinear resize), the feature read and
decode, and the targets. Then the workers a GPU needs so the loader is never what it waits for,
against a D-FINE-L training step at 480x2048 estimated from the literature (see ``--step-ms``).

Run: ``python benchmarks/bench_clip_dataset.py [--frames 12] [--data DIR]`` (labelling takes
~5 minutes per storage on 2 CPU cores: VDA-S runs on the CPU, four times per frame; ``--data``
keeps the shards between runs; ``--image-size``/``--trainer-input`` shrink it for a smoke run).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from labelgen.integrations.deptr import FEATURE_GROUPS, DeptrClipDataset
from labelgen.mot.images import load_rgb
from labelgen.pipeline import DeptrMotProfile, RunConfig, run_dataset
from labelgen.errors import ConfigError
from labelgen.profiles.deptr_trainer import check_input_name, trainer_frames
from labelgen.synthetic import make_demo_sequence

NAME = "CLIPS-1080"
STORAGE = {"float16": ("float16", "none"), "int8-token + gzip": ("int8-token", "gzip")}

# A D-FINE-L step at 480x2048, per clip, from published figures (not measured here): D-FINE-L is
# 91 GFLOPs per 640x640 image (D-FINE's README), so about 91 x (480 x 2048) / 640^2 = 218 GFLOPs per
# frame at 480x2048; forward and backward about 3x the forward: 0.65 TFLOPs per frame. The DepTR-MOT
# authors trained on RTX 3090s (the paper, "Implementation details"): 71 TFLOPs dense FP16 tensor
# peak; at a typical 40% of peak, 28 TFLOPs, a frame takes ~23 ms, a clip of L frames L x 23 ms.
STEP_MS_PER_FRAME = 23.0


def make_shards(data: Path, frames: int, image_size: tuple[int, int], trainer_input: str) -> tuple[Path, dict[str, Path]]:
    """The image root and the shards of the benchmark under ``data`` (made once per size, input and length)."""
    width, height = image_size
    root = data / f"root-{width}x{height}-{frames}"
    if not (root / "train" / NAME / "seqinfo.ini").is_file():
        make_demo_sequence(root, num_frames=frames, width=width, height=height, num_people=20, name=NAME, wrap=True,
                           distance=(8.0, 25.0))
    shards = {}
    for label, (dtype, compression) in STORAGE.items():
        out = data / f"{root.name}-{trainer_input}-{dtype}"
        config = RunConfig(depth="vda-random", segmenter="box", feature_dtype=dtype, feature_compression=compression,
                           profile=DeptrMotProfile(trainer_inputs=(trainer_input,), feature_format="loss-ready"))
        if not (out / f"{NAME}.h5").is_file():
            start = time.perf_counter()
            run_dataset(root, out, config, progress=False, keep_going=False)
            print(f"labelled {label} in {time.perf_counter() - start:.0f} s", flush=True)
        shards[label] = out / f"{NAME}.h5"
    return root / "train", shards


def timed(call, repeats: int) -> tuple[float, object]:
    best, value = float("inf"), None
    for _ in range(repeats):
        start = time.perf_counter()
        value = call()
        best = min(best, time.perf_counter() - start)
    return best, value


def measure(path: Path, image_root: Path, trainer_input: str, repeats: int) -> dict[str, float]:
    dataset = DeptrClipDataset(path, image_root=image_root, trainer_input=trainer_input)
    clips = len(dataset)
    dataset[0]  # open the shard, warm the page cache
    whole, _ = timed(lambda: [dataset[i] for i in range(clips)], repeats)
    idx, opened = dataset.shards[0], dataset._shard(0)
    rows = [[int(r) for r in idx.clip_rows[c]] for c in range(clips)]
    decode, images = timed(lambda: [np.stack([load_rgb(Path(idx.image_paths[r]), idx.shard.image_size) for r in c])
                                    for c in rows], repeats)
    stretch, _ = timed(lambda: [torch.from_numpy(trainer_frames(frames, idx.input_hw)) for frames in images], repeats)
    group = FEATURE_GROUPS[dataset.features]
    features, _ = timed(lambda: [[opened.features(group, n, c) for n in dataset.layers] for c in rows], repeats)
    no_parts = DeptrClipDataset(path, image_root=image_root, trainer_input=trainer_input, images=False, features=None)
    targets, _ = timed(lambda: [no_parts[i] for i in range(clips)], repeats)
    dataset.close()
    no_parts.close()
    per = 1000 / clips
    return {"clips": clips, "length": len(rows[0]), "clips_per_s": clips / whole, "ms": whole * per,
            "decode": decode * per, "stretch": stretch * per, "features": features * per, "targets": targets * per,
            "bytes": path.stat().st_size}


def _size(text: str) -> tuple[int, int]:
    width, _, height = text.partition("x")
    if not (width.isdigit() and height.isdigit() and min(int(width), int(height)) >= 16):
        raise argparse.ArgumentTypeError(f"{text!r}: expected WxH in pixels, at least 16 a side, e.g. 1920x1080")
    return int(width), int(height)


def _trainer_input(text: str) -> str:
    try:
        return check_input_name(text)
    except ConfigError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=12)
    parser.add_argument("--data", type=Path, help="keep the sequence and shards here (default: a temp dir)")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--image-size", default="1920x1080", type=_size, help="WxH of the generated JPEGs (default 1920x1080)")
    parser.add_argument("--trainer-input", default="480x2048", type=_trainer_input, help="HxW the clips are read at (default 480x2048)")
    parser.add_argument("--step-ms", type=float, default=STEP_MS_PER_FRAME,
                        help="D-FINE-L training step per frame at 480x2048 (default: the estimate in this file)")
    args = parser.parse_args()
    torch.set_num_threads(1)  # one DataLoader worker: one thread
    with tempfile.TemporaryDirectory() as tmp:
        image_root, shards = make_shards(args.data or Path(tmp), args.frames, args.image_size, args.trainer_input)
        print(f"{NAME}: {args.frames} frames {'x'.join(map(str, args.image_size))} JPEG -> trainer input {args.trainer_input}, loss-ready layer_2..4; one "
              f"process, one thread (a DataLoader worker); best of {args.repeats}; CPU count {os.cpu_count()}")
        print(f"{'features stored':<20} {'clips/s':>8} {'ms/clip':>8} {'decode':>7} {'stretch':>8} {'features':>9} "
              f"{'targets':>8} {'shard MB':>9}")
        results = {}
        for label, path in shards.items():
            r = results[label] = measure(path, image_root, args.trainer_input, args.repeats)
            print(f"{label:<20} {r['clips_per_s']:>8.2f} {r['ms']:>8.1f} {r['decode']:>7.1f} {r['stretch']:>8.1f} "
                  f"{r['features']:>9.1f} {r['targets']:>8.1f} {r['bytes'] / 1e6:>9.1f}", flush=True)
        length = next(iter(results.values()))["length"]
        step = args.step_ms * length
        print(f"\nD-FINE-L step at 480x2048, estimated: {args.step_ms:g} ms per frame, {step:.0f} ms per clip of {length} "
              f"({1000 / step:.1f} clips/s per GPU; RTX 3090, see STEP_MS_PER_FRAME)")
        for label, r in results.items():
            workers = (1000 / step) / r["clips_per_s"]
            print(f"  {label}: one worker gives {r['clips_per_s'] / (1000 / step):.2f}x of it; "
                  f"{int(np.ceil(workers))} DataLoader worker(s) per GPU keep it fed")


if __name__ == "__main__":
    main()
