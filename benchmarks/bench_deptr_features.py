"""Bytes per frame of deptr-mot teacher features: raw VDA-S maps vs loss-ready, float16 vs float32.

Runs ``--profile deptr-mot`` with a ViT-S Video Depth Anything (random weights: sizes do not
depend on them) over one clip of the real 1920x1080 MOT17-mini frames, at the trainer inputs
480x2048 (epochs 0-71) and native (72-79), storing layer_2..layer_4 raw and loss-ready, and prints
each dataset's bytes per frame on disk, the raw / loss-ready ratio, and the time per clip.
Run: ``python benchmarks/bench_deptr_features.py [--inputs 480x2048,native] [--dtypes float16,float32] [--data DIR]``
(about 3 minutes per dtype on 2 CPU cores: VDA-S on 1080p frames).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import h5py
import torch

from labelgen.pipeline import DeptrMotProfile, RunConfig, run_dataset
from teachers.depth.vda.model import VideoDepthAnything

DATA = Path(__file__).resolve().parents[1] / "tests" / "data" / "MOT17-mini"


def stored_bytes(group: h5py.Group, kind: str) -> dict[str, int]:
    """Bytes on disk per frame of each dataset in ``group[kind]``."""
    return {name: ds.id.get_storage_size() // ds.shape[0] for name, ds in group[kind].items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=DATA, help="a MOT root with at least 4 frames (default: MOT17-mini)")
    parser.add_argument("--inputs", default="480x2048,native", help="trainer inputs (comma-separated)")
    parser.add_argument("--dtypes", default="float16", help="feature dtypes to store (comma-separated: float16,float32)")
    args = parser.parse_args()
    torch.manual_seed(0)
    with tempfile.TemporaryDirectory() as tmp:
        checkpoint = Path(tmp) / "vda_vits_random.pth"
        torch.save(VideoDepthAnything.from_config("vits").state_dict(), checkpoint)
        print("Video Depth Anything ViT-S with RANDOM weights (a stand-in: byte counts do not depend on weights)")
        print(f"{'input':<10} {'dtype':<8} {'layer':<8} {'raw B/frame':>12} {'loss-ready B/frame':>19} {'ratio':>6}")
        for dtype in args.dtypes.split(","):
            config = RunConfig(depth=f"vda:checkpoint={checkpoint}", segmenter="ellipse", feature_dtype=dtype, profile=DeptrMotProfile(clip_length=4, clip_interval=1, trainer_inputs=tuple(args.inputs.split(",")), feature_format="both"))
            start = time.perf_counter()
            summary = run_dataset(args.data, Path(tmp) / dtype, config, progress=False, keep_going=False)
            seconds = time.perf_counter() - start
            for result in summary.results:
                with h5py.File(result.path) as f:
                    for name in config.trainer_inputs:
                        group = f[f"trainer/{name}"]
                        raw, ready = stored_bytes(group, "features"), stored_bytes(group, "aligned")
                        for layer in raw:
                            print(f"{name:<10} {dtype:<8} {layer:<8} {raw[layer]:>12,} {ready[layer]:>19,} {raw[layer] / ready[layer]:>6.2f}")
                        total_raw, total_ready = sum(raw.values()), sum(ready.values())
                        print(f"{name:<10} {dtype:<8} {'all':<8} {total_raw:>12,} {total_ready:>19,} {total_raw / total_ready:>6.2f}")
            clips = sum(r.frames - 3 for r in summary.results)
            print(f"  ({dtype}: {seconds:.1f} s for {clips} clip(s) at {len(config.trainer_inputs)} input(s) on this machine's CPU)")


if __name__ == "__main__":
    main()
