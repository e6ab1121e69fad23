"""Bytes per frame and fidelity of each ``--feature-dtype`` (float32, float16, bfloat16, int8).

Feature maps are VDA-S ``layer_2``..``layer_4``, from two sources:

* ``random``: labelgen's ViT-S Video Depth Anything with RANDOM weights (a stand-in: the shapes
  are the real ones, the statistics are not) on real 1920x1080 MOT17-mini frames at the official
  518x924 network input: the byte counts of a real labelling job;
* ``recipe``: the maps the DepTR-MOT authors' code computed with the parity recipe weights
  (tests/data/parity/deptr/expected.npz, clip 1, 480x270 input): the more realistic statistics.

Each dtype is written by :class:`labelgen.shard.writer.ShardWriter` (one frame per chunk,
fletcher32 on every dataset, ``--feature-compression``), read back through
:meth:`labelgen.shard.reader.Shard.features` (float32), and compared with the float32 teacher
output: bytes per frame on disk (data + int8 scales), and the per-token cosine similarity (over
channels, at every spatial position: the alignment loss is a cosine) min / p01 / mean, with the
write and read time per frame. ``--alternatives`` also prints, as a simulation (not a stored
format), int8 with one scale per (channel, row) and per token, for comparison with the stored
per-(frame, channel) scales.

Run: ``python benchmarks/bench_feature_dtypes.py [--frames 4] [--compression none,gzip] [--alternatives]``
(about 10 s per frame on 2 CPU cores: VDA-S at 518x924).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from labelgen.labels import QUANTILES, InstanceLabels  # noqa: E402
from labelgen.mot.boxes import Boxes  # noqa: E402
from labelgen.mot.images import load_rgb  # noqa: E402
from labelgen.shard.reader import open_shard  # noqa: E402
from labelgen.shard.encoding import FEATURE_DTYPES  # noqa: E402
from labelgen.shard.writer import ShardWriter  # noqa: E402
from teachers.base import DepthKind, WindowInput  # noqa: E402
from teachers.registry import build_depth  # noqa: E402
from teachers.depth.vda.model import VideoDepthAnything  # noqa: E402
from teachers.depth.vda.preprocess import effective_input_size, network_size  # noqa: E402

MOT17 = REPO / "tests" / "data" / "MOT17-mini" / "train" / "MOT17-02-FRCNN" / "img1"
PARITY = REPO / "tests" / "data" / "parity" / "deptr" / "expected.npz"
LAYERS = ("layer_2", "layer_3", "layer_4")
STRIDES = {"layer_2": 7.0, "layer_3": 14.0, "layer_4": 28.0}
ORDER = ("float32", "float16", "bfloat16", "int8")
MIN_COSINE = 0.999  # int8's bound (issue 10): the alignment loss is a cosine


def teacher_maps(frames: int, checkpoint: Path | None, device: str, tmp: Path) -> tuple[dict[str, np.ndarray], tuple[int, int]]:
    """layer_2..layer_4 (F, C, h, w) float32 of the ``vda`` teacher (official preprocessing,
    518 short side) on the first MOT17-mini frames, one window; random ViT-S weights unless
    ``checkpoint`` is given."""
    paths = sorted(MOT17.glob("*.jpg"))[:frames]
    if not paths:
        raise SystemExit(f"no frames in {MOT17}")
    images = np.stack([load_rgb(p) for p in paths])
    height, width = images.shape[1:3]
    size = network_size(height, width, effective_input_size(height, width, 518))
    if checkpoint is None:
        torch.manual_seed(0)
        checkpoint = tmp / "vda_vits_RANDOM_WEIGHTS.pth"
        torch.save(VideoDepthAnything.from_config("vits").state_dict(), checkpoint)
    teacher = build_depth(f"vda:checkpoint={checkpoint}", device=device)
    window = WindowInput(images, list(paths), list(range(1, len(paths) + 1)), MOT17.parent)
    prediction = teacher.predict(window, features=LAYERS)
    return {name: prediction.features[name].data.astype(np.float32) for name in LAYERS}, size


def recipe_maps() -> dict[str, np.ndarray]:
    expected = np.load(PARITY)
    return {name: expected[f"clip1_{name}"].astype(np.float32) for name in LAYERS}


def token_cosine(decoded: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """(F, C, h, w) maps -> cosine over C at every (frame, position), float64."""
    a, b = decoded.astype(np.float64), reference.astype(np.float64)
    return (a * b).sum(1) / np.maximum(np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1), 1e-30)


def _labels() -> tuple[Boxes, InstanceLabels]:
    boxes = Boxes(np.array([1], np.int32), np.array([[1, 1, 10, 10]], np.float32), np.array([1], np.int32),
                  np.array([1.0], np.float32), np.array([False]))
    labels = InstanceLabels(np.array([1.0], np.float32), np.array([1.0], np.float32), np.array([100], np.int32),
                            np.ones((1, QUANTILES), np.float32), np.zeros(1, np.uint8))
    return boxes, labels


def store(path: Path, maps: dict[str, np.ndarray], dtype: str, compression: str) -> dict:
    """Write ``maps`` as ``dtype``, read them back; bytes per frame, cosines, times."""
    frames = next(iter(maps.values())).shape[0]
    start = time.perf_counter()
    with ShardWriter(path, frames, feature_compression=compression, feature_dtype=dtype) as writer:
        for row in range(frames):
            writer.add_frame(row + 1, f"{row + 1:06d}.jpg", *_labels(),
                             features={name: (maps[name][row], STRIDES[name]) for name in LAYERS})
        writer.finish({"image_size": np.array([1920, 1080], np.int64)}, DepthKind.RELATIVE_DISPARITY, (0.0, 1.0))
    write_s = time.perf_counter() - start
    out: dict = {"bytes": {}, "cos": {}, "write_ms": 1e3 * write_s / frames}
    start = time.perf_counter()
    with open_shard(path) as shard:
        decoded = {name: np.stack([shard.features(name, r) for r in range(frames)]) for name in LAYERS}
        for name in LAYERS:
            ds = shard.h5[f"features/{name}"]
            size = ds.id.get_storage_size()
            if "scale" in ds.attrs:
                size += shard.h5[ds.attrs["scale"]].id.get_storage_size()
            out["bytes"][name] = size / frames
    out["read_ms"] = 1e3 * (time.perf_counter() - start) / frames
    for name in LAYERS:
        assert decoded[name].dtype == np.float32
        out["cos"][name] = token_cosine(decoded[name], maps[name])
    out["cos"]["all"] = np.concatenate([out["cos"][n].ravel() for n in LAYERS])
    out["file_bytes"] = path.stat().st_size / frames
    return out


def simulated_int8(x: np.ndarray, axes: tuple[int, ...]) -> np.ndarray:
    """Symmetric int8 with one scale per slice over ``axes`` of (F, C, h, w) (max|x| / 127), decoded."""
    scale = np.abs(x).max(axis=axes, keepdims=True) / 127
    scale = np.where(scale > 0, scale, 1).astype(np.float32)
    return np.clip(np.rint(x / scale), -127, 127).astype(np.float32) * scale


def with_high_norm_tokens(x: np.ndarray, factor: float, fraction: float = 1e-3, seed: int = 0) -> np.ndarray:
    """``x`` (F, C, h, w) with ``fraction`` of each frame's tokens scaled by ``factor``: a stand-in
    for the few high-norm tokens trained ViTs (DINOv2) are known to produce, which set the
    per-channel peaks and so coarsen every other token of the frame."""
    rng = np.random.default_rng(seed)
    out = x.copy()
    frames, channels, height, width = x.shape
    for f in range(frames):
        flat = out[f].reshape(channels, -1)
        flat[:, rng.choice(height * width, max(1, int(fraction * height * width)), replace=False)] *= factor
    return out


def _stats(cos: np.ndarray) -> str:
    return f"{cos.min():>10.7f} {np.percentile(cos, 1):>10.7f} {cos.mean():>10.7f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=4, help="MOT17-mini frames for the random-weight maps (at most 4)")
    parser.add_argument("--dtypes", default=",".join(ORDER), help=f"comma-separated, of {', '.join(FEATURE_DTYPES)}")
    parser.add_argument("--compression", default="none", help="--feature-compression values to measure (none,gzip,lzf)")
    parser.add_argument("--alternatives", action="store_true",
                        help="also simulate int8 per (channel, row) and per token, and with high-norm tokens")
    parser.add_argument("--checkpoint", type=Path, help="a real video_depth_anything_vits.pth instead of random weights")
    parser.add_argument("--device", default="cpu", help="where the teacher runs (cuda: its maps come back as float16)")
    args = parser.parse_args()
    dtypes = args.dtypes.split(",")
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        teacher, size = teacher_maps(args.frames, args.checkpoint, args.device, Path(tmp))
        label = "teacher" if args.checkpoint else "random"
        what = f"checkpoint {args.checkpoint}" if args.checkpoint else "RANDOM weights (a stand-in: real shapes, not real statistics)"
        print(f"{label}: the vda teacher (ViT-S, {what}) on {args.frames} MOT17-mini 1920x1080 frames at "
              f"{size[0]}x{size[1]} on {args.device} ({time.perf_counter() - start:.1f} s)")
        print("recipe: the DepTR-MOT parity maps of the recipe weights (expected.npz clip 1, 4 frames, 480x270 input)")
        sources = {label: teacher, "recipe": recipe_maps()}
        for source, maps in sources.items():
            shapes = ", ".join(f"{n} {tuple(maps[n].shape[1:])}" for n in LAYERS)
            print(f"  {source}: {shapes}")
        print("bytes per frame on disk (data + int8 scales, fletcher32), token cosine to the float32 teacher output")
        for compression in args.compression.split(","):
            for source, maps in sources.items():
                print(f"\n{source} maps, --feature-compression {compression}")
                head = (f"{'dtype':<9} {'layer':<8} {'B/frame':>10} {'MiB/frame':>10} {'vs f16':>7} "
                        f"{'cos min':>10} {'cos p01':>10} {'cos mean':>10} {'write ms':>9} {'read ms':>8}")
                print(head)
                print("-" * len(head))
                results = {d: store(Path(tmp) / f"{source}-{compression}-{d}.h5", maps, d, compression) for d in dtypes}
                base = sum(results["float16"]["bytes"].values()) if "float16" in results else None
                for dtype in dtypes:
                    r = results[dtype]
                    for name in (*LAYERS, "all"):
                        nbytes = sum(r["bytes"].values()) if name == "all" else r["bytes"][name]
                        ratio = f"{nbytes / base:>7.3f}" if base and name == "all" else " " * 7
                        times = f"{r['write_ms']:>9.1f} {r['read_ms']:>8.1f}" if name == "all" else ""
                        print(f"{dtype:<9} {name:<8} {nbytes:>10,.0f} {nbytes / 2**20:>10.3f} {ratio} {_stats(r['cos'][name])} {times}")
                if "int8" in results:
                    worst = float(results["int8"]["cos"]["all"].min())
                    print(f"int8 per-token cosine min {worst:.6f} (the issue's bound: >= {MIN_COSINE}): "
                          f"{'ok' if worst >= MIN_COSINE else 'BELOW THE BOUND'}")
                if args.alternatives and compression == args.compression.split(",")[0]:
                    print("int8 scale granularity (simulated, not stored): cos min / p01 / mean over all layers")
                    for factor in (1, 5, 10, 20):
                        tokens = "as computed" if factor == 1 else f"0.1% of tokens x{factor}"
                        for granularity, axes in (("per (frame, channel): stored", (2, 3)),
                                                  ("per (frame, channel, row)", (3,)), ("per (frame, token)", (1,))):
                            cos = np.concatenate([
                                token_cosine(simulated_int8(x, axes), x).ravel()
                                for x in (with_high_norm_tokens(maps[n], factor) if factor > 1 else maps[n] for n in LAYERS)
                            ])
                            print(f"  {tokens:<22} {granularity:<30} {_stats(cos)}")


if __name__ == "__main__":
    main()
