"""How busy the label engine keeps an accelerator: serial vs overlapped, on a simulated one.

The accelerator here is a **benchmark-only stand-in** (``SimulatedAccelerator``, with the
``SimulatedDepth`` and ``SimulatedSegmenter`` teachers on it): nothing is computed, each call
takes a fixed time per frame in ``time.sleep`` (which releases the GIL, as a CUDA call does;
features float16 as the vda adapter returns them from CUDA, ``--teacher-features``) and returns
outputs of Video Depth Anything ViT-S's shapes at 518x924 (depth (T, 518, 924) float32; features
layer_2 (96, 74, 132), layer_3 (192, 37, 66), layer_4 (384, 19, 33) per frame) and full-box masks.
They are defined in this file only, never registered as teachers.

Like one GPU, the simulated accelerator runs one "kernel" at a time, in a device thread of its
own, back to back while any is queued: a depth call launches one kernel per frame of its window
and waits for them, a segmenter call one per frame it is handed (the frames a window finalises,
in one call, as the sam2 adapter batches them); each calling thread is a stream and streams take
turns kernel by kernel, so a segmenter call from the post-processing stage waits at most one
depth kernel, as work from two host threads does on one GPU. The busy fraction printed is
(nominal time of the kernels run) / (wall time of the sequence); in the serial engine it is the
teachers' time in their calls over the wall time (in the overlapped one their calls also wait
for each other's kernels, so that sum would count some time twice). The overlapped engine is
measured on two models of one device: **kernels** (the above: two threads' calls interleave
kernel by kernel, as CUDA streams do) and **calls** (one call at a time, a lock around each:
what a teacher that synchronises the device at its end, or a device without concurrent
streams, gives); neither ever runs two kernels at once.

On a generated 1920x1080 MOT sequence (JPEGs written with OpenCV, seqinfo.ini, gt.txt with
>= 30 boxes per frame), with features layer_2..layer_4 stored as float16, it prints the busy
fraction of the serial engine and of the overlapped one on both device models at 20 + 10 ms and
at 10 + 5 ms per frame (depth per window frame + segmenter per frame), and the ratio of the
one-call-at-a-time figure to the serial one, all in one run.

``--stages`` adds each engine stage's milliseconds per frame (wall / its thread's CPU; "starved":
waiting for input, "blocked": waiting for room downstream); ``--profile`` a cProfile of the
calling thread. Run: ``python benchmarks/bench_overlap.py [--frames 120] [--repeats 2] [--stages]``.
"""

from __future__ import annotations

import argparse
import inspect
import os
import sys
import tempfile
import threading
import time
from collections import deque
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Sequence

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from labelgen.mot import Sequence as MotSequence  # noqa: E402
from labelgen.pipeline import DefaultProfile, RunConfig, label_sequence  # noqa: E402
from teachers.base import (  # noqa: E402
    DepthKind, DepthPrediction, DepthTeacher, FeatureMap, MaskSet, SegmentRequest, Segmenter, WindowInput, place,
)

WIDTH, HEIGHT = 1920, 1080
NET_H, NET_W = 518, 924  # VDA-S input for 1080p: 518 short side, multiples of 14
FEATURES = {  # name -> (channels, h, w, stride) of VDA ViT-S at 518x924
    "layer_2": (96, 74, 132, 7.0),
    "layer_3": (192, 37, 66, 14.0),
    "layer_4": (384, 19, 33, 518 / 19),
}


class _FifoLock:
    """A lock granted in the order it was asked for (``threading.Lock`` promises no order: the
    thread that just released it often takes it again, which no device queue does)."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._queue: deque[object] = deque()

    def __enter__(self) -> None:
        me = object()
        with self._cond:
            self._queue.append(me)
            while self._queue[0] is not me:
                self._cond.wait()

    def __exit__(self, *exc: object) -> None:
        with self._cond:
            self._queue.popleft()
            self._cond.notify_all()


class SimulatedAccelerator:
    """BENCHMARK-ONLY STAND-IN for one GPU. A device thread runs "kernels" back to back; each
    calling thread has its own stream (a FIFO of kernels), and streams take turns kernel by
    kernel, as CUDA streams of two host threads share one GPU. :meth:`run` submits kernels and
    waits for them, as a call that launches work and then copies the result back.

    Kernels run on the device's own clock: one starts when the previous one ends (or when it is
    submitted, if the device was idle then) and the device thread sleeps until its end, so that
    a late wake-up of that thread on a busy CPU delays the caller's notification, never the
    device's next kernel (a GPU needs no CPU to run what is queued). ``busy`` adds up the
    kernels' durations."""

    def __init__(self, streams: bool = True, whole_calls: bool = False) -> None:
        self._streams_take_turns = streams  # False: one queue, kernels in submission order
        # True: a call's kernels run before any other call's (a lock around each call, taken in
        # the order the calls come: a teacher that synchronises the device at its end)
        self._call_lock = _FifoLock() if whole_calls else None
        self._cond = threading.Condition()
        self._streams: dict[int, deque[tuple[float, float, threading.Event]]] = {}  # (seconds, submitted, done)
        self._turn: deque[int] = deque()  # streams with kernels queued, in turn order
        self._closed = False
        self._free_at = 0.0  # device clock: when the last kernel started ends
        self.busy = 0.0
        self.gaps: list[tuple[float, float]] = []  # (device time, seconds) the device sat idle between kernels
        self._device = threading.Thread(target=self._execute, name="simulated-accelerator", daemon=True)
        self._device.start()

    def run(self, kernels: list[float]) -> None:
        if self._call_lock is None:
            self._submit_and_wait(kernels)
            return
        with self._call_lock:
            self._submit_and_wait(kernels)

    def _submit_and_wait(self, kernels: list[float]) -> None:
        stream = threading.get_ident() if self._streams_take_turns else 0
        with self._cond:
            queued = self._streams.setdefault(stream, deque())
            if not queued:
                self._turn.append(stream)
            done = [threading.Event() for _ in kernels]
            now = time.perf_counter()
            queued.extend((seconds, now, event) for seconds, event in zip(kernels, done))
            self._cond.notify_all()
        done[-1].wait()

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify_all()
        self._device.join()

    def _execute(self) -> None:
        while True:
            with self._cond:
                while not self._turn and not self._closed:
                    self._cond.wait()
                if not self._turn:
                    return
                stream = self._turn.popleft()
                seconds, submitted, done = self._streams[stream].popleft()
                if self._streams[stream]:
                    self._turn.append(stream)  # its next kernel after the other streams' next
            if submitted > self._free_at and self._free_at:
                self.gaps.append((self._free_at, submitted - self._free_at))
            self._free_at = max(self._free_at, submitted) + seconds
            delay = self._free_at - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
            self.busy += seconds
            done.set()


class SimulatedDepth(DepthTeacher):
    """BENCHMARK-ONLY STAND-IN: ``ms`` per window frame on the simulated accelerator; returns
    precomputed VDA-S-shaped relative disparity and features (the same arrays every call), the
    features in ``feature_dtype`` (float16: what the vda adapter hands back from CUDA)."""

    name = "simulated-depth"
    description = "BENCHMARK-ONLY STAND-IN: sleeps on a simulated accelerator, VDA-S output shapes"
    stand_in = True
    kind = DepthKind.RELATIVE_DISPARITY
    max_window = 64
    feature_strides = {name: spec[3] for name, spec in FEATURES.items()}

    def __init__(self, accelerator: SimulatedAccelerator, ms: float, window: int, feature_dtype: str = "float16") -> None:
        super().__init__()
        self.accelerator, self.seconds = accelerator, ms / 1000
        rng = np.random.default_rng(0)
        rows = np.linspace(0.2, 1.0, NET_H, dtype=np.float32)[:, None]
        cols = np.linspace(0.0, 0.1, NET_W, dtype=np.float32)[None, :]
        # A disparity that changes from slot to slot, so the windows' overlaps need a real fit.
        self._depth = np.stack([rows + cols * (1 + 0.05 * t) for t in range(window)]).astype(np.float32)
        self._features = {
            name: FeatureMap(rng.standard_normal((window, c, h, w), dtype=np.float32).astype(feature_dtype), stride)
            for name, (c, h, w, stride) in FEATURES.items()
        }

    def _predict(self, window: WindowInput, features: Sequence[str] = ()) -> DepthPrediction:
        t = window.images.shape[0]
        self.accelerator.run([self.seconds] * t)  # one kernel per frame, launched together
        return DepthPrediction(self._depth[:t], self.kind, {n: FeatureMap(self._features[n].data[:t], self._features[n].stride) for n in features})


class SimulatedSegmenter(Segmenter):
    """BENCHMARK-ONLY STAND-IN: ``ms`` per frame on the simulated accelerator; full-box masks."""

    name = "simulated-segmenter"
    description = "BENCHMARK-ONLY STAND-IN: sleeps on a simulated accelerator, full-box masks"
    stand_in = True

    def __init__(self, accelerator: SimulatedAccelerator, ms: float) -> None:
        super().__init__()
        self.accelerator, self.seconds = accelerator, ms / 1000

    def _segment_many(self, requests: list[SegmentRequest]) -> list[MaskSet]:
        """One call for the frames a window finalises, as the sam2 adapter batches them
        (``--segmenter sam2:batch=8``): one kernel per frame."""
        self.accelerator.run([self.seconds] * len(requests))
        return [self._masks(request) for request in requests]

    def _segment(self, request: SegmentRequest) -> MaskSet:
        self.accelerator.run([self.seconds])
        return self._masks(request)

    @staticmethod
    def _masks(request: SegmentRequest) -> MaskSet:
        masks = []
        for i in range(len(request)):
            x0, y0, x1, y1 = own = request.box_region(i)
            masks.append(place(np.ones((y1 - y0, x1 - x0), bool), own, request.region_of(i)))
        return MaskSet.empty_flags(masks)


def make_sequence(root: Path, frames: int, people: int, seed: int = 0) -> Path:
    """A 1920x1080 MOT sequence: textured background, ``people`` moving boxes (MOT17-like sizes)."""
    rng = np.random.default_rng(seed)
    seq = root / "BENCH-1080"
    (seq / "img1").mkdir(parents=True)
    (seq / "gt").mkdir()
    noise = cv2.GaussianBlur(rng.normal(0, 40, (HEIGHT + 64, WIDTH + 256, 3)).astype(np.float32), (0, 0), 1.2)
    ramp = np.linspace(60, 180, HEIGHT + 64, dtype=np.float32)[:, None, None]
    background = np.clip(ramp + noise, 0, 255).astype(np.uint8)
    heights = rng.uniform(90, 460, people)
    xs = rng.uniform(0, WIDTH, people)
    vx = rng.uniform(-6, 6, people)
    colors = rng.integers(30, 230, (people, 3))
    lines = []
    for f in range(1, frames + 1):
        shift = (2 * f) % 256
        image = background[(f % 64):(f % 64) + HEIGHT, shift:shift + WIDTH].copy()
        for k in np.argsort(heights):  # far (small) first
            h = heights[k]
            w = 0.4 * h
            x = (xs[k] + vx[k] * f) % (WIDTH + w) - w
            bottom = 0.45 * HEIGHT + 1.2 * h
            y = bottom - h
            x0, y0, x1, y1 = int(max(x, 0)), int(max(y, 0)), int(min(x + w, WIDTH)), int(min(bottom, HEIGHT))
            if x1 - x0 < 2 or y1 - y0 < 2:
                continue
            patch = image[y0:y1, x0:x1].astype(np.int16) // 3 + colors[k] * 2 // 3
            image[y0:y1, x0:x1] = patch.astype(np.uint8)
            lines.append(f"{f},{k + 1},{x:.2f},{y:.2f},{w:.2f},{h:.2f},1,1,1.0")
        cv2.imwrite(str(seq / "img1" / f"{f:06d}.jpg"), image, [cv2.IMWRITE_JPEG_QUALITY, 92])
    (seq / "gt" / "gt.txt").write_text("\n".join(lines) + "\n")
    (seq / "seqinfo.ini").write_text(
        f"[Sequence]\nname=BENCH-1080\nimDir=img1\nframeRate=30\nseqLength={frames}\n"
        f"imWidth={WIDTH}\nimHeight={HEIGHT}\nimExt=.jpg\n"
    )
    return seq


def has_engine_choice() -> bool:
    return "overlap" in inspect.signature(label_sequence).parameters


class _StageTimes:
    """The engine's per-stage timers of the last sequence (labelgen.engine.Totals), caught on
    their way back from engine.run to label_sequence (which returns only its summary)."""

    def __init__(self) -> None:
        self.totals = None
        try:
            from labelgen import engine
        except ImportError:  # an engine without stages (before labelgen.engine)
            return
        run = engine.run

        def spy(*args, **kwargs):
            self.totals = run(*args, **kwargs)
            return self.totals

        engine.run = spy

    def line(self, frames: int) -> str:
        if self.totals is None:
            return ""
        t = self.totals
        return "  ".join(
            f"{name} {1000 * t.stage_seconds[name] / frames:.1f}/{1000 * t.stage_cpu[name] / frames:.1f}"
            for name in t.stage_seconds
        )


STAGES = _StageTimes()


@dataclass
class Run:
    busy: float  # accelerator busy / wall
    wall: float  # seconds, label_sequence
    cpu: float  # seconds of process CPU
    idle_between: float  # seconds the accelerator sat idle between two kernels
    stages: str = ""


def label_once(seq: MotSequence, out: Path, depth_ms: float, seg_ms: float, overlap: bool, args: argparse.Namespace,
               profile: bool = False, whole_calls: bool = False) -> Run:
    """Label ``seq`` once on a fresh simulated accelerator (``whole_calls``: one call at a time)."""
    accelerator = SimulatedAccelerator(streams=not args.one_queue, whole_calls=whole_calls)
    depth = SimulatedDepth(accelerator, depth_ms, args.window, args.teacher_features)
    segmenter = SimulatedSegmenter(accelerator, seg_ms)
    config = RunConfig(features=tuple(FEATURES), profile=DefaultProfile(window=args.window, stride=args.stride))
    kwargs = {"overlap": overlap} if has_engine_choice() else {}
    try:
        with _maybe_profile(profile, f"{'overlapped' if overlap else 'serial'} {depth_ms:g}+{seg_ms:g} ms"):
            start, cpu = time.perf_counter(), time.process_time()
            label_sequence(seq, depth, segmenter, config, out, input_fingerprint="{}", **kwargs)
            wall, cpu = time.perf_counter() - start, time.process_time() - cpu
    finally:
        accelerator.close()
    idle = sum(gap for _, gap in accelerator.gaps)
    return Run(accelerator.busy / wall, wall, cpu, idle, STAGES.line(seq.num_frames))


@contextmanager
def _maybe_profile(enabled: bool, title: str) -> Iterator[None]:
    if not enabled:
        yield
        return
    import cProfile
    import pstats

    prof = cProfile.Profile()
    prof.enable()
    try:
        yield
    finally:
        prof.disable()
        print(f"\n--- profile (calling thread only): {title}")
        pstats.Stats(prof).sort_stats("tottime").print_stats(18)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=120)
    parser.add_argument("--people", type=int, default=40, help="boxes per frame")
    parser.add_argument("--window", type=int, default=8)
    parser.add_argument("--stride", type=int, default=4)
    parser.add_argument("--repeats", type=int, default=2, help="runs per setting (each printed)")
    parser.add_argument("--speeds", default="20+10,10+5", help="depth+segmenter ms per frame, comma-separated")
    parser.add_argument("--stages", action="store_true", help="each engine stage's ms per frame (wall/thread CPU)")
    parser.add_argument("--profile", action="store_true",
                        help="cProfile of the calling thread (all of the serial engine, the write stage of the overlapped one)")
    parser.add_argument("--teacher-features", choices=("float16", "float32"), default="float16",
                        help="dtype of the features the simulated teacher returns (vda on CUDA: float16)")
    parser.add_argument("--one-queue", action="store_true",
                        help="the accelerator runs all kernels in submission order (no turns between streams)")
    args = parser.parse_args()
    speeds = [tuple(float(v) for v in s.split("+")) for s in args.speeds.split(",")]
    engines = (False, True) if has_engine_choice() else (False,)
    with tempfile.TemporaryDirectory() as tmp:
        seq = MotSequence.open(make_sequence(Path(tmp), args.frames, args.people))
        boxes = sum(len(seq.frame_at(i).boxes) for i in range(seq.num_frames)) / seq.num_frames
        print(
            f"sequence: {seq.num_frames} frames {WIDTH}x{HEIGHT}, {boxes:.1f} boxes per frame; window {args.window} "
            f"stride {args.stride}; features {', '.join(FEATURES)} stored as float16 (the teacher returns "
            f"{args.teacher_features}); simulated accelerator (benchmark-only stand-in"
            f"{', one queue' if args.one_queue else ''})"
        )
        print("busy = the accelerator's kernels / wall time. Devices: 'kernels': calls from two threads share it kernel "
              "by kernel (CUDA streams); 'calls': one call at a time (a lock around each call: a teacher that "
              "synchronises at its end); the serial engine is the same on both")
        print(f"{'depth+seg ms':<13} {'run':>3} {'serial':>7} {'overlap kernels':>16} {'overlap calls':>14} "
              f"{'ratio':>6} {'serial s':>9} {'calls s':>8} {'CPU ms/frame':>13} {'idle gaps s':>12} {'load':>5}")
        nan = Run(float("nan"), float("nan"), float("nan"), float("nan"))
        for depth_ms, seg_ms in speeds:
            for repeat in range(args.repeats):
                first = args.profile and repeat == 0
                serial = label_once(seq, Path(tmp) / "out.h5", depth_ms, seg_ms, False, args, first)
                kernels = label_once(seq, Path(tmp) / "out.h5", depth_ms, seg_ms, True, args, first) if len(engines) > 1 else nan
                calls = (label_once(seq, Path(tmp) / "out.h5", depth_ms, seg_ms, True, args, first, whole_calls=True)
                         if len(engines) > 1 else nan)
                per_frame = 1000 / seq.num_frames
                print(
                    f"{f'{depth_ms:g}+{seg_ms:g}':<13} {repeat + 1:>3} {serial.busy:>7.3f} {kernels.busy:>16.3f} "
                    f"{calls.busy:>14.3f} {calls.busy / serial.busy:>6.2f} {serial.wall:>9.2f} {calls.wall:>8.2f} "
                    f"{f'{serial.cpu * per_frame:.0f}/{calls.cpu * per_frame:.0f}':>13} "
                    f"{f'{serial.idle_between:.2f}/{calls.idle_between:.2f}':>12} {os.getloadavg()[0]:>5.1f}",
                    flush=True,
                )
                if args.stages:
                    for label, result in (("serial", serial), ("kernels", kernels), ("calls", calls)):
                        print(f"    {label:<10} ms/frame wall/cpu: {result.stages}")


if __name__ == "__main__":
    main()
