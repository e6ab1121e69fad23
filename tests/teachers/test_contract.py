"""The declarative teacher contract: ``DepthTeacher.resolve`` without building a teacher, and the
checks the base class makes around every adapter call (before and after ``_predict``/``_segment``)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from teachers.base import (
    DepthContract,
    DepthKind,
    DepthPrediction,
    DepthTeacher,
    FeatureMap,
    MaskSet,
    SegmentRequest,
    Segmenter,
    SequenceInfo,
    TrainerClip,
    WindowInput,
)
from teachers.depth.file import FileDepth
from teachers.depth.groundplane import GroundPlaneDepth
from teachers.depth.hf_depth import HfDepthTeacher
from teachers.depth.vda.adapter import VideoDepthAnythingTeacher
from teachers.errors import ConfigError
from teachers.segment.simple import BoxSegmenter

REPO = Path(__file__).resolve().parents[2]


def _options(cls: type, **given: str) -> dict:
    """Options as the registry hands them to resolve (typed and defaulted, required ones may be unset)."""
    return cls.check_options(given, require=False)


# --- resolve(): the contract for given options, nothing built ---


def test_vda_contract_follows_metric_and_mode() -> None:
    engine = VideoDepthAnythingTeacher.resolve(_options(VideoDepthAnythingTeacher))
    assert engine.kind is DepthKind.RELATIVE_DISPARITY
    assert not engine.aligns_windows and engine.required_window is None and engine.max_window == 32
    assert engine.features == {"layer_1": 3.5, "layer_2": 7.0, "layer_3": 14.0, "layer_4": 28.0}
    official = VideoDepthAnythingTeacher.resolve(_options(VideoDepthAnythingTeacher, metric="true", mode="official"))
    assert official.kind is DepthKind.METRIC
    assert official.aligns_windows and official.required_window == (32, 22)
    assert official.features == engine.features and not official.frames_are_independent


def test_file_depth_kind_comes_from_its_option() -> None:
    assert FileDepth.resolve(_options(FileDepth)).kind is DepthKind.METRIC
    contract = FileDepth.resolve(_options(FileDepth, kind="relative_disparity"))
    assert contract.kind is DepthKind.RELATIVE_DISPARITY
    assert contract.features == {} and contract.frames_are_independent


def test_hf_depth_kind_comes_from_config_json(tmp_path: Path) -> None:
    (tmp_path / "config.json").write_text(json.dumps({"model_type": "zoedepth"}))
    assert HfDepthTeacher.resolve(_options(HfDepthTeacher, model=str(tmp_path))).kind is DepthKind.METRIC
    (tmp_path / "config.json").write_text(json.dumps({"model_type": "dpt"}))
    assert HfDepthTeacher.resolve(_options(HfDepthTeacher, model=str(tmp_path))).kind is DepthKind.RELATIVE_DISPARITY
    given = _options(HfDepthTeacher, model=str(tmp_path), kind="metric")  # an explicit kind wins
    assert HfDepthTeacher.resolve(given).kind is DepthKind.METRIC
    with pytest.raises(ConfigError, match="option model=STR is required"):
        HfDepthTeacher.resolve(_options(HfDepthTeacher))


def test_a_stand_in_has_the_declared_defaults() -> None:
    contract = GroundPlaneDepth.resolve(_options(GroundPlaneDepth))
    assert contract == DepthContract(kind=DepthKind.PSEUDO, frames_are_independent=True)
    teacher = GroundPlaneDepth()
    assert teacher.contract == contract
    assert (teacher.kind, teacher.max_window, teacher.required_window, teacher.aligns_windows) == (
        DepthKind.PSEUDO, 10_000, None, False,
    )


def test_a_built_teacher_takes_its_attributes_from_the_contract() -> None:
    teacher = FileDepth(kind="relative_disparity")
    assert teacher.contract.kind is DepthKind.RELATIVE_DISPARITY
    assert teacher.kind is DepthKind.RELATIVE_DISPARITY and teacher.feature_strides == {}
    assert FileDepth.kind is DepthKind.PSEUDO  # the class-level declaration is untouched


def test_contract_declarations_are_checked() -> None:
    with pytest.raises(ValueError, match="required_window"):
        DepthContract(kind=DepthKind.METRIC, max_window=8, required_window=(16, 4))
    with pytest.raises(ValueError, match="strides must be positive"):
        DepthContract(kind=DepthKind.METRIC, features={"x": 0})
    assert DepthContract(kind="metric").kind is DepthKind.METRIC


def test_resolving_imports_neither_torch_nor_transformers(tmp_path: Path) -> None:
    (tmp_path / "config.json").write_text(json.dumps({"model_type": "glpn"}))
    code = (
        "import sys\n"
        "from teachers import registry\n"
        "from teachers.depth.vda.adapter import VideoDepthAnythingTeacher as V\n"
        "from teachers.depth.hf_depth import HfDepthTeacher as H\n"
        "import teachers.segment.sam2, teachers.depth.depth_anything_v2\n"
        "assert V.resolve(V.check_options({'mode': 'official'}, require=False)).required_window == (32, 22)\n"
        f"print(H.resolve(H.check_options({{'model': {str(tmp_path)!r}}})).kind.value)\n"
        "assert not {'torch', 'transformers'} & set(sys.modules), sorted(sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, check=True, capture_output=True, text=True)
    assert out.stdout.strip() == "metric"


# --- the base's checks around _predict ---


class Probe(DepthTeacher):
    """A test teacher: returns what ``reply`` makes of the window, counts the adapter calls."""

    name = "probe"
    kind = DepthKind.METRIC
    max_window = 4
    feature_strides = {"a": 2.0, "b": 4.0}
    frames_are_independent = True

    def __init__(self, reply=None) -> None:
        super().__init__()
        self.reply = reply
        self.calls: list[tuple[str, ...]] = []

    def _predict(self, window: WindowInput, features: tuple[str, ...]) -> DepthPrediction:
        self.calls.append(features)
        t, h, w = window.images.shape[:3]
        good = DepthPrediction(
            np.ones((t, h, w), np.float32), DepthKind.METRIC,
            {name: FeatureMap(np.zeros((t, 1, 2, 2), np.float32), self.feature_strides[name]) for name in features},
        )
        return good if self.reply is None else self.reply(good)


def _window(t: int = 2) -> WindowInput:
    return WindowInput(np.zeros((t, 6, 8, 3), np.uint8), [Path(f"{i:06d}.jpg") for i in range(t)], list(range(t)), Path("."))


def test_a_good_prediction_passes_and_repeats_are_asked_once() -> None:
    teacher = Probe()
    pred = teacher.predict(_window(), ["b", "a", "b"])
    assert teacher.calls == [("b", "a")] and set(pred.features) == {"a", "b"}


def test_unknown_feature_is_refused_before_the_adapter_runs() -> None:
    teacher = Probe()
    with pytest.raises(ConfigError, match=r"^depth teacher 'probe' offers no feature c; it offers: a, b$"):
        teacher.predict(_window(), ["a", "c"])
    clip = TrainerClip(np.zeros((2, 3, 6, 8), np.float32), [Path("1.jpg"), Path("2.jpg")], [1, 2], Path("."))
    with pytest.raises(ConfigError, match=r"^depth teacher 'probe' offers no feature c; it offers: a, b$"):
        teacher.predict_trainer_clip(clip, ["c"])  # the same message on every path
    assert teacher.calls == []


def test_too_long_window_is_refused_before_the_adapter_runs() -> None:
    teacher = Probe()
    with pytest.raises(ConfigError, match="depth teacher 'probe': a window has at most 4 frames, got 5"):
        teacher.predict(_window(5))
    clip = TrainerClip(np.zeros((5, 3, 6, 8), np.float32), [Path(f"{i}.jpg") for i in range(5)], list(range(5)), Path("."))
    with pytest.raises(ConfigError, match="a clip has at most 4 frames, got 5"):
        teacher.predict_trainer_clip(clip)
    assert teacher.calls == []


def test_required_window_is_enforced_for_windows() -> None:
    class Fixed(Probe):
        required_window = (3, 2)

    teacher = Fixed()
    with pytest.raises(ConfigError, match="needs windows of exactly 3 frames \\(required_window\\), got 2"):
        teacher.predict(_window(2))
    assert teacher.predict(_window(3)).depth.shape[0] == 3


def test_wrong_returned_kind_is_caught_after_the_adapter() -> None:
    teacher = Probe(lambda good: DepthPrediction(good.depth, DepthKind.RELATIVE_DISPARITY, good.features))
    with pytest.raises(ConfigError, match="^depth teacher 'probe' returned kind relative_disparity, declared metric$"):
        teacher.predict(_window())
    assert teacher.calls == [()]


def test_wrong_number_of_maps_is_caught() -> None:
    teacher = Probe(lambda good: DepthPrediction(good.depth[:1], good.kind))
    with pytest.raises(ConfigError, match="^depth teacher 'probe' returned 1 depth maps for 2 frames$"):
        teacher.predict(_window())


def test_missing_or_extra_feature_is_caught() -> None:
    teacher = Probe(lambda good: DepthPrediction(good.depth, good.kind, {}))
    with pytest.raises(ConfigError, match=r"depth teacher 'probe' returned no feature a \(asked for: a\)"):
        teacher.predict(_window(), ["a"])
    extra = FeatureMap(np.zeros((2, 1, 2, 2), np.float32), 4.0)
    teacher = Probe(lambda good: DepthPrediction(good.depth, good.kind, {**good.features, "b": extra}))
    with pytest.raises(ConfigError, match="returned feature\\(s\\) b it was not asked for"):
        teacher.predict(_window(), ["a"])


def test_wrong_stride_is_caught() -> None:
    def restride(good: DepthPrediction) -> DepthPrediction:
        return DepthPrediction(good.depth, good.kind, {"a": FeatureMap(good.features["a"].data, 3.0)})

    with pytest.raises(ConfigError, match="returned feature a at stride 3, declared 2"):
        Probe(restride).predict(_window(), ["a"])


def test_trainer_clip_depth_must_have_the_clip_size() -> None:
    clip = TrainerClip(np.zeros((2, 3, 6, 8), np.float32), [Path("1.jpg"), Path("2.jpg")], [1, 2], Path("."))
    assert Probe().predict_trainer_clip(clip).depth.shape == (2, 6, 8)  # the default runs _predict per frame

    class Odd(Probe):
        def _predict_trainer_clip(self, clip, features):
            return DepthPrediction(np.ones((2, 3, 3), np.float32), DepthKind.METRIC)

    with pytest.raises(ConfigError, match=r"returned depth \(2, 3, 3\) for a clip \(2, 6, 8\)"):
        Odd().predict_trainer_clip(clip)


def test_not_a_prediction_is_caught() -> None:
    with pytest.raises(ConfigError, match="returned a dict, not a DepthPrediction"):
        Probe(lambda good: {"depth": good.depth}).predict(_window())


# --- the base's checks around _segment ---


def _request(boxes: int = 2, depth: bool = False) -> SegmentRequest:
    xywh = np.array([[1, 1, 3, 2]] * boxes, np.float32).reshape(-1, 4)
    regions = np.array([[1, 1, 4, 3]] * boxes, np.int32).reshape(-1, 4)
    return SegmentRequest(
        np.zeros((6, 8, 3), np.uint8), xywh, regions, np.arange(boxes, dtype=np.int32), Path("1.jpg"), Path("."),
        depth=np.ones((6, 8), np.float32) if depth else None, depth_kind=DepthKind.METRIC if depth else None,
    )


class Dropping(BoxSegmenter):
    """The box stand-in, losing its last mask."""

    name = "dropping"

    def _segment(self, request: SegmentRequest) -> MaskSet:
        masks = super()._segment(request)
        return MaskSet(masks.masks[:-1], masks.fallback)


def test_a_segmenter_returning_too_few_masks_is_caught_by_the_base() -> None:
    with pytest.raises(ConfigError, match="segmenter 'dropping' returned masks that do not fit the request: MaskSet: expected 2 masks, got 1"):
        Dropping().segment(_request())
    with pytest.raises(ConfigError, match="expected 2 masks, got 1"):
        Dropping().segment_many([_request(), _request(1)])  # the default loops over _segment, checks each
    masks = BoxSegmenter().segment(_request())
    assert len(masks.masks) == 2 and masks.masks[0].shape == (2, 3)


def test_segment_many_checks_the_number_of_results() -> None:
    class Short(BoxSegmenter):
        name = "short"

        def _segment_many(self, requests):
            return [self._segment(r) for r in requests[:-1]]

    assert len(BoxSegmenter().segment_many([_request(), _request(0)])) == 2
    with pytest.raises(ConfigError, match="segmenter 'short' returned 1 mask sets for 2 frames"):
        Short().segment_many([_request(), _request()])


def test_a_depth_reading_segmenter_needs_the_depth() -> None:
    class NeedsDepth(Segmenter):
        name = "needs-depth"
        uses_depth = True

        def _segment(self, request):
            raise AssertionError("not reached")

    with pytest.raises(ConfigError, match="segmenter 'needs-depth' needs the depth teacher's map; none was given"):
        NeedsDepth().segment(_request())


# --- the sequence record and begin_sequence ---


def _info(n: int = 3, **change) -> SequenceInfo:
    fields = {
        "path": Path("seq"), "image_size": (8, 6), "boxes": np.zeros((n, 4), np.float32),
        "clipped": np.zeros(n, bool), "visibility": np.ones(n, np.float32),
    }
    return SequenceInfo(**(fields | change))


def test_a_sequence_record_checks_itself() -> None:
    info = _info(path="seq", image_size=[8, 6])
    assert info.path == Path("seq") and info.image_size == (8, 6) and len(info) == 3
    with pytest.raises(ValueError, match=r"^SequenceInfo.boxes: expected \(N, 4\) float32, got \(3, 4\) float64$"):
        _info(boxes=np.zeros((3, 4)))
    with pytest.raises(ValueError, match=r"^SequenceInfo.boxes: expected \(N, 4\) float32, got \(3, 5\) float32$"):
        _info(boxes=np.zeros((3, 5), np.float32))
    with pytest.raises(ValueError, match=r"^SequenceInfo.clipped: expected \(N,\) bool with N=3, got \(2,\) bool$"):
        _info(clipped=np.zeros(2, bool))
    with pytest.raises(ValueError, match=r"^SequenceInfo.clipped: expected \(N,\) bool, got \(3,\) int64$"):
        _info(clipped=np.zeros(3, np.int64))
    with pytest.raises(ValueError, match=r"^SequenceInfo.visibility: expected \(N,\) float32 ndarray, got list$"):
        _info(visibility=[1.0, 1.0, 1.0])
    for size in [(8,), (0, 6), (8.5, 6)]:
        with pytest.raises(ValueError, match=r"SequenceInfo.image_size: expected \(width, height\) of whole numbers >= 1"):
            _info(image_size=size)
    with pytest.raises(AttributeError):
        info.boxes = np.zeros((0, 4), np.float32)  # frozen


def test_begin_sequence_keeps_the_record_then_calls_the_hook() -> None:
    class Counting(Probe):
        def start_sequence(self) -> None:
            self.started.append(self.sequence)

    teacher = Counting()
    teacher.started = []
    assert teacher.sequence is None  # before any sequence
    info = _info()
    teacher.begin_sequence(info)
    assert teacher.sequence is info and teacher.started == [info]
    teacher.begin_sequence()
    assert teacher.sequence is None and teacher.started == [info, None]
    teacher.start_sequence()  # the hook alone, as callers did before begin_sequence
    assert teacher.started == [info, None, None]
    with pytest.raises(TypeError, match="begin_sequence: expected a SequenceInfo or None, got dict"):
        teacher.begin_sequence({"boxes": []})
    Probe().begin_sequence(info)  # the base's hook does nothing
