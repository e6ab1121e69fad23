"""The label job end to end: shards, exact labels on the synthetic sample, safe writing, reruns."""


from pathlib import Path

import h5py
import numpy as np
import pytest

from labelgen import open_shard
from labelgen.errors import ConfigError, DataError
from labelgen.mot import Sequence
from labelgen.pipeline import DefaultProfile, RunConfig, label_sequence, run_dataset
from labelgen.shard.validate import validate_shard
from labelgen.synthetic import truth_labels
from teachers import registry
from teachers.base import DepthPrediction, FeatureMap, MaskSet, Segmenter
from teachers.depth.file import FileDepth


def test_exact_depth_and_exact_masks_reproduce_the_truth(demo_root, tmp_path):
    config = RunConfig(depth="file", segmenter="file", profile=DefaultProfile(window=4, stride=2))
    summary = run_dataset(demo_root, tmp_path, config, progress=False)
    assert summary.count("done") == 1
    shard_path = tmp_path / "DEMO-01.h5"
    assert validate_shard(shard_path) == []
    truth = truth_labels(demo_root / "train" / "DEMO-01")
    with open_shard(shard_path) as shard:
        inst = shard.instances
        assert inst.num_rows == len(truth)
        for frame, track, depth in zip(inst["frame"], inst["track_id"], inst["depth"]):
            assert depth == pytest.approx(truth[(int(frame), int(track))], abs=2e-4)  # mm PNG rounding only
        assert shard.depth_kind.value == "metric"
        assert shard.attrs["teachers"]["depth"] == {
            "name": "file", "stand_in": True, "options": {"dir": "depth", "scale": None, "kind": "metric", "threads": 2},
            "scale_applied": {"uint16": 0.001}, "class": "teachers.depth.file:FileDepth",
        }


def test_shard_round_trip_through_open_shard(demo_root, tmp_path):
    run_dataset(demo_root, tmp_path, RunConfig(depth="file", segmenter="ellipse", save_depth=True, profile=DefaultProfile(window=4, stride=2)), progress=False)
    seq = Sequence.open(demo_root / "train" / "DEMO-01")
    with open_shard(tmp_path / "DEMO-01.h5") as shard:
        assert shard.num_frames == seq.num_frames == 10
        assert list(shard.frames["frame"]) == list(range(1, 11))
        assert shard.frames["image"][0] == "img1/000001.jpg"
        for index, frame in enumerate(seq.frames()):
            rows = shard.frame_instances(index)
            np.testing.assert_array_equal(rows["track_id"], frame.boxes.track_id)
            np.testing.assert_array_equal(rows["box"], frame.boxes.xywh)
            np.testing.assert_array_equal(rows["visibility"], frame.boxes.visibility)
        depth = shard.depth(0)
        assert depth.shape == (120, 160) and shard.h5["depth"].dtype == np.float16
        df = shard.instances_df()
        assert {"depth", "depth_norm", "box_x", "depth_hist_9", "flags"} <= set(df.columns)
        assert df["depth_norm"].between(0, 1).all()
        assert shard.attrs["source"] == str((demo_root / "train" / "DEMO-01").resolve())


class _FailingSegmenter(Segmenter):
    name = "failing"

    def __init__(self, fail_at: int):
        super().__init__()
        self.fail_at, self.calls = fail_at, 0

    def _segment(self, request):
        self.calls += 1
        if self.calls == self.fail_at:
            raise DataError("boom", request.image_path)
        return MaskSet.empty_flags([np.ones((y1 - y0, x1 - x0), bool) for x0, y0, x1, y1 in request.regions.tolist()])


def test_a_failure_mid_sequence_leaves_no_shard_and_no_partial_file(demo_root, tmp_path):
    seq = Sequence.open(demo_root / "train" / "DEMO-01")
    out = tmp_path / "DEMO-01.h5"
    with pytest.raises(DataError, match="boom"):
        label_sequence(seq, FileDepth(**registry.resolve("depth", "file")[1]), _FailingSegmenter(5), RunConfig(profile=DefaultProfile(window=4, stride=2)), out)
    assert list(tmp_path.iterdir()) == []


def test_rerun_skips_complete_shards_and_force_redoes_them(demo_root, tmp_path):
    config = RunConfig(depth="file", segmenter="box", profile=DefaultProfile(window=4, stride=2))
    run_dataset(demo_root, tmp_path, config, progress=False)
    shard = tmp_path / "DEMO-01.h5"
    stamp = shard.stat().st_mtime_ns
    again = run_dataset(demo_root, tmp_path, config, progress=False)
    assert again.results[0].status == "skipped" and "up to date" in again.results[0].reason
    assert shard.stat().st_mtime_ns == stamp
    changed = run_dataset(demo_root, tmp_path, RunConfig(depth="file", segmenter="box", profile=DefaultProfile(window=4, stride=1)), progress=False)
    assert changed.results[0].status == "done"
    forced = run_dataset(demo_root, tmp_path, RunConfig(depth="file", segmenter="box", profile=DefaultProfile(window=4, stride=1)), progress=False, force=True)
    assert forced.results[0].status == "done"


def test_a_foreign_file_under_the_final_name_is_redone(demo_root, tmp_path):
    (tmp_path / "DEMO-01.h5").write_bytes(b"not hdf5")
    result = run_dataset(demo_root, tmp_path, RunConfig(depth="file", segmenter="box"), progress=False)
    assert result.results[0].status == "done"
    assert validate_shard(tmp_path / "DEMO-01.h5") == []


def test_window_longer_than_the_teacher_accepts(demo_root, tmp_path):
    class Short(FileDepth):
        max_window = 4

    seq = Sequence.open(demo_root / "train" / "DEMO-01")
    teacher = Short(**registry.resolve("depth", "file")[1])
    with pytest.raises(ConfigError, match="--window 5 is longer than depth teacher 'file' accepts \\(at most 4 frames\\)"):
        label_sequence(seq, teacher, registry.build_segmenter("box"), RunConfig(profile=DefaultProfile(window=5, stride=2)), tmp_path / "x.h5")


def test_unknown_feature_is_a_clear_error(demo_root, tmp_path):
    with pytest.raises(ConfigError, match="offers no feature layer_9; it offers: none"):
        run_dataset(demo_root, tmp_path, RunConfig(depth="file", segmenter="box", features=("layer_9",)), progress=False)


class _FeatureDepth(FileDepth):
    """Test teacher: file depth plus a feature map whose values encode the frame number."""

    feature_strides = {"code": 8.0}

    def _predict(self, window, features=()):
        base = super()._predict(window, ())
        t, h, w = base.depth.shape
        data = np.stack([np.full((3, h // 8, w // 8), f, np.float32) for f in window.frames])
        return DepthPrediction(base.depth, base.kind, {"code": FeatureMap(data, 8.0)} if features else {})


def test_features_are_stored_per_frame_as_float16(demo_root, tmp_path, monkeypatch):
    monkeypatch.setitem(registry._ENTRIES, (registry.DEPTH, "feature-code"),
                        registry.Entry("feature-code", registry.DEPTH, "test_pipeline:_FeatureDepth"))
    seq = Sequence.open(demo_root / "train" / "DEMO-01")
    teacher = registry.build_depth("feature-code")
    config = RunConfig(depth="feature-code", features=("code",), profile=DefaultProfile(window=4, stride=3))
    label_sequence(seq, teacher, registry.build_segmenter("box"), config, tmp_path / "f.h5")
    assert validate_shard(tmp_path / "f.h5") == []
    with h5py.File(tmp_path / "f.h5") as f:
        ds = f["features/code"]
        assert ds.shape == (10, 3, 15, 20) and ds.dtype == np.float16 and ds.chunks == (1, 3, 15, 20)
        assert ds.attrs["stride"] == 8.0
        assert [float(ds[i, 0, 0, 0]) for i in range(10)] == list(range(1, 11))


def test_test_split_without_gt_is_skipped_with_a_message(tmp_path):
    from labelgen.synthetic import make_demo_sequence

    seq_dir = make_demo_sequence(tmp_path / "data", num_frames=3, width=64, height=48, num_people=2)
    test_dir = tmp_path / "data" / "test" / "DEMO-01"
    test_dir.parent.mkdir(parents=True)
    seq_dir.rename(test_dir)
    (test_dir / "gt" / "gt.txt").unlink()
    config = RunConfig(depth="file", segmenter="box")
    with pytest.raises(ConfigError) as err:  # a run that labels nothing is an error ...
        run_dataset(tmp_path / "data", tmp_path / "out", config, progress=False)
    assert str(err.value) == (
        "nothing to label in 1 sequence(s): no gt/gt.txt (test split?): labels need boxes; --allow-empty accepts a "
        "run that labels nothing"
    )
    summary = run_dataset(tmp_path / "data", tmp_path / "out", config, progress=False, allow_empty=True)  # ... unless asked
    assert summary.results[0].status == "skipped"
    assert "no gt" in summary.results[0].reason
    assert not (tmp_path / "out").exists() or not any(p.suffix == ".h5" for p in (tmp_path / "out").iterdir())


def test_mot17_mini_with_stand_ins(mot17_mini, tmp_path):
    summary = run_dataset(mot17_mini, tmp_path, RunConfig(depth="groundplane", segmenter="ellipse", profile=DefaultProfile(window=2, stride=1)), progress=False)
    assert summary.count("done") == 1
    assert summary.instances == 88
    shard = tmp_path / "MOT17-02-FRCNN.h5"
    assert validate_shard(shard) == []
    with open_shard(shard) as s:
        assert list(s.frames["instance_count"]) == [22, 22, 22, 22]
        assert set(s.instances["class"].tolist()) == {1}
        assert s.attrs["dataset"] == "MOT17-mini/train"
        assert s.attrs["teachers"]["segmenter"]["stand_in"] is True
        assert len(s.attrs["window_scale"]) == 2  # per-frame groundplane: windows of 2 side by side


def test_mot17_mini_strict_fails_on_seqlength(mot17_mini, tmp_path):
    with pytest.raises(DataError, match="seqLength=600 but only 4 images"):
        run_dataset(mot17_mini, tmp_path, RunConfig(), progress=False, strict=True, keep_going=False)


def test_batch_sizes_stay_out_of_the_config_hash() -> None:
    """Speed-only options (batch sizes) do not redo shards; options that change labels do."""
    from labelgen.pipeline import RunConfig

    base = RunConfig(depth="groundplane", segmenter="sam2:model=/models/sam2").config_hash()
    assert RunConfig(depth="groundplane", segmenter="sam2:model=/models/sam2,box_batch=8,batch=4").config_hash() == base
    assert RunConfig(depth="groundplane:horizon=0.5", segmenter="sam2:model=/models/sam2").config_hash() != base


def test_per_frame_depth_teachers_run_windows_side_by_side(demo_root, tmp_path):
    """--depth file and groundplane predict each frame alone: overlapping windows would read
    the shared frames twice and blend equal maps, so S = B (and the shard says so)."""
    calls = []
    teacher = FileDepth()
    real = teacher.predict
    teacher.predict = lambda window, features=(): calls.append(list(window.frames)) or real(window, features)
    seq = Sequence.open(demo_root / "train" / "DEMO-01")
    segmenter = registry.build_segmenter("box")
    label_sequence(seq, teacher, segmenter, RunConfig(profile=DefaultProfile(window=8, stride=2)), tmp_path / "a.h5", input_fingerprint="{}")
    predicted = [f for frames in calls for f in frames]
    assert sorted(set(predicted)) == list(range(1, seq.num_frames + 1))
    assert len(predicted) <= seq.num_frames + 8  # the last window may overlap the one before
    with open_shard(tmp_path / "a.h5") as shard:
        assert (shard.attrs["window"], shard.attrs["stride"]) == (8, 8)


def test_a_relative_root_records_the_dataset_folder_name(demo_root, tmp_path, monkeypatch):
    monkeypatch.chdir(demo_root / "train")
    run_dataset(Path("DEMO-01"), tmp_path / "out", RunConfig(depth="file", segmenter="box"), progress=False)
    with open_shard(tmp_path / "out" / "DEMO-01.h5") as shard:
        assert shard.attrs["dataset"] == f"{demo_root.name}/train" and shard.sequence == "DEMO-01"
    monkeypatch.chdir(demo_root / "train" / "DEMO-01")  # "." is the sequence: named after its folder
    run_dataset(Path("."), tmp_path / "dot", RunConfig(depth="file", segmenter="box"), progress=False)
    assert [p.name for p in (tmp_path / "dot").glob("*.h5")] == ["DEMO-01.h5"]
