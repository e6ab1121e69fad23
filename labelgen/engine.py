"""The default profile's label engine: the teacher works on window k+1 while window k is
stitched, segmented, labelled and written.

Six stages joined in order (decode -> teacher -> stitch -> segment -> label -> write), overlapped
in threads joined by bounded queues or run one after another (``overlap=False``, the reference);
labels on the host or on the teacher's device (``Job.label_device``); a failure anywhere stops
every stage and is raised here naming the sequence and the stage. The design, stage by stage:
docs/engine.md.
"""

from __future__ import annotations

import queue
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Iterator

import numpy as np

from labelgen.errors import ConfigError
from labelgen.labels import (
    InstanceLabels, compute_labels, norm_sample, resize_depth_regions,
    resize_depth_to_image,
)
from labelgen.mot import Sequence
from labelgen.mot.sequence import Frame
from labelgen.ring import POLL, FrameRing, _Stopped
from labelgen.windows import FinalFrame, Stitcher, Window
from teachers.base import DepthPrediction, DepthTeacher, MaskSet, SegmentRequest, Segmenter, WindowInput
from teachers.checks import is_tensor
from teachers.transfer import host_arrays

#: Decoded windows queued for the teacher: slack for when decoding is slowed down for a while.
DECODED_QUEUE = 2
#: Windows in flight when overlapped: one being decoded, DECODED_QUEUE waiting, one at the
#: teacher, one being segmented.
MAX_WINDOWS = DECODED_QUEUE + 3
#: Frames queued between segment and label, and between label and write.
FRAME_QUEUE = 8


@dataclass
class Job:
    """What the engine needs to label one sequence."""

    seq: Sequence
    depth_teacher: DepthTeacher
    segmenter: Segmenter
    windows: list[Window]
    stitcher: Stitcher
    features: tuple[str, ...] = ()  # feature maps to store, by name
    feature_strides: dict[str, float] = field(default_factory=dict)
    save_depth: bool = False
    keep_overlaps: bool = False
    # A torch device ("cuda:0", "cpu") on which the depth and masks stay and the labels are
    # computed (labelgen.labels_torch); None: numpy on the host.
    label_device: str | None = None


@dataclass
class Totals:
    """Where the time went (``labelgen`` prints none of it; ``benchmarks/bench_overlap.py`` does)."""

    peak_windows: int = 0  # the most windows in flight at once (decoded, not yet segmented)
    # Per stage: seconds spent in the stage's function, wall clock and its thread's CPU; the
    # "(starved)" and "(blocked)" entries are its waits on its input and output queues, and
    # "decode (ring full)" the decode stage's wait for room, which is also part of "decode".
    stage_seconds: dict[str, float] = field(default_factory=dict)
    stage_cpu: dict[str, float] = field(default_factory=dict)
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    @contextmanager
    def clock(self, stage: str) -> Iterator[None]:
        """Add the time spent in the block to ``stage``'s."""
        wall, cpu = time.perf_counter(), time.thread_time()
        try:
            yield
        finally:
            wall, cpu = time.perf_counter() - wall, time.thread_time() - cpu
            with self._lock:
                self.stage_seconds[stage] = self.stage_seconds.get(stage, 0.0) + wall
                self.stage_cpu[stage] = self.stage_cpu.get(stage, 0.0) + cpu

    def timed(self, stage: str, outputs: Iterable[Any]) -> Iterator[Any]:
        """``outputs`` (a stage's), the time spent producing them added to ``stage``'s."""
        outputs = iter(outputs)
        while True:
            with self.clock(stage):
                try:
                    result = next(outputs)
                except StopIteration:
                    return
            yield result


# -- what passes between the stages --------------------------------------------------------------


@dataclass
class _Decoded:
    window: Window
    images: np.ndarray  # (T, H, W, 3) uint8, a view of the ring
    slots: dict[int, int]  # frame index -> its (first) slot in the window


@dataclass
class _Predicted:
    decoded: _Decoded
    prediction: DepthPrediction


@dataclass
class _Stitched:
    frame: Frame
    final: FinalFrame
    request: SegmentRequest  # its image is a view of the ring
    full_depth: np.ndarray | None  # the depth on the image grid (host), when the segmenter needs it


@dataclass
class _StitchedWindow:
    window: Window
    frames: list[_Stitched]  # the frames the window finalised, in order


@dataclass
class _Segmented:
    frame: Frame
    final: FinalFrame
    regions: np.ndarray
    masks: MaskSet
    full_depth: np.ndarray | None  # the depth on the image grid (host), when the segmenter needed it


@dataclass
class _Labelled:
    segmented: _Segmented
    labels: InstanceLabels
    sample: np.ndarray
    depth: np.ndarray | None  # the final depth to store (host), with save_depth
    features: dict[str, np.ndarray]  # the feature maps to store (host)


# -- the stages ----------------------------------------------------------------------------------


class _Stages:
    """The six stage functions of one sequence; each takes one item and yields its outputs."""

    def __init__(self, job: Job, ring: FrameRing, sink: Any, decode_pool: ThreadPoolExecutor | None) -> None:
        self.job, self.ring, self.sink, self.decode_pool = job, ring, sink, decode_pool
        self.width, self.height = job.seq.size
        self.kind = job.depth_teacher.kind
        self.on_device = job.label_device is not None
        self.keep = {"keep_on_device": True} if self.on_device else {}  # added to the teachers' calls
        self.verified = False  # the device labels were checked against numpy's (first frame with boxes)
        self.totals = Totals()

    # decode: Window -> _Decoded
    def decode(self, window: Window) -> Iterator[_Decoded]:
        ring = self.ring
        placement = ring.placements[window.number]
        with self.totals.clock("decode (ring full)"):
            ring.wait_for_room(window)
        if self.decode_pool is not None and len(placement.loads) > 1:
            for future in [self.decode_pool.submit(self._load, *load) for load in placement.loads]:
                future.result()  # a decoding error is raised here
        else:
            for load in placement.loads:
                self._load(*load)
        for position, source in placement.copies:
            np.copyto(ring.frames[position], ring.frames[source])
        slots: dict[int, int] = {}
        for slot, index in enumerate(window.indices):
            slots.setdefault(index, slot)
        yield _Decoded(window, ring.view(window), slots)

    def _load(self, position: int, index: int) -> None:
        with self.totals.clock("decode images"):  # in the decode threads
            target = self.ring.frames[position]
            image = self.job.seq.frame_at(index).load_image(out=target)
            if image is not target:
                np.copyto(target, image)

    # teacher: _Decoded -> _Predicted
    def teacher(self, decoded: _Decoded) -> Iterator[_Predicted]:
        job, window = self.job, decoded.window
        frames = [job.seq.frame_at(i) for i in window.indices]
        prediction = job.depth_teacher.predict(
            WindowInput(decoded.images, [f.image_path for f in frames], [f.frame for f in frames], job.seq.path),
            job.features, **self.keep,
        )  # checked against the teacher's contract (frames, kind, features) by DepthTeacher.predict
        yield _Predicted(decoded, prediction)

    # stitch: _Predicted -> _StitchedWindow (the frames it finalised)
    def stitch(self, predicted: _Predicted) -> Iterator[_StitchedWindow]:
        job, decoded = self.job, predicted.decoded
        finals = list(job.stitcher.add(decoded.window, predicted.prediction))
        if not finals:  # plan_label_windows finalises at least the frames from one start to the next
            raise RuntimeError(f"window {decoded.window.number} finalised no frame")
        stitched = []
        for final in finals:
            if final.index not in decoded.slots:  # and each in the last window that has it
                raise RuntimeError(f"frame {final.index} was finalised after window {decoded.window.number}, which lacks it")
            frame = job.seq.frame_at(final.index)
            boxes = frame.boxes
            regions = boxes.regions(self.width, self.height)
            full = None
            if job.segmenter.uses_depth:  # (a host segmenter: the CPU stand-ins)
                full = resize_depth_to_image(host_arrays([final.depth])[0], self.width, self.height)
            request = SegmentRequest(
                image=decoded.images[decoded.slots[final.index]],
                boxes=boxes.xywh,
                regions=regions,
                track_ids=boxes.track_id,
                image_path=frame.image_path,
                sequence_dir=job.seq.path,
                depth=full,
                depth_kind=self.kind,
            )
            stitched.append(_Stitched(frame, final, request, full))
        yield _StitchedWindow(decoded.window, stitched)

    # segment: _StitchedWindow -> _Segmented per frame (only the segmenter's call, so that on an
    # accelerator one call follows the other with next to no gap)
    def segment(self, stitched: _StitchedWindow) -> Iterator[_Segmented]:
        asked = [item.request for item in stitched.frames if len(item.request)]
        # checked against the requests by Segmenter.segment_many
        found = iter(self.job.segmenter.segment_many(asked, **self.keep) if asked else [])
        self.ring.segmented(stitched.window)  # its images are no longer needed
        for item in stitched.frames:
            masks = next(found) if len(item.request) else MaskSet([], np.zeros(0, bool))
            yield _Segmented(item.frame, item.final, item.request.regions, masks, item.full_depth)

    # label: _Segmented -> _Labelled
    def label(self, segmented: _Segmented) -> Iterator[_Labelled]:
        if self.on_device:
            yield self._label_on_device(segmented)
            return
        final, regions = segmented.final, segmented.regions
        depth = segmented.full_depth
        if depth is None:
            depth = resize_depth_regions(final.depth, self.width, self.height, regions)
        labels = compute_labels(
            depth, self.kind, regions, segmented.masks, segmented.frame.boxes.clipped, self.job.keep_overlaps
        )
        yield _Labelled(
            segmented, labels, norm_sample(final.depth, self.kind), final.depth if self.job.save_depth else None,
            {name: final.features[name] for name in self.job.features},
        )

    def _label_on_device(self, segmented: _Segmented) -> _Labelled:
        """The label stage with the depth and masks on ``label_device``; only the labels, the
        normalisation sample, the features and the depth to store come back."""
        from labelgen.labels_torch import compute_labels_torch, norm_sample_torch, resize_depth_torch
        from teachers.transfer import to_device

        job, final, device = self.job, segmented.final, self.job.label_device
        depth = final.depth if is_tensor(final.depth) else to_device(final.depth, device)
        full = segmented.full_depth
        if full is None:
            full = resize_depth_torch(depth, self.width, self.height)
        labels = compute_labels_torch(
            full, self.kind, segmented.regions, segmented.masks, segmented.frame.boxes.clipped, job.keep_overlaps,
            device=device,
        )
        if not self.verified and len(segmented.regions):
            self._verify_on_host(full, segmented, labels)
        sample = norm_sample_torch(depth, self.kind)
        stored = {f"feature:{name}": final.features[name] for name in job.features}
        if job.save_depth:
            stored["depth"] = final.depth
        host = dict(zip(stored, host_arrays(list(stored.values()))))  # one copy back
        return _Labelled(
            segmented, labels, sample, host.get("depth"), {name: host[f"feature:{name}"] for name in job.features},
        )

    def _verify_on_host(self, full: Any, segmented: _Segmented, labels: InstanceLabels) -> None:
        """A ConfigError unless ``labels`` equal numpy's on the same depth and masks (to 1e-5)."""
        from labelgen.labels_torch import labels_disagreement

        full, *masks = host_arrays([full, *segmented.masks.masks])  # one copy back
        want = compute_labels(
            full, self.kind, segmented.regions, MaskSet(masks, segmented.masks.fallback), segmented.frame.boxes.clipped,
            self.job.keep_overlaps,
        )
        problem = labels_disagreement(labels, want)
        if problem is not None:
            raise ConfigError(
                f"labels computed on {self.job.label_device} differ from numpy's on the same depth and masks "
                f"(sequence {self.job.seq.name}, frame {segmented.frame.frame}): {problem}; "
                "rerun with --labels-on host, and please report this device"
            )
        self.verified = True

    # write: _Labelled -> the shard (in the calling thread)
    def write(self, labelled: _Labelled) -> None:
        job = self.job
        self.sink.add_frame(
            labelled.segmented.frame, labelled.labels, labelled.sample, depth=labelled.depth,
            features={name: (labelled.features[name], job.feature_strides[name]) for name in job.features},
        )


# -- running them --------------------------------------------------------------------------------


def run(job: Job, sink: Any, *, overlap: bool = True, decode_workers: int = 2, max_windows: int = MAX_WINDOWS) -> Totals:
    """Label every window of ``job`` into ``sink`` (a :class:`labelgen.shard.frames.FrameSink`,
    frames added in order; the caller finishes the shard). ``overlap`` runs the stages side by side (see the module
    docstring), else one after another in this thread; ``decode_workers`` threads decode each
    window's new frames when overlapped (0: the decode stage's own thread). An exception of any
    stage is raised here, with a note naming the sequence and the stage."""
    width, height = job.seq.size
    frame_shape = (height, width, 3)
    if not overlap:
        return _serial(_Stages(job, FrameRing(job.windows, frame_shape, 2), sink, None))
    return _Overlapped(job, sink, decode_workers, max_windows, frame_shape).run()


def _serial(stages: _Stages) -> Totals:
    """Each item through every later stage before the next item: one thread, nothing overlaps."""
    steps = [
        ("decode", stages.decode), ("teacher", stages.teacher), ("stitch", stages.stitch), ("segment", stages.segment),
        ("label", stages.label),
    ]
    seq, totals = stages.job.seq, stages.totals

    def flow(level: int, item: Any) -> None:
        if level == len(steps):
            try:
                with totals.clock("write"):
                    stages.write(item)
            except Exception as exc:
                _name(exc, seq, "write")
                raise
            return
        name, work = steps[level]
        outputs = totals.timed(name, work(item))
        while True:
            try:
                result = next(outputs)
            except StopIteration:
                return
            except Exception as exc:
                _name(exc, seq, name)
                raise
            flow(level + 1, result)

    for window in stages.job.windows:
        flow(0, window)
    stages.totals.peak_windows = stages.ring.peak
    return stages.totals


def _name(exc: BaseException, seq: Sequence, stage: str) -> None:
    """Say which sequence and stage ``exc`` came from (a note, shown with its traceback)."""
    if isinstance(exc, Exception):
        exc.add_note(f"labelgen: sequence {seq.name} failed in the {stage} stage")


class _Overlapped:
    """The stages in threads joined by bounded queues; the write stage in the calling thread."""

    def __init__(self, job: Job, sink: Any, decode_workers: int, max_windows: int, frame_shape: tuple[int, ...]) -> None:
        self.job = job
        self.stop = threading.Event()
        self._failure: tuple[str, BaseException] | None = None
        self._lock = threading.Lock()
        self._pool = ThreadPoolExecutor(decode_workers, thread_name_prefix="labelgen-decode") if decode_workers > 0 else None
        self.stages = _Stages(job, FrameRing(job.windows, frame_shape, max_windows, self.stop), sink, self._pool)

    def run(self) -> Totals:
        s = self.stages
        links = [queue.Queue(DECODED_QUEUE), queue.Queue(1), queue.Queue(1), queue.Queue(FRAME_QUEUE),
                 queue.Queue(FRAME_QUEUE)]
        plan = [
            ("decode", s.decode, self.job.windows, links[0]),
            ("teacher", s.teacher, links[0], links[1]),
            ("stitch", s.stitch, links[1], links[2]),
            ("segment", s.segment, links[2], links[3]),
            ("label", s.label, links[3], links[4]),
        ]
        threads = [
            threading.Thread(target=self._stage, args=step, name=f"labelgen-{step[0]}", daemon=True) for step in plan
        ]
        try:
            for thread in threads:
                thread.start()
            try:
                for item in self._items(links[-1], "write"):
                    with s.totals.clock("write"):
                        s.write(item)
            except _Stopped:
                pass
            except Exception as exc:
                _name(exc, self.job.seq, "write")
                raise
        finally:
            self.stop.set()  # a no-op when every stage is done; otherwise they leave now
            for thread in threads:
                if thread.is_alive():
                    thread.join()
            if self._pool is not None:
                self._pool.shutdown(wait=True, cancel_futures=True)
        if self._failure is not None:
            stage, exc = self._failure
            _name(exc, self.job.seq, stage)
            raise exc
        s.totals.peak_windows = s.ring.peak
        return s.totals

    def _stage(self, name: str, work: Callable[[Any], Iterable[Any]], inbox: Any, outbox: queue.Queue) -> None:
        try:
            for item in self._items(inbox, name):
                for result in self.stages.totals.timed(name, work(item)):
                    self._put(outbox, result, name)
            self._put(outbox, _END, name)
        except _Stopped:
            pass
        except BaseException as exc:  # noqa: BLE001 - handed to the calling thread, raised there
            with self._lock:
                if self._failure is None:
                    self._failure = (name, exc)
            self.stop.set()

    def _items(self, inbox: Any, stage: str) -> Iterator[Any]:
        """The items of a queue up to its end marker, or of a list; :class:`_Stopped` once the
        stop flag is set. The time spent waiting for them counts as ``stage``'s "(starved)"."""
        if not isinstance(inbox, queue.Queue):
            for item in inbox:
                if self.stop.is_set():
                    raise _Stopped
                yield item
            return
        while True:
            with self.stages.totals.clock(f"{stage} (starved)"):
                item = self._get(inbox)
            if item is _END:
                return
            if self.stop.is_set():
                raise _Stopped
            yield item

    def _get(self, inbox: queue.Queue) -> Any:
        while True:
            try:
                return inbox.get(timeout=POLL)
            except queue.Empty:
                if self.stop.is_set():
                    raise _Stopped from None

    def _put(self, outbox: queue.Queue, item: Any, stage: str) -> None:
        """Hand ``item`` on; the time waiting for room counts as ``stage``'s "(blocked)"."""
        with self.stages.totals.clock(f"{stage} (blocked)"):
            while True:
                if self.stop.is_set():
                    raise _Stopped
                try:
                    outbox.put(item, timeout=POLL)
                    return
                except queue.Full:
                    continue


_END = object()  # the end of a stage's items
