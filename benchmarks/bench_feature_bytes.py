"""Feature bytes against the alignment loss: each encoding and compression on deptr-mot's loss-ready maps.

The maps are what ``--profile deptr-mot`` stores for the trainer (loss-ready layer_2..layer_4 at
both trainer inputs, 480x2048 and native) from a ViT-S Video Depth Anything with the **parity
recipe weights** (tests/teachers/vda_recipe.py: synthetic weights, not the released checkpoint's)
on the real 1920x1080 MOT17-mini frames. Each encoding (``--feature-dtype``) and compression
(``--feature-compression``) is written with the shard writer's own dataset code, read back
through ``decode_feature``, and compared with the float32 maps by:

* **bytes** per frame on disk, side datasets (int8 scales, int8-token steps) included, as a ratio
  to float16 without compression (the default);
* **loss change**: the trainer's cosine alignment loss (``labelgen.alignment.cosine_alignment_loss``,
  the authors' loss) between detector maps correlated with the teacher and the decoded maps, against
  the same with the float32 maps, relative; three detector maps, at losses about 0.3, 0.1 and 0.04
  (the teacher's maps spread to 256 channels plus noise: a student that has learnt it well), for
  random maps the loss is ~1 whatever is stored;
* the same on two harder versions of the maps: 0.1% of tokens 10x their norm (the high-norm
  tokens trained ViTs make) and one channel 20x the others (an outlier channel);
* write and read milliseconds per frame (one core).

Run: ``python benchmarks/bench_feature_bytes.py [--maps FILE.npz]`` (about 2 minutes to compute
the maps on 2 CPU cores; ``--maps`` keeps them between runs).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import h5py
import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests" / "teachers"))

from labelgen.alignment import cosine_alignment_loss, resample_channels  # noqa: E402
from labelgen.shard.encoding import FEATURE_DTYPES, decode_feature  # noqa: E402
from labelgen.shard.storage import COMPRESSIONS, compression_kwargs, feature_dataset, write_feature  # noqa: E402

INPUTS = ("480x2048", "native")
LAYERS = ("layer_2", "layer_3", "layer_4")
NOISE = (1.0, 0.5, 0.3)  # student noise, relative to the teacher's per-token RMS
TARGET_BYTES, TARGET_LOSS = 0.35, 1e-3


def compute_maps(out: Path) -> None:
    import vda_recipe

    from labelgen.pipeline import DeptrMotProfile, RunConfig, run_dataset

    with tempfile.TemporaryDirectory() as tmp:
        checkpoint = Path(tmp) / "vda_vits_recipe.pth"
        torch.save(vda_recipe.state_dict(), checkpoint)
        config = RunConfig(depth=f"vda:checkpoint={checkpoint}", segmenter="box", feature_dtype="float32",
                           profile=DeptrMotProfile(clip_length=4, clip_interval=1, trainer_inputs=INPUTS,
                                                   feature_format="loss-ready"))
        summary = run_dataset(REPO / "tests" / "data" / "MOT17-mini", Path(tmp) / "out", config, progress=False,
                              keep_going=False)
        with h5py.File(summary.results[0].path) as f:
            np.savez(out, **{f"{inp}/{name}": f[f"trainer/{inp}/aligned/{name}"][()] for inp in INPUTS for name in LAYERS})


def stressed(maps: dict[str, np.ndarray], kind: str, seed: int = 1) -> dict[str, np.ndarray]:
    if kind == "as computed":
        return maps
    rng = np.random.default_rng(seed)
    out = {}
    for key, x in maps.items():
        x = x.copy()
        frames, channels, height, width = x.shape
        if kind == "high-norm tokens":
            for f in range(frames):
                flat = x[f].reshape(channels, -1)
                flat[:, rng.choice(height * width, max(1, height * width // 1000), replace=False)] *= 10
        else:
            x[:, 0] *= 20
        out[key] = x
    return out


def students(maps: dict[str, np.ndarray], seed: int = 0) -> list[dict[str, torch.Tensor]]:
    """Detector maps (F, 256, h, w) per key: the teacher's spread to 256 channels plus Gaussian noise."""
    rng = np.random.default_rng(seed)
    out = []
    for k in NOISE:
        one = {}
        for key, x in maps.items():
            spread = resample_channels(torch.from_numpy(x), 256).numpy()
            rms = np.sqrt((spread ** 2).mean(axis=1, keepdims=True))
            one[key] = torch.from_numpy(spread + k * rms * rng.standard_normal(spread.shape).astype(np.float32))
        out.append(one)
    return out


def loss(student: dict[str, torch.Tensor], teacher: dict[str, np.ndarray]) -> float:
    """The trainer's alignment loss, averaged over the trainer inputs."""
    return float(np.mean([
        cosine_alignment_loss([student[f"{inp}/{n}"] for n in LAYERS], [torch.from_numpy(teacher[f"{inp}/{n}"]) for n in LAYERS])
        for inp in INPUTS
    ]))


def store(path: Path, maps: dict[str, np.ndarray], encoding: str, compression: str) -> tuple[dict, float, float, float]:
    """Write ``maps`` as the shard writer does, read them back: (decoded, bytes per frame, write and read ms per frame)."""
    frames = next(iter(maps.values())).shape[0]
    start = time.perf_counter()
    with h5py.File(path, "w") as f:
        for key, x in maps.items():
            ds = feature_dataset(f, key, frames, x.shape[1:], compression_kwargs(compression), encoding)
            for row in range(frames):
                write_feature(ds, row, x[row], encoding, key)
    write = time.perf_counter() - start
    start = time.perf_counter()
    with h5py.File(path) as f:
        decoded = {key: np.stack([decode_feature(f, key, row) for row in range(frames)]) for key in maps}
        sizes = []
        f.visititems(lambda name, obj: sizes.append(obj.id.get_storage_size()) if isinstance(obj, h5py.Dataset) else None)
    read = time.perf_counter() - start
    return decoded, sum(sizes) / frames, 1e3 * write / frames, 1e3 * read / frames


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--maps", type=Path, help="an .npz of the maps (computed and kept there if missing)")
    parser.add_argument("--encodings", default=",".join(FEATURE_DTYPES))
    parser.add_argument("--compressions", default=",".join(COMPRESSIONS))
    args = parser.parse_args()
    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        path = args.maps or Path(tmp) / "maps.npz"
        if not path.exists():
            compute_maps(path)
        base = {k: v.astype(np.float32) for k, v in np.load(path).items()}
        frames = next(iter(base.values())).shape[0]
        print(f"loss-ready layer_2..4 at {', '.join(INPUTS)}: {frames} MOT17-mini frames, VDA-S with the parity RECIPE "
              "weights (synthetic, not the released checkpoint)")
        results: dict = {}
        for kind in ("as computed", "high-norm tokens", "outlier channel"):
            maps = stressed(base, kind)
            detectors = students(maps)
            reference = [loss(d, maps) for d in detectors]
            print(f"\n{kind}: detector maps at alignment loss {', '.join(f'{r:.3f}' for r in reference)}")
            print(f"{'encoding':<11} {'compression':<11} {'B/frame':>10} {'vs float16':>10} "
                  f"{'loss change (relative)':>30} {'write ms':>9} {'read ms':>8}")
            baseline = store(Path(tmp) / "x.h5", maps, "float16", "none")[1]  # the default: the ratios' unit
            for encoding in args.encodings.split(","):
                for compression in args.compressions.split(","):
                    decoded, size, write_ms, read_ms = store(Path(tmp) / "x.h5", maps, encoding, compression)
                    change = [abs(loss(d, decoded) - r) / r for d, r in zip(detectors, reference)]
                    results.setdefault((encoding, compression), []).append((size / baseline, change))
                    print(f"{encoding:<11} {compression:<11} {size:>10,.0f} {size / baseline:>10.3f} "
                          f"{'  '.join(f'{c:.1e}' for c in change):>30} {write_ms:>9.1f} {read_ms:>8.1f}", flush=True)
        fits = [(k, max(ratio for ratio, _ in v), max(max(c) for _, c in v)) for k, v in results.items()]
        good = sorted((ratio, k, worst) for k, ratio, worst in fits if ratio <= TARGET_BYTES and worst <= TARGET_LOSS)
        print(f"\nwithin {TARGET_BYTES}x float16 bytes and {TARGET_LOSS:g} relative loss change on all three map versions:")
        for ratio, (encoding, compression), worst in good:
            print(f"  --feature-dtype {encoding} --feature-compression {compression}: {ratio:.3f}x, worst loss change {worst:.1e}")
        if not good:
            print("  none")


if __name__ == "__main__":
    main()
