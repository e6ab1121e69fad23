"""GPU check: frames/s and peak GPU memory of each real teacher, random weights, real input sizes.

On a CUDA machine, in fp16 autocast: Video Depth Anything ViT-S and ViT-L (a 32-frame clip at
518 x 924, the network size of a 1920 x 1080 frame), Depth Anything V2 Small and Large (1920 x
1080 frames, short side 518), SAM 2.1 hiera-tiny and EdgeTAM (1024 x 1024 input, 50 boxes on
a 1920 x 1080 frame). The HF teachers are built from transformers' default configs with random
weights, saved with ``save_pretrained`` and loaded through the adapters' own offline path;
nothing is downloaded. ``--cpu-smoke`` runs tiny configs at small sizes on the CPU, to check
this script itself. Without CUDA (and without ``--cpu-smoke``) it says so and exits 0.

Run: ``python benchmarks/gpu_check.py [--repeats N] [--cpu-smoke]``.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


@dataclass(frozen=True)
class Sizes:
    """Input sizes of one run: real (GPU) or smoke (CPU)."""

    frame_hw: tuple[int, int]  # frames given to the HF depth teacher and the segmenters
    depth_input: int  # DA-V2 short side
    depth_frames: int  # frames per DA-V2 window (= its batch)
    vda_hw: tuple[int, int]  # VDA network input
    vda_frames: int  # frames per VDA clip
    boxes: int  # boxes per segmenter frame


REAL = Sizes(frame_hw=(1080, 1920), depth_input=518, depth_frames=8, vda_hw=(518, 924), vda_frames=32, boxes=50)
SMOKE = Sizes(frame_hw=(120, 200), depth_input=42, depth_frames=2, vda_hw=(70, 126), vda_frames=2, boxes=10)


@dataclass
class Row:
    teacher: str
    detail: str
    fps: float = math.nan
    peak_mib: float = math.nan
    note: str = ""


def timed(run: Callable[[], int], device: str, repeats: int) -> tuple[float, float]:
    """(frames per second, peak allocated GPU MiB) of ``repeats`` calls of ``run`` after one warm-up."""
    import torch

    cuda = device == "cuda"
    run()
    if cuda:
        torch.cuda.synchronize()
        torch.cuda.reset_peak_memory_stats()
    start = time.perf_counter()
    frames = sum(run() for _ in range(repeats))
    if cuda:
        torch.cuda.synchronize()
    seconds = time.perf_counter() - start
    peak = torch.cuda.max_memory_allocated() / 2**20 if cuda else math.nan
    return frames / seconds, peak


def vda_case(size: str, sizes: Sizes, device: str) -> tuple[str, Callable[[], int]]:
    import torch

    from teachers.vda import VideoDepthAnything

    model = VideoDepthAnything.from_config(size).to(device).eval()
    clip = torch.randn(1, sizes.vda_frames, 3, *sizes.vda_hw, device=device)

    def run() -> int:
        with torch.inference_mode(), torch.autocast("cuda", dtype=torch.float16, enabled=device == "cuda"):
            model(clip)
        return sizes.vda_frames

    return f"clip {sizes.vda_frames} x {sizes.vda_hw[0]}x{sizes.vda_hw[1]}", run


def saved(model_class: Any, config: Any, directory: Path) -> Path:
    """``model_class(config)`` with random weights, saved to ``directory``."""
    import torch

    torch.manual_seed(0)
    model_class(config).save_pretrained(directory)
    return directory


def depth_anything_config(large: bool, smoke: bool) -> Any:
    from transformers import DepthAnythingConfig

    if smoke:
        import hf_tiny

        return hf_tiny.depth_anything_config()
    if not large:
        return DepthAnythingConfig()  # the Small architecture
    backbone = {"model_type": "dinov2", "image_size": 518, "hidden_size": 1024, "num_hidden_layers": 24,
                "num_attention_heads": 16, "out_indices": [5, 12, 18, 24], "reshape_hidden_states": False}
    return DepthAnythingConfig(backbone_config=backbone, reassemble_hidden_size=1024,
                               neck_hidden_sizes=[256, 512, 1024, 1024], fusion_hidden_size=256)


def depth_anything_case(
    large: bool, sizes: Sizes, device: str, tmp: Path, smoke: bool
) -> tuple[str, Callable[[], int]]:
    from transformers import DepthAnythingForDepthEstimation

    from teachers.base import WindowInput
    from teachers.depth_anything_v2 import DepthAnythingV2Teacher
    from teachers.imaging import network_size

    directory = saved(DepthAnythingForDepthEstimation, depth_anything_config(large, smoke), tmp / f"da2-{large}")
    teacher = DepthAnythingV2Teacher(device, model=str(directory), input_size=sizes.depth_input,
                                     batch=sizes.depth_frames)
    t = sizes.depth_frames
    images = np.random.default_rng(0).integers(0, 256, (t, *sizes.frame_hw, 3), dtype=np.uint8)
    window = WindowInput(images, [Path(f"{i}.jpg") for i in range(t)], list(range(t)), tmp)

    def run() -> int:
        teacher.predict(window, features=("neck_4",))
        return t

    h, w = network_size(*sizes.frame_hw, sizes.depth_input)
    return f"{t} frames {sizes.frame_hw[1]}x{sizes.frame_hw[0]} -> {h}x{w}", run


def segmenter_config(name: str, smoke: bool) -> tuple[Any, Any]:
    from transformers import EdgeTamModel, Sam2Config, Sam2Model

    from teachers.repvit import edgetam_config

    if smoke:
        import hf_tiny

        return (Sam2Model, hf_tiny.sam2_config()) if name == "sam2" else (EdgeTamModel, hf_tiny.edgetam_config())
    return (Sam2Model, Sam2Config()) if name == "sam2" else (EdgeTamModel, edgetam_config())


def segmenter_case(name: str, sizes: Sizes, device: str, tmp: Path, smoke: bool) -> tuple[str, Callable[[], int]]:
    from teachers.base import SegmentRequest
    from teachers.sam2 import EdgeTamSegmenter, Sam2Segmenter

    directory = saved(*segmenter_config(name, smoke), tmp / name)
    cls = Sam2Segmenter if name == "sam2" else EdgeTamSegmenter
    segmenter = cls(device, model=str(directory), box_batch=64)
    h, w = sizes.frame_hw
    rng = np.random.default_rng(0)
    n = sizes.boxes
    x0, y0 = rng.uniform(0, w * 0.9, n), rng.uniform(0, h * 0.7, n)
    bw, bh = np.minimum(rng.uniform(0.02, 0.08, n) * w, w - x0), np.minimum(rng.uniform(0.1, 0.3, n) * h, h - y0)
    request = SegmentRequest(
        image=rng.integers(0, 256, (h, w, 3), dtype=np.uint8),
        boxes=np.stack([x0, y0, bw, bh], 1).astype(np.float32),
        regions=np.stack([x0, y0, np.ceil(x0 + bw), np.ceil(y0 + bh)], 1).astype(np.int32),
        track_ids=np.arange(n, dtype=np.int32),
        image_path=tmp / "0.jpg",
        sequence_dir=tmp,
    )

    def run() -> int:
        segmenter.segment(request)
        return 1

    s = segmenter.input_size
    return f"{n} boxes on {w}x{h} -> {s}x{s}", run


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5, help="timed calls per teacher, after one warm-up")
    parser.add_argument("--cpu-smoke", action="store_true", help="tiny configs on the CPU (checks this script)")
    args = parser.parse_args()

    import torch

    if args.cpu_smoke:
        device, sizes = "cpu", SMOKE
        print("CPU smoke run: tiny configs at small sizes; the numbers only show that the script works")
        sys.path.insert(0, str(REPO / "tests" / "teachers"))  # hf_tiny: the tests' tiny configs
    elif torch.cuda.is_available():
        device, sizes = "cuda", REAL
        print(f"device: {torch.cuda.get_device_name()}, torch {torch.__version__}, fp16 autocast")
    else:
        print("gpu_check: no CUDA device here; nothing to measure (--cpu-smoke checks the script on the CPU)")
        return 0

    rows: list[Row] = []
    failed = False
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        cases: list[tuple[str, Callable[[], tuple[str, Callable[[], int]]]]] = [
            ("vda-vits", lambda: vda_case("vits", sizes, device)),
            ("vda-vitl", lambda: vda_case("vitl", sizes, device)),
            ("depth-anything-v2-s", lambda: depth_anything_case(False, sizes, device, tmp, args.cpu_smoke)),
            ("depth-anything-v2-l", lambda: depth_anything_case(True, sizes, device, tmp, args.cpu_smoke)),
            ("sam2", lambda: segmenter_case("sam2", sizes, device, tmp, args.cpu_smoke)),
            ("edgetam", lambda: segmenter_case("edgetam", sizes, device, tmp, args.cpu_smoke)),
        ]
        for name, build in cases:
            try:
                detail, run = build()
            except ImportError as exc:  # e.g. teachers.vda not there yet
                rows.append(Row(name, "-", note=f"skipped: {exc}"))
                continue
            except Exception as exc:  # noqa: BLE001  (report every teacher, then fail)
                rows.append(Row(name, "-", note=f"FAILED to build: {type(exc).__name__}: {exc}"))
                failed = True
                continue
            try:
                fps, peak = timed(run, device, args.repeats)
                rows.append(Row(name, detail, fps, peak))
            except Exception as exc:  # noqa: BLE001
                rows.append(Row(name, detail, note=f"FAILED: {type(exc).__name__}: {str(exc)[:200]}"))
                failed = True
            finally:
                del run  # free this teacher before building the next
                if device == "cuda":
                    torch.cuda.empty_cache()
            print(f"  {name}: done", flush=True)

    print(f"\n{'teacher':<22}{'input':<40}{'frames/s':>10}{'peak GPU MiB':>14}  note")
    for row in rows:
        fps = f"{row.fps:.2f}" if not math.isnan(row.fps) else "-"
        peak = f"{row.peak_mib:.0f}" if not math.isnan(row.peak_mib) else "-"
        print(f"{row.teacher:<22}{row.detail:<40}{fps:>10}{peak:>14}  {row.note}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
