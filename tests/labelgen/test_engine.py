"""The overlapped label engine (labelgen.engine): the same shards as the serial one, failures of
any stage raised in the caller naming the sequence with nothing left behind, bounded memory,
and the work it skips (crop-only depth resize) giving the values of the work it replaces."""

from __future__ import annotations

import signal
import threading
import time
from pathlib import Path

import cv2
import h5py
import numpy as np
import pytest

from labelgen import engine
from labelgen.shard.frames import FrameSink
from labelgen.errors import DataError
from labelgen.labels import crops_are_cheaper, resize_depth_regions, resize_depth_to_image
from labelgen.mot import Sequence
from labelgen.pipeline import DefaultProfile, RunConfig, label_sequence
from labelgen.shard.writer import ShardWriter
from labelgen.windows import Stitcher, plan_label_windows
from teachers import registry
from teachers.base import (
    DepthKind, DepthPrediction, DepthTeacher, FeatureMap, SegmentRequest, WindowInput,
)
from teachers.depth.file import FileDepth
from teachers.segment.simple import EllipseSegmenter

from shard_compare import assert_same_labels, assert_same_shard  # noqa: E402 (tests/labelgen)
from thread_watch import still_running, threads_started  # noqa: E402 (tests/labelgen)


# -- teachers for the tests ----------------------------------------------------------------------


class ShapedDepth(DepthTeacher):
    """Relative disparity at a teacher resolution of its own (like vda's 518-row maps), computed
    from the window's pixels (so a wrong or stale image in a window changes the shard), with a
    feature map; optionally slow, or failing at one window."""

    name = "shaped"
    kind = DepthKind.RELATIVE_DISPARITY
    feature_strides = {"code": 8.0}

    def __init__(self, size=(60, 80), fail_at: int | None = None, delay: float = 0.0, exc: BaseException | None = None):
        super().__init__()
        self.size, self.fail_at, self.delay, self.exc = size, fail_at, delay, exc
        self.calls: list[tuple[int, ...]] = []

    def _predict(self, window: WindowInput, features=()):
        self.calls.append(tuple(window.frames))
        if self.fail_at is not None and len(self.calls) == self.fail_at:
            raise self.exc or RuntimeError("teacher fell over")
        if self.delay:
            time.sleep(self.delay)
        h, w = self.size
        small = np.stack([cv2.resize(im, (w, h), interpolation=cv2.INTER_AREA) for im in window.images])
        k = len(self.calls)
        disparity = (small.astype(np.float32).mean(axis=3) / 255.0 + 0.1) * (1.0 + 0.1 * (k % 3)) + 0.05 * k
        feats = {}
        if "code" in features:
            feats["code"] = FeatureMap(small[:, ::8, ::8, :].transpose(0, 3, 1, 2).astype(np.float32), 8.0)
        return DepthPrediction(disparity.astype(np.float32), self.kind, feats)


class SlowEllipse(EllipseSegmenter):
    """The ellipse stand-in, optionally slow or failing at one call; counts its calls."""

    def __init__(self, delay: float = 0.0, fail_at: int | None = None):
        super().__init__()
        self.delay, self.fail_at, self.calls = delay, fail_at, 0

    def _segment(self, request):
        self.calls += 1
        if self.fail_at is not None and self.calls == self.fail_at:
            raise DataError("segmenter fell over", request.image_path)
        if self.delay:
            time.sleep(self.delay)
        return super()._segment(request)


def make_1080p_sequence(root: Path, frames: int = 10, people: int = 32, seed: int = 0) -> Path:
    """A 1920x1080 MOT sequence (JPEGs, seqinfo.ini, gt.txt) with ``people`` boxes per frame."""
    rng = np.random.default_rng(seed)
    seq = root / "HD-01"
    (seq / "img1").mkdir(parents=True)
    (seq / "gt").mkdir()
    lines = []
    base = cv2.GaussianBlur(rng.integers(0, 255, (1080, 1920, 3), dtype=np.uint8), (0, 0), 3)
    heights = rng.uniform(60, 420, people)
    xs, vx = rng.uniform(0, 1800, people), rng.uniform(-8, 8, people)
    for f in range(1, frames + 1):
        image = np.roll(base, 3 * f, axis=1)
        for k in range(people):
            h = heights[k]
            w, x, y = 0.4 * h, (xs[k] + vx[k] * f) % 1900 - 40, 400 + 0.9 * h - h
            x0, y0, x1, y1 = int(max(x, 0)), int(max(y, 0)), int(min(x + w, 1920)), int(min(y + h, 1080))
            image[y0:y1, x0:x1] = (rng.integers(0, 255, 3) // 2 + image[y0:y1, x0:x1] // 2).astype(np.uint8)
            lines.append(f"{f},{k + 1},{x:.2f},{y:.2f},{w:.2f},{h:.2f},1,1,1.0")
        cv2.imwrite(str(seq / "img1" / f"{f:06d}.jpg"), image, [cv2.IMWRITE_JPEG_QUALITY, 90])
    (seq / "gt" / "gt.txt").write_text("\n".join(lines) + "\n")
    (seq / "seqinfo.ini").write_text(
        f"[Sequence]\nname=HD-01\nimDir=img1\nframeRate=30\nseqLength={frames}\nimWidth=1920\nimHeight=1080\nimExt=.jpg\n"
    )
    return seq


@pytest.fixture(scope="module")
def hd_seq(tmp_path_factory) -> Sequence:
    return Sequence.open(make_1080p_sequence(tmp_path_factory.mktemp("hd")))


@pytest.fixture
def demo_seq(demo_root) -> Sequence:
    return Sequence.open(demo_root / "train" / "DEMO-01")


# -- same shards ---------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "depth, segmenter, extra",
    [
        ("file", "box", {}),
        ("file", "occluder", {"save_depth": True}),  # a segmenter that reads the depth map
        ("groundplane", "ellipse", {"keep_overlaps": True}),
    ],
)
def test_serial_and_overlapped_engines_write_identical_shards_on_the_demo(demo_seq, tmp_path, depth, segmenter, extra):
    windows = {k: extra.pop(k) for k in list(extra) if k == "keep_overlaps"}
    config = RunConfig(depth=depth, segmenter=segmenter, **extra, profile=DefaultProfile(window=4, stride=2, **windows))
    paths = {}
    for overlap in (False, True):
        paths[overlap] = tmp_path / f"{overlap}.h5"
        result = label_sequence(
            demo_seq, registry.build_depth(depth), registry.build_segmenter(segmenter), config, paths[overlap],
            overlap=overlap,
        )
        assert result.frames == demo_seq.num_frames
    assert_same_shard(paths[False], paths[True])


@pytest.mark.parametrize("decode_workers", [0, 2])
def test_serial_and_overlapped_engines_write_identical_shards_on_a_1080p_sequence(hd_seq, tmp_path, decode_workers):
    config = RunConfig(features=("code",), save_depth=True, profile=DefaultProfile(window=4, stride=3))
    paths = {}
    for overlap in (False, True):
        paths[overlap] = tmp_path / f"{overlap}.h5"
        label_sequence(hd_seq, ShapedDepth(), SlowEllipse(), config, paths[overlap], overlap=overlap,
                       decode_workers=decode_workers)
    assert_same_shard(paths[False], paths[True])
    with h5py.File(paths[True]) as f:
        assert f["instances/depth"].shape[0] == sum(len(hd_seq.frame_at(i).boxes) for i in range(hd_seq.num_frames))
        assert f["instances/depth"].shape[0] >= 30 * hd_seq.num_frames
        assert len(f.attrs["window_scale"]) == len(plan_label_windows(hd_seq.num_frames, 4, 3))


# -- labels on the device ------------------------------------------------------------------------


class TensorDepth(ShapedDepth):
    """ShapedDepth that, asked to keep its outputs on its device, returns CPU tensors (as a CUDA
    teacher returns device tensors)."""

    def _predict_on_device(self, window, features=()):
        import torch

        host = self._predict(window, features)
        kept = {name: FeatureMap(torch.from_numpy(f.data), f.stride) for name, f in host.features.items()}
        return DepthPrediction(torch.from_numpy(host.depth), host.kind, kept)


class TensorEllipse(SlowEllipse):
    """The ellipse stand-in whose masks, kept on the device, are bool CPU tensors."""

    def _segment_many_on_device(self, requests):
        import torch

        out = self._segment_many(requests)
        for masks in out:
            masks.masks = [torch.from_numpy(np.ascontiguousarray(m)) for m in masks.masks]
        return out


def test_labels_on_the_device_equal_the_host_labels_with_tensor_outputs(hd_seq, tmp_path):
    pytest.importorskip("torch")
    paths = {}
    for labels_on in ("host", "device"):
        config = RunConfig(features=("code",), save_depth=True, profile=DefaultProfile(window=4, stride=3, labels_on=labels_on))
        paths[labels_on] = tmp_path / f"{labels_on}.h5"
        depth, segmenter = TensorDepth(), TensorEllipse()
        calls = []
        depth._predict_on_device = lambda w, f, real=depth._predict_on_device: calls.append("depth") or real(w, f)
        segmenter._segment_many_on_device = (
            lambda r, real=segmenter._segment_many_on_device: calls.append("masks") or real(r)
        )
        label_sequence(hd_seq, depth, segmenter, config, paths[labels_on])
        windows = len(plan_label_windows(hd_seq.num_frames, 4, 3))
        assert calls.count("depth") == (windows if labels_on == "device" else 0)
        assert calls.count("masks") == (windows if labels_on == "device" else 0)  # a window's frames at once
    assert_same_labels(paths["host"], paths["device"])


@pytest.mark.parametrize("depth, segmenter", [("file", "occluder"), ("groundplane", "box")])
@pytest.mark.parametrize("overlap", [False, True])
def test_labels_on_the_device_equal_the_host_labels_with_host_teachers(demo_seq, tmp_path, depth, segmenter, overlap):
    pytest.importorskip("torch")
    paths = {}
    for labels_on in ("host", "device"):  # the stand-ins return host arrays: uploaded for the labels
        config = RunConfig(depth=depth, segmenter=segmenter, save_depth=True,
                           profile=DefaultProfile(window=4, stride=2, labels_on=labels_on))
        paths[labels_on] = tmp_path / f"{labels_on}.h5"
        label_sequence(
            demo_seq, registry.build_depth(depth), registry.build_segmenter(segmenter), config, paths[labels_on],
            overlap=overlap,
        )
    assert_same_labels(paths["host"], paths["device"])
    for labels_on, recorded in (("host", "host"), ("device", "cpu")):  # the device of a CPU teacher
        with h5py.File(paths[labels_on]) as f:
            assert f.attrs["label_device"] == recorded


def test_device_labels_that_disagree_with_numpy_stop_the_run(demo_seq, tmp_path, monkeypatch):
    pytest.importorskip("torch")
    from dataclasses import replace

    import labelgen.labels_torch as labels_torch
    from labelgen.errors import ConfigError

    real = labels_torch.compute_labels_torch
    calls = []

    def off_by_a_bit(*args, **kwargs):  # as a device with a broken kernel would compute
        labels = real(*args, **kwargs)
        calls.append(1)
        return replace(labels, depth=(labels.depth * np.float32(1.001)).astype(np.float32))

    monkeypatch.setattr(labels_torch, "compute_labels_torch", off_by_a_bit)
    config = RunConfig(depth="file", segmenter="box", profile=DefaultProfile(window=4, stride=2, labels_on="device"))
    out = tmp_path / "out.h5"
    with pytest.raises(ConfigError, match=r"labels computed on cpu differ from numpy's on the same depth and masks "
                                          r"\(sequence DEMO-01, frame 1\): depth: up to 1\.0e-03 relative "
                                          r"\(allowed 1e-05\); rerun with --labels-on host"):
        label_sequence(demo_seq, registry.build_depth("file"), registry.build_segmenter("box"), config, out)
    assert calls == [1] and not out.exists()  # checked on the first frame, nothing written
    monkeypatch.setattr(labels_torch, "compute_labels_torch", lambda *a, **k: calls.append(1) or real(*a, **k))
    label_sequence(demo_seq, registry.build_depth("file"), registry.build_segmenter("box"), config, out)
    assert out.exists() and len(calls) == 1 + demo_seq.num_frames


def test_where_labels_are_computed():
    from labelgen.errors import ConfigError
    from labelgen.pipeline import label_device

    assert label_device("auto", "cpu") is None and label_device("auto", "cuda") == "cuda"
    assert label_device("auto", "cuda:1") == "cuda:1" and label_device("host", "cuda") is None
    assert label_device("device", "cpu") == "cpu"
    with pytest.raises(ConfigError, match="unknown --labels-on 'gpu'; choose from auto, host, device"):
        label_device("gpu", "cpu")


class CheckingDepth(FileDepth):
    """File depth that checks every image of every window against a fresh decode of its file:
    frames copied from the previous window, decoded ahead, or repeated to pad."""

    def _predict(self, window, features=()):
        for image, path in zip(window.images, window.image_paths):
            expected = cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2RGB)
            np.testing.assert_array_equal(image, expected, err_msg=str(path))
        return super()._predict(window, features)


@pytest.mark.parametrize("overlap", [False, True])
@pytest.mark.parametrize("padded", [False, True])
def test_every_window_holds_its_own_frames(demo_seq, tmp_path, overlap, padded):
    class Teacher(CheckingDepth):
        aligns_windows = padded
        required_window = (4, 3) if padded else None  # pad: windows [6..9] then [9, 9, 9, 9]

    teacher = Teacher(**registry.resolve("depth", "file")[1])
    calls = []
    original = teacher.predict
    teacher.predict = lambda window, features=(): calls.append(tuple(window.frames)) or original(window, features)
    label_sequence(demo_seq, teacher, registry.build_segmenter("box"), RunConfig(profile=DefaultProfile(window=4, stride=3)), tmp_path / "s.h5",
                   overlap=overlap)
    if padded:
        assert calls[-1] == (10, 10, 10, 10)
    assert len(calls) == len(plan_label_windows(10, 4, 3, "pad" if padded else "cover"))


# -- failures ------------------------------------------------------------------------------------


def _fail_writer_at(monkeypatch, frame_number: int) -> None:
    original = ShardWriter.add_frame

    def add_frame(self, frame, *args, **kwargs):
        if frame == frame_number:
            raise OSError("the writer fell over")
        return original(self, frame, *args, **kwargs)

    monkeypatch.setattr(ShardWriter, "add_frame", add_frame)


@pytest.mark.parametrize("overlap", [False, True])
@pytest.mark.parametrize("stage", ["decode", "teacher", "stitch", "segment", "label", "write"])
def test_a_failing_stage_is_raised_naming_the_sequence_and_leaves_no_shard_and_no_thread(
    hd_seq, tmp_path, monkeypatch, stage, overlap
):
    depth, segmenter = ShapedDepth(), SlowEllipse()
    expected: tuple[type[BaseException], str]
    if stage == "decode":
        from labelgen.mot.sequence import Frame

        load = Frame.load_image

        def corrupt(frame, out=None):
            if frame.frame == 7:
                raise DataError("corrupt JPEG", frame.image_path)
            return load(frame, out)

        monkeypatch.setattr(Frame, "load_image", corrupt)
        expected = (DataError, "000007.jpg: corrupt JPEG")
    elif stage == "stitch":  # a teacher that returns too few maps for its window, at its 3rd call
        real_predict = depth.predict

        def short(window, features=()):
            out = real_predict(window, features)
            return DepthPrediction(out.depth[:-1], out.kind) if len(depth.calls) == 3 else out

        depth.predict = short
        expected = (ValueError, "returned 3 maps for a window of 4")
    elif stage == "teacher":
        depth.fail_at, expected = 3, (RuntimeError, "teacher fell over")
    elif stage == "segment":
        segmenter.fail_at, expected = 4, (DataError, "segmenter fell over")
    elif stage == "label":
        calls = []

        def failing(*args, **kwargs):
            calls.append(1)
            if len(calls) == 5:
                raise ValueError("labels fell over")
            return real(*args, **kwargs)

        real = engine.compute_labels
        monkeypatch.setattr(engine, "compute_labels", failing)
        expected = (ValueError, "labels fell over")
    else:
        _fail_writer_at(monkeypatch, 6)
        expected = (OSError, "the writer fell over")
    out = tmp_path / "out"
    with threads_started() as started, pytest.raises(expected[0], match=expected[1]) as info:
        label_sequence(hd_seq, depth, segmenter, RunConfig(profile=DefaultProfile(window=4, stride=2)), out / "HD-01.h5", overlap=overlap)
    assert f"labelgen: sequence HD-01 failed in the {stage} stage" in info.value.__notes__
    assert list(out.iterdir()) == []  # no shard, no temp file
    # the threads it started (other tests' leftover threads do not count) are joined, not left to end
    assert still_running(started) == [], [t.name for t in started]
    if overlap:  # (the watch sees them: the stages' threads)
        assert {f"labelgen-{name}" for name in ("decode", "teacher", "stitch", "segment", "label")} <= {t.name for t in started}


def test_a_failure_stops_the_other_stages_promptly(hd_seq, tmp_path):
    depth = ShapedDepth(fail_at=2)
    segmenter = SlowEllipse(delay=0.02)
    started = time.perf_counter()
    with pytest.raises(RuntimeError):
        label_sequence(hd_seq, depth, segmenter, RunConfig(profile=DefaultProfile(window=4, stride=1)), tmp_path / "x.h5")
    assert time.perf_counter() - started < 5
    assert len(depth.calls) == 2  # the teacher stopped at its failure
    assert segmenter.calls <= 4  # the first window's final frames at most, not the sequence's


@pytest.mark.parametrize("where", ["teacher", "caller"])
def test_keyboard_interrupt_aborts_cleanly(hd_seq, tmp_path, where):
    out = tmp_path / "out"
    out.mkdir()
    depth = ShapedDepth()
    frames = []
    if where == "teacher":  # Ctrl-C while a worker thread runs: the main thread gets SIGINT
        main = threading.main_thread().ident

        def interrupt(window, features=()):
            if len(depth.calls) == 2:
                signal.pthread_kill(main, signal.SIGINT)
                time.sleep(0.5)
            return ShapedDepth.predict(depth, window, features)

        depth.predict = interrupt
        on_frame = None
    else:
        def on_frame():
            frames.append(1)
            if len(frames) == 3:
                raise KeyboardInterrupt

    with threads_started() as started, pytest.raises(KeyboardInterrupt):
        label_sequence(hd_seq, depth, SlowEllipse(), RunConfig(profile=DefaultProfile(window=4, stride=2)), out / "HD-01.h5", on_frame=on_frame)
    assert list(out.iterdir()) == []
    # the threads it started (other tests' leftover threads do not count) are joined, not left to end
    assert any(t.name.startswith("labelgen-") for t in started), [t.name for t in started]
    assert still_running(started) == [], [t.name for t in started]


# -- bounded memory ------------------------------------------------------------------------------


def test_no_more_than_max_windows_are_in_flight(hd_seq, tmp_path):
    """A fast teacher and a slow segmenter: the teacher runs ahead, but by at most max_windows."""
    windows = plan_label_windows(hd_seq.num_frames, 3, 1)
    segmented: list[int] = []
    ahead: list[tuple[int, int]] = []  # (window number, frames segmented when it reached the teacher)

    class Teacher(ShapedDepth):
        def _predict(self, window, features=()):
            ahead.append((len(self.calls), len(segmented)))
            return super()._predict(window, features)

    class Seg(SlowEllipse):
        def _segment(self, request):
            out = super()._segment(request)
            segmented.append(1)
            return out

    depth, seg = Teacher(), Seg(delay=0.03)
    job = engine.Job(hd_seq, depth, seg, windows, Stitcher(depth.kind))
    max_windows = 3
    with ShardWriter(tmp_path / "x.h5", hd_seq.num_frames) as writer:
        totals = engine.run(job, FrameSink(writer, hd_seq), overlap=True, max_windows=max_windows)
    assert totals.peak_windows == max_windows  # reached, never passed
    for number, done in ahead:
        if number >= max_windows:  # its array came back only after window number - max_windows was segmented
            assert done >= windows[number - max_windows].finalizes_before, (number, done)
    assert any(done < windows[number - 1].finalizes_before for number, done in ahead if number >= 1), ahead


# -- the work skipped ----------------------------------------------------------------------------


@pytest.mark.parametrize(
    "source, target",
    [((518, 924), (1080, 1920)), ((60, 80), (1080, 1920)), ((120, 160), (480, 640)), ((100, 100), (37, 250)),
     ((5, 7), (13, 11)), ((518, 924), (518, 924))],
)
def test_depth_resized_in_the_boxes_only_equals_the_full_resize_cropped(source, target):
    rng = np.random.default_rng(sum(source) + sum(target))
    depth = rng.uniform(0.5, 80.0, source).astype(np.float32)
    height, width = target
    x0 = rng.integers(0, width, 60)
    y0 = rng.integers(0, height, 60)
    regions = np.stack([x0, y0, rng.integers(x0 + 1, width + 1), rng.integers(y0 + 1, height + 1)], 1)
    edges = [[0, 0, width, height], [0, 0, 1, 1], [width - 1, height - 1, width, height], [0, height - 3, width, height]]
    regions = np.concatenate([regions, edges]).astype(np.int32)
    full = resize_depth_to_image(depth, width, height)
    crops = resize_depth_regions(depth, width, height, regions, crops=True)
    assert crops.shape == (height, width) and crops.dtype == np.float32
    for x0, y0, x1, y1 in regions.tolist():
        np.testing.assert_allclose(crops[y0:y1, x0:x1], full[y0:y1, x0:x1], rtol=1e-5, atol=1e-5 * 80.0)


def test_the_full_resize_is_skipped_when_crops_are_cheaper(monkeypatch):
    depth = np.random.default_rng(0).uniform(1, 2, (518, 924)).astype(np.float32)
    few = np.array([[100, 200, 160, 380], [900, 300, 990, 520]], np.int32)
    many = np.tile(few, (40, 1))
    assert crops_are_cheaper(few, 1920, 1080) and not crops_are_cheaper(many, 1920, 1080)
    import labelgen.labels as labels

    calls = []
    monkeypatch.setattr(labels.cv2, "resize", lambda *a, **k: calls.append(1) or np.zeros((1080, 1920), np.float32))
    resize_depth_regions(depth, 1920, 1080, few)
    assert calls == []
    resize_depth_regions(depth, 1920, 1080, many)
    assert calls == [1]


def test_labels_from_the_boxes_only_equal_labels_from_the_full_map(hd_seq):
    from labelgen.labels import compute_labels

    depth = ShapedDepth(size=(518, 924))
    frame = hd_seq.frame_at(2)
    image = frame.load_image()
    disparity = depth.predict(WindowInput(image[None], [frame.image_path], [frame.frame], hd_seq.path)).depth[0]
    regions = frame.boxes.regions(1920, 1080)
    masks = SlowEllipse().segment(
        SegmentRequest(image, frame.boxes.xywh, regions, frame.boxes.track_id, frame.image_path, hd_seq.path)
    )
    full = compute_labels(resize_depth_to_image(disparity, 1920, 1080), depth.kind, regions, masks, frame.boxes.clipped)
    crops = compute_labels(
        resize_depth_regions(disparity, 1920, 1080, regions, crops=True), depth.kind, regions, masks, frame.boxes.clipped
    )
    assert len(regions) >= 30
    for name in ("depth", "depth_median", "quantiles"):
        np.testing.assert_allclose(getattr(crops, name), getattr(full, name), rtol=1e-5, err_msg=name)
    np.testing.assert_array_equal(crops.mask_pixels, full.mask_pixels)
    np.testing.assert_array_equal(crops.flags, full.flags)


def test_the_frame_ring_holds_every_window_and_never_overwrites_one_in_flight():
    """Every plan of small windows: filled as planned, each window's view holds its frames,
    and no window writes over a window that may still be in flight (not yet segmented)."""
    for n in range(1, 21):
        for t in range(1, 8):
            for s in range(1, t + 1):
                for policy in ("cover", "pad"):
                    windows = plan_label_windows(n, t, s, policy)
                    for max_windows in (2, 3, 5):
                        ring = engine.FrameRing(windows, (1,), max_windows)
                        assert ring.frames.shape[0] <= 2 * t + (max_windows - 1) * s + t * len(windows)
                        ring.frames[:] = 255
                        for k, window in enumerate(windows):
                            place = ring.placements[k]
                            assert max(0, k - max_windows + 1) <= place.need <= k
                            written = {p for p, _ in place.loads} | {p for p, _ in place.copies}
                            for j in range(place.need, k):
                                first = ring.placements[j].begin
                                assert not written & set(range(first, first + len(windows[j].indices))), (n, t, s, k, j)
                            for position, index in place.loads:
                                ring.frames[position] = index
                            for position, source in place.copies:
                                ring.frames[position] = ring.frames[source]
                            assert list(ring.view(window)[:, 0]) == list(window.indices), (n, t, s, policy, k)
                        if len(windows) > 1 and s < t:  # consecutive windows share frames: decoded once
                            loads = sum(len(p.loads) for p in ring.placements)
                            assert loads == n
