"""GPU check: teacher-only vs pipeline frames/s and peak GPU memory, vda + sam2, random weights, 1080p.

On a CUDA machine, in fp16 autocast, on a generated 1920 x 1080 JPEG sequence with ~40 moving
boxes per frame (synthetic frames; the speed of the networks does not depend on the pixels):

* Video Depth Anything ViT-S (``VideoDepthAnything.from_config('vits')``, random weights saved as
  a .pth and loaded by the ``vda`` teacher) on 32-frame windows, its network input 518 x 924:
  ``predict`` with features layer_2..layer_4, preprocessing on the CPU (cv2) and on the device;
* SAM 2.1 of hiera-tiny size (a transformers ``Sam2Config`` spelled out below, random weights,
  ``save_pretrained`` to a temp folder and loaded by the ``sam2`` teacher), 1024 x 1024 input:
  ``segment`` one frame at a time and ``segment_many`` with the encoder batched over 8 frames;
* the per-frame labels, ``compute_labels`` (numpy, CPU) and ``compute_labels_torch`` on the
  device, on a VDA depth map and the SAM 2 masks of a frame (with their parity in the note);
* "teachers only": the time the two teachers alone need for the sequence's windows and frames
  (window 32, stride 16; SAM 2 batched as the engine runs it), and "pipeline": ``label_sequence``
  on the same sequence with the same teachers (decode, stitching, segmentation, labels, shard
  writing with the features), labels on the host (numpy) and on the device (``labels_on="device"``:
  depth and masks stay on the GPU), with the ratio pipeline / teachers-only frames/s, i.e. how
  busy the pipeline keeps the teachers, and how far the two label paths differ; and the pipeline
  with ``--profile deptr-mot`` (the DepTR-MOT trainer's conventions, per training clip, at the
  trainer input 480 x 2048, loss-ready maps stored).

Nothing is downloaded. ``--cpu-smoke`` runs the same code path on the CPU at tiny sizes (tiny
SAM 2 config of the tests, a few 200 x 120 frames) to check this script itself; without CUDA and
without ``--cpu-smoke`` it says so and exits 0. ``--all-teachers`` adds the older per-teacher rows
(VDA ViT-L, Depth Anything V2 S/L, EdgeTAM). Exit status 1 if any row failed.

Run: ``python benchmarks/gpu_check.py [--cpu-smoke] [--frames N] [--repeats N] [--all-teachers]``.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
import time
import traceback
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Callable

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

FEATURES = ("layer_2", "layer_3", "layer_4")


@dataclass(frozen=True)
class Sizes:
    """Input sizes of one run: real (GPU) or smoke (CPU)."""

    frame_hw: tuple[int, int]  # frames of the generated sequence (and of the HF depth teacher)
    frames: int  # frames of the generated sequence
    window: int  # VDA window (frames per predict call) and the pipeline's window
    stride: int  # the pipeline's stride
    vda_input: int  # VDA input_size (518: the official one)
    boxes: int  # boxes per frame
    sam_batch: int  # frames per image-encoder call in segment_many
    # --all-teachers rows
    depth_input: int  # DA-V2 short side
    depth_frames: int  # frames per DA-V2 window (= its batch)
    vda_hw: tuple[int, int]  # VDA network input of the raw-model rows
    vda_frames: int  # frames per raw-model VDA clip


REAL = Sizes(frame_hw=(1080, 1920), frames=64, window=32, stride=16, vda_input=518, boxes=40, sam_batch=8,
             depth_input=518, depth_frames=8, vda_hw=(518, 924), vda_frames=32)
SMOKE = Sizes(frame_hw=(120, 200), frames=6, window=4, stride=2, vda_input=70, boxes=6, sam_batch=2,
              depth_input=42, depth_frames=2, vda_hw=(70, 126), vda_frames=2)


@dataclass
class Row:
    case: str
    detail: str
    fps: float = math.nan
    peak_mib: float = math.nan
    note: str = ""


class Gpu:
    """Peak-memory bookkeeping and synchronisation, no-ops on the CPU."""

    def __init__(self, device: str) -> None:
        import torch

        self.torch = torch
        self.cuda = device == "cuda"

    def sync(self) -> None:
        if self.cuda:
            self.torch.cuda.synchronize()

    def reset(self) -> None:
        if self.cuda:
            self.torch.cuda.synchronize()
            self.torch.cuda.empty_cache()
            self.torch.cuda.reset_peak_memory_stats()

    def peak(self) -> float:
        return self.torch.cuda.max_memory_allocated() / 2**20 if self.cuda else math.nan


def timed(run: Callable[[], int], gpu: Gpu, repeats: int, warmup: int = 1) -> tuple[float, float, float]:
    """(frames per second, seconds per call, peak allocated GPU MiB) of ``repeats`` calls of ``run``
    (each returns its frame count) after ``warmup`` calls."""
    for _ in range(warmup):
        run()
    gpu.reset()
    start = time.perf_counter()
    frames = sum(run() for _ in range(repeats))
    gpu.sync()
    seconds = time.perf_counter() - start
    return frames / seconds, seconds / repeats, gpu.peak()


# --- the generated sequence and the random-weight checkpoints ---


def write_sequence(root: Path, sizes: Sizes, seed: int = 0) -> Path:
    """A MOT-format sequence ``root/train/GPU-CHECK-01``: JPEG frames of a smooth background with
    ``sizes.boxes`` moving, overlapping people-shaped ellipses, and their gt boxes."""
    import cv2

    height, width = sizes.frame_hw
    rng = np.random.default_rng(seed)
    seq = root / "train" / "GPU-CHECK-01"
    (seq / "img1").mkdir(parents=True)
    (seq / "gt").mkdir()
    coarse = rng.integers(40, 220, (max(2, height // 60), max(2, width // 60), 3), dtype=np.uint8)
    background = cv2.resize(coarse, (width, height), interpolation=cv2.INTER_CUBIC)
    n = sizes.boxes
    bw = rng.uniform(0.02, 0.07, n) * width
    bh = np.minimum(bw * rng.uniform(2.0, 3.0, n), 0.6 * height)
    x = rng.uniform(-0.05 * width, width - 0.95 * bw, n)
    y = rng.uniform(0, height - bh, n)
    vx = rng.uniform(-0.004, 0.004, n) * width
    colours = rng.integers(0, 256, (n, 3))
    lines = []
    for f in range(1, sizes.frames + 1):
        image = background.copy()
        for i in np.argsort(y + bh):  # far (higher up) first
            centre = (int(x[i] + bw[i] / 2), int(y[i] + bh[i] / 2))
            cv2.ellipse(image, centre, (max(1, int(bw[i] / 2)), max(1, int(bh[i] / 2))), 0, 0, 360,
                        tuple(int(c) for c in colours[i]), -1)
            lines.append(f"{f},{i + 1},{x[i]:.2f},{y[i]:.2f},{bw[i]:.2f},{bh[i]:.2f},1,1,1.0")
        cv2.imwrite(str(seq / "img1" / f"{f:06d}.jpg"), image, [cv2.IMWRITE_JPEG_QUALITY, 90])
        x += vx
    (seq / "gt" / "gt.txt").write_text("\n".join(lines) + "\n")
    (seq / "seqinfo.ini").write_text(
        "[Sequence]\nname=GPU-CHECK-01\nimDir=img1\nframeRate=30\n"
        f"seqLength={sizes.frames}\nimWidth={width}\nimHeight={height}\nimExt=.jpg\n"
        "\n[labelgen]\nsynthetic = true\n"
    )
    return seq


def vda_checkpoint(tmp: Path) -> Path:
    """VDA ViT-S with random weights, saved as a .pth state dict."""
    import torch

    from teachers.depth.vda.model import VideoDepthAnything

    torch.manual_seed(0)
    path = tmp / "video_depth_anything_vits.pth"
    torch.save(VideoDepthAnything.from_config("vits").state_dict(), path)
    return path


def sam2_hiera_tiny_config() -> Any:
    """A transformers SAM 2.1 config of hiera-tiny size (facebook/sam2.1-hiera-tiny's architecture):
    the tests' tiny config (tests/teachers/hf_tiny.py) at full scale, 1024 x 1024 input."""
    from transformers import Sam2Config, Sam2HieraDetConfig, Sam2VisionConfig

    hiera = Sam2HieraDetConfig(
        hidden_size=96,
        num_attention_heads=1,
        image_size=[1024, 1024],
        blocks_per_stage=[1, 2, 7, 2],
        embed_dim_per_stage=[96, 192, 384, 768],
        num_attention_heads_per_stage=[1, 2, 4, 8],
        window_size_per_stage=[8, 4, 14, 7],
        global_attention_blocks=[5, 7, 9],
        window_positional_embedding_background_size=[7, 7],
    )
    vision = Sam2VisionConfig(
        backbone_config=hiera,
        backbone_channel_list=[768, 384, 192, 96],
        backbone_feature_sizes=[[256, 256], [128, 128], [64, 64]],
        fpn_hidden_size=256,
    )
    return Sam2Config(
        vision_config=vision,
        prompt_encoder_config={"hidden_size": 256, "image_size": 1024, "patch_size": 16},
        mask_decoder_config={"hidden_size": 256, "mlp_dim": 2048, "num_attention_heads": 8, "iou_head_hidden_dim": 256},
    )


def saved(model_class: Any, config: Any, directory: Path) -> Path:
    """``model_class(config)`` with random weights, saved to ``directory``."""
    import torch

    torch.manual_seed(0)
    model_class(config).save_pretrained(directory)
    return directory


def sam2_dir(tmp: Path, smoke: bool) -> Path:
    from transformers import Sam2Model

    if smoke:
        import hf_tiny

        return saved(Sam2Model, hf_tiny.sam2_config(), tmp / "sam2")
    return saved(Sam2Model, sam2_hiera_tiny_config(), tmp / "sam2")


# --- the vda + sam2 rows ---


def requests_of(seq: Any, count: int) -> list[Any]:
    """SegmentRequests of the sequence's first ``count`` frames (as the pipeline builds them)."""
    from teachers.base import SegmentRequest

    width, height = seq.size
    out = []
    for index in range(count):
        frame = seq.frame_at(index)
        boxes = frame.boxes
        out.append(SegmentRequest(
            image=frame.load_image(), boxes=boxes.xywh, regions=boxes.regions(width, height),
            track_ids=boxes.track_id, image_path=frame.image_path, sequence_dir=seq.path,
        ))
    return out


def pipeline_rows(sizes: Sizes, device: str, tmp: Path, smoke: bool, repeats: int, rows: list[Row]) -> bool:
    """Every vda + sam2 row; False if one failed."""
    import torch

    from labelgen.labels import compute_labels
    from labelgen.labels_torch import compute_labels_torch
    from labelgen.mot import Sequence
    from labelgen.pipeline import DefaultProfile, DeptrMotProfile, RunConfig, label_sequence
    from labelgen.windows import plan_label_windows
    from teachers.base import MaskSet, WindowInput
    from teachers.segment.sam2 import Sam2Segmenter
    from teachers.depth.vda.adapter import VideoDepthAnythingTeacher
    from teachers.depth.vda.preprocess import effective_input_size, network_size, prepare_frames, prepare_frames_on_device

    gpu = Gpu(device)
    ok = True
    seq_dir = write_sequence(tmp / "data", sizes)
    seq = Sequence.open(seq_dir)
    height, width = sizes.frame_hw
    frames_text = f"{sizes.window} x {width}x{height}"
    checkpoint = vda_checkpoint(tmp)
    model_dir = sam2_dir(tmp, smoke)
    images = np.stack([seq.frame_at(i).load_image() for i in range(min(sizes.window, sizes.frames))])
    window = WindowInput(images, [seq.frame_at(i).image_path for i in range(len(images))],
                         list(range(1, len(images) + 1)), seq.path)
    net_h, net_w = network_size(height, width, effective_input_size(height, width, sizes.vda_input))
    vda_fps: float | None = None
    depth_map = None

    def attempt(case: str, detail: str, body: Callable[[], Row]) -> Row | None:
        nonlocal ok
        try:
            row = body()
        except Exception as exc:  # noqa: BLE001 - report every row, then fail
            traceback.print_exc()
            row = Row(case, detail, note=f"FAILED: {type(exc).__name__}: {str(exc)[:160]}")
            ok = False
        rows.append(row)
        print(f"  {case}: done", flush=True)
        return row

    teachers: dict[str, VideoDepthAnythingTeacher] = {}
    predictions: dict[str, Any] = {}
    pipeline_mode = "device" if device == "cuda" else "cpu"  # what preprocess=auto picks

    def vda_row(mode: str) -> Row:
        nonlocal vda_fps, depth_map
        teacher = VideoDepthAnythingTeacher(device, checkpoint=checkpoint, size="vits",
                                            input_size=sizes.vda_input, preprocess=mode)
        teachers[mode] = teacher

        def run() -> int:
            predictions[mode] = teacher.predict(window, FEATURES)
            return len(images)

        fps, _, peak = timed(run, gpu, repeats)
        note = ""
        if mode == "device":
            size = (net_h, net_w)
            cv2_input = prepare_frames(images[:4], size).numpy()
            torch_input = prepare_frames_on_device(images[:4], size, device).cpu().numpy()
            note = f"input vs cv2: max|d| {np.abs(cv2_input - torch_input).max():.1e}"
            if "cpu" in predictions:
                ref, got = predictions["cpu"].depth, predictions["device"].depth
                note += f"; depth vs cpu path: {np.abs(got - ref).max() / max(np.abs(ref).max(), 1e-12):.1e} of max"
        if mode == pipeline_mode:
            vda_fps = fps
            depth_map = predictions[mode].depth[0]
        return Row(f"vda-s predict, preprocess={mode}", f"{frames_text} -> {net_h}x{net_w}, 3 maps", fps, peak, note)

    for mode in ("cpu", "device"):
        attempt(f"vda-s preprocess={mode}", frames_text, lambda mode=mode: vda_row(mode))

    requests = requests_of(seq, min(sizes.sam_batch, sizes.frames))
    n_boxes = int(np.mean([len(r) for r in requests]))
    sam_fps: float | None = None
    masks_frame0: dict[str, Any] = {}
    segmenters: dict[int, Sam2Segmenter] = {}

    def sam_row(batch: int) -> Row:
        nonlocal sam_fps
        segmenter = Sam2Segmenter(device, model=str(model_dir), box_batch=64, batch=batch)
        segmenters[batch] = segmenter
        result: dict[str, Any] = {}
        if batch == 1:
            def run() -> int:
                result["masks"] = [segmenter.segment(r) for r in requests]
                return len(requests)
        else:
            def run() -> int:
                result["masks"] = segmenter.segment_many(requests)
                return len(requests)
        fps, _, peak = timed(run, gpu, repeats)
        masks_frame0[f"b{batch}"] = result["masks"]
        note = ""
        if batch == sizes.sam_batch:  # what the pipeline runs: the segment stage takes a window's frames at once
            sam_fps = fps
        if batch != 1 and "b1" in masks_frame0:
            pairs = [(a, b) for x, y in zip(masks_frame0["b1"], result["masks"]) for a, b in zip(x.masks, y.masks)]
            differ = sum(int(np.count_nonzero(a != b)) for a, b in pairs)
            total = sum(a.size for a, _ in pairs)
            note = "masks == segment(): " + ("identical" if differ == 0 else f"{differ}/{total} pixels differ")
        what = "segment() per frame" if batch == 1 else f"segment_many, batch={batch}"
        s = segmenter.input_size
        return Row(f"sam2 {what}", f"{n_boxes} boxes on {width}x{height} -> {s}x{s}", fps, peak, note)

    attempt("sam2 batch=1", "", lambda: sam_row(1))
    attempt(f"sam2 batch={sizes.sam_batch}", "", lambda: sam_row(sizes.sam_batch))

    # labels of one frame: numpy on the CPU vs torch on the device (depth and masks already there)
    def labels_rows() -> Row:
        if depth_map is None or "b1" not in masks_frame0:
            raise RuntimeError("needs the vda and sam2 rows")
        request = requests[0]
        masks = masks_frame0["b1"][0]
        clipped = seq.frame_at(0).boxes.clipped
        kind = teachers[pipeline_mode].kind
        want = compute_labels(depth_map, kind, request.regions, masks, clipped)
        t_numpy = _median_seconds(lambda: compute_labels(depth_map, kind, request.regions, masks, clipped), repeats + 2)
        depth_t = torch.from_numpy(depth_map).to(device)
        masks_t = MaskSet([torch.from_numpy(m).to(device) for m in masks.masks], masks.fallback)
        gpu.reset()
        got = compute_labels_torch(depth_t, kind, request.regions, masks_t, clipped)
        t_torch = _median_seconds(lambda: compute_labels_torch(depth_t, kind, request.regions, masks_t, clipped),
                                  repeats + 2)
        peak = gpu.peak()
        rel = 0.0
        for a, b in ((got.depth, want.depth), (got.depth_median, want.depth_median), (got.quantiles, want.quantiles)):
            fine = np.isfinite(b)
            if fine.any():
                rel = max(rel, float(np.max(np.abs(a[fine] - b[fine]) / np.maximum(np.abs(b[fine]), 1e-30))))
        same = np.array_equal(got.mask_pixels, want.mask_pixels) and np.array_equal(got.flags, want.flags)
        rows.append(Row("labels numpy (CPU)", f"{len(request)} boxes, {width}x{height}", 1 / t_numpy, math.nan,
                        f"{t_numpy * 1e3:.1f} ms/frame"))
        return Row(f"labels torch ({device})", f"{len(request)} boxes, {width}x{height}", 1 / t_torch, peak,
                   f"{t_torch * 1e3:.1f} ms/frame; vs numpy: max rel {rel:.1e}, counts/flags "
                   + ("equal" if same else "DIFFER"))

    attempt("labels", "", labels_rows)

    plan = plan_label_windows(sizes.frames, sizes.window, sizes.stride)
    network_frames = sum(len(w.indices) for w in plan)
    seq_text = f"{sizes.frames} frames, window {sizes.window}/{sizes.stride}, {n_boxes} boxes"
    teacher_only = math.nan
    if vda_fps and sam_fps:
        seconds = network_frames / vda_fps + sizes.frames / sam_fps
        teacher_only = sizes.frames / seconds
        rows.append(Row("teachers only (vda + sam2)", seq_text, teacher_only, math.nan,
                        f"{len(plan)} windows = {network_frames} vda frames + {sizes.frames} sam2 frames"))

    shards: dict[str, Path] = {}

    def pipeline_row(labels_on: str) -> Row:
        depth = teachers.get(pipeline_mode)
        segmenter = segmenters.get(sizes.sam_batch)
        if depth is None or segmenter is None:
            raise RuntimeError("needs the vda and sam2 teachers")
        config = RunConfig(depth=f"vda:checkpoint={checkpoint}", segmenter=f"sam2:model={model_dir}", features=FEATURES,
                           profile=DefaultProfile(window=sizes.window, stride=sizes.stride, labels_on=labels_on))
        out = tmp / f"shards-{labels_on}"
        out.mkdir(exist_ok=True)
        shards[labels_on] = out / "GPU-CHECK-01.h5"
        gpu.reset()
        start = time.perf_counter()
        result = label_sequence(seq, depth, segmenter, config, shards[labels_on])
        gpu.sync()
        seconds = time.perf_counter() - start
        fps = sizes.frames / seconds
        ratio = fps / teacher_only if math.isfinite(teacher_only) else math.nan
        note = f"{result.instances} instances; pipeline / teachers only = {ratio:.2f}"
        if labels_on == "device" and "host" in shards:
            note += "; labels vs host: " + _shard_label_difference(shards["host"], shards["device"])
        where = "numpy on the CPU" if labels_on == "host" else f"torch on {device}, depth and masks kept there"
        return Row(f"pipeline, labels on {labels_on}", f"{seq_text}, 3 maps stored, {where}", fps, gpu.peak(), note)

    def deptr_row() -> Row:
        """--profile deptr-mot: the trainer's conventions, per training clip, loss-ready maps stored."""
        depth = teachers.get(pipeline_mode)
        segmenter = segmenters.get(sizes.sam_batch)
        if depth is None or segmenter is None:
            raise RuntimeError("needs the vda and sam2 teachers")
        trainer_input = "native" if smoke else "480x2048"
        config = RunConfig(depth=f"vda:checkpoint={checkpoint}", segmenter=f"sam2:model={model_dir}",
                           profile=DeptrMotProfile(trainer_inputs=(trainer_input,), feature_format="loss-ready",
                                                   **({"clip_length": 3, "clip_interval": 2} if smoke else {})))
        out = tmp / "shards-deptr"
        out.mkdir(exist_ok=True)
        gpu.reset()
        start = time.perf_counter()
        result = label_sequence(seq, depth, segmenter, config, out / "GPU-CHECK-01.h5")
        gpu.sync()
        fps = sizes.frames / (time.perf_counter() - start)
        return Row("pipeline, --profile deptr-mot", f"{sizes.frames} frames, clips of {config.profile.clip_length}, "
                   f"trainer input {trainer_input}, loss-ready maps", fps, gpu.peak(), f"{result.instances} instances")

    for labels_on in ("host", "device"):
        attempt(f"pipeline, labels on {labels_on}", "", lambda labels_on=labels_on: pipeline_row(labels_on))
    attempt("pipeline, --profile deptr-mot", "", deptr_row)
    return ok


def _shard_label_difference(host: Path, device: Path) -> str:
    """The largest relative difference of the label columns of two shards of one sequence."""
    import h5py

    worst = 0.0
    with h5py.File(host) as a, h5py.File(device) as b:
        for name in ("depth", "depth_median"):
            x, y = a[f"instances/{name}"][()], b[f"instances/{name}"][()]
            if x.shape != y.shape:
                return f"{name} has {y.shape} rows, host {x.shape}"
            fine = np.isfinite(x) & np.isfinite(y)
            if fine.any():
                worst = max(worst, float(np.max(np.abs(x[fine] - y[fine]) / np.maximum(np.abs(x[fine]), 1e-30))))
        same = all(np.array_equal(a[f"instances/{k}"][()], b[f"instances/{k}"][()]) for k in ("mask_pixels", "flags"))
    return f"max rel {worst:.1e}, mask pixels/flags " + ("equal" if same else "DIFFER")


def _median_seconds(run: Callable[[], Any], repeats: int) -> float:
    run()
    times = []
    for _ in range(max(1, repeats)):
        start = time.perf_counter()
        run()
        times.append(time.perf_counter() - start)
    return float(np.median(times))


# --- --all-teachers: the raw per-teacher rows ---


def vda_case(size: str, sizes: Sizes, device: str) -> tuple[str, Callable[[], int]]:
    import torch

    from teachers.depth.vda.model import VideoDepthAnything

    model = VideoDepthAnything.from_config(size).to(device).eval()
    clip = torch.randn(1, sizes.vda_frames, 3, *sizes.vda_hw, device=device)

    def run() -> int:
        with torch.inference_mode(), torch.autocast("cuda", dtype=torch.float16, enabled=device == "cuda"):
            model(clip)
        return sizes.vda_frames

    return f"clip {sizes.vda_frames} x {sizes.vda_hw[0]}x{sizes.vda_hw[1]}", run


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
    from teachers.depth.depth_anything_v2 import DepthAnythingV2Teacher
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


def edgetam_case(sizes: Sizes, device: str, tmp: Path, smoke: bool) -> tuple[str, Callable[[], int]]:
    from transformers import EdgeTamModel

    from teachers.segment.repvit_model import edgetam_config
    from teachers.segment.sam2 import EdgeTamSegmenter

    if smoke:
        import hf_tiny

        config = hf_tiny.edgetam_config()
    else:
        config = edgetam_config()
    directory = saved(EdgeTamModel, config, tmp / "edgetam")
    segmenter = EdgeTamSegmenter(device, model=str(directory), box_batch=64)
    h, w = sizes.frame_hw
    sequence = write_sequence(tmp / "edgetam-data", replace(sizes, frames=1))
    from labelgen.mot import Sequence

    (request,) = requests_of(Sequence.open(sequence), 1)

    def run() -> int:
        segmenter.segment(request)
        return 1

    s = segmenter.input_size
    return f"{len(request)} boxes on {w}x{h} -> {s}x{s}", run


def teacher_rows(sizes: Sizes, device: str, tmp: Path, smoke: bool, repeats: int, rows: list[Row]) -> bool:
    import torch

    gpu = Gpu(device)
    ok = True
    cases: list[tuple[str, Callable[[], tuple[str, Callable[[], int]]]]] = [
        ("raw vda-vitl forward", lambda: vda_case("vitl", sizes, device)),
        ("depth-anything-v2-s", lambda: depth_anything_case(False, sizes, device, tmp, smoke)),
        ("depth-anything-v2-l", lambda: depth_anything_case(True, sizes, device, tmp, smoke)),
        ("edgetam segment()", lambda: edgetam_case(sizes, device, tmp, smoke)),
    ]
    for name, build in cases:
        try:
            detail, run = build()
            fps, _, peak = timed(run, gpu, repeats)
            rows.append(Row(name, detail, fps, peak))
        except Exception as exc:  # noqa: BLE001
            rows.append(Row(name, "-", note=f"FAILED: {type(exc).__name__}: {str(exc)[:160]}"))
            ok = False
        finally:
            run = None  # free this teacher before building the next
            if device == "cuda":
                torch.cuda.empty_cache()
        print(f"  {name}: done", flush=True)
    return ok


def print_table(rows: list[Row]) -> None:
    widths = (max(len(r.case) for r in rows) + 2, max(len(r.detail) for r in rows) + 2)
    header = f"{'case':<{widths[0]}}{'input':<{widths[1]}}{'frames/s':>10}{'peak GPU MiB':>14}  note"
    print("\n" + header)
    print("-" * len(header))
    for row in rows:
        fps = f"{row.fps:.1f}" if not math.isnan(row.fps) else "-"
        peak = f"{row.peak_mib:.0f}" if not math.isnan(row.peak_mib) else "-"
        print(f"{row.case:<{widths[0]}}{row.detail:<{widths[1]}}{fps:>10}{peak:>14}  {row.note}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=None, help="timed calls per row after one warm-up (3; smoke: 1)")
    parser.add_argument("--frames", type=int, default=None, help="frames of the generated sequence (64; smoke: 6)")
    parser.add_argument("--cpu-smoke", action="store_true", help="the same code path, tiny, on the CPU (checks this script)")
    parser.add_argument("--all-teachers", action="store_true", help="also VDA ViT-L, Depth Anything V2 S/L, EdgeTAM")
    args = parser.parse_args()

    os.environ.setdefault("HF_HUB_OFFLINE", "1")  # nothing is downloaded
    import torch
    import transformers

    transformers.utils.logging.disable_progress_bar()
    if args.cpu_smoke:
        device, sizes, repeats = "cpu", SMOKE, 1
        print("CPU smoke run: tiny configs at small sizes; the numbers only show that the script works")
        sys.path.insert(0, str(REPO / "tests" / "teachers"))  # hf_tiny: the tests' tiny configs
    elif torch.cuda.is_available():
        device, sizes, repeats = "cuda", REAL, 3
        print(f"device: {torch.cuda.get_device_name()}, torch {torch.__version__}, fp16 autocast")
    else:
        print("gpu_check: no CUDA device here; nothing to measure (--cpu-smoke checks the script on the CPU)")
        return 0
    if args.repeats is not None:
        repeats = max(1, args.repeats)
    if args.frames is not None:
        sizes = replace(sizes, frames=max(1, args.frames))

    started = time.perf_counter()
    rows: list[Row] = []
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        ok = pipeline_rows(sizes, device, tmp, args.cpu_smoke, repeats, rows)
        if args.all_teachers:
            ok = teacher_rows(sizes, device, tmp, args.cpu_smoke, repeats, rows) and ok
    print_table(rows)
    print(f"\n({time.perf_counter() - started:.0f} s; frames/s of a 'frames' row counts frames of the sequence)")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
