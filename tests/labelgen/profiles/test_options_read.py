"""One rule for every option: an option the chosen profile (or executor) does not read is an error
naming it and what reads it, from the command line and from Python alike, before anything runs."""

from __future__ import annotations

import pytest
from click.testing import CliRunner

from labelgen.cli import main
from labelgen.errors import ConfigError
from labelgen.pipeline import DefaultProfile, DeptrMotProfile, RunConfig, run_dataset
from labelgen.profiles import profile_class, profile_names

DEFAULT_ONLY = "is not read by --profile deptr-mot (it runs one teacher call per training clip of --clip-length frames --clip-interval apart); it is read by --profile default"
DEPTR_ONLY = "is not read by --profile default (it runs labelgen's windows of --window frames every --stride, stitched into one depth per frame); it is read by --profile deptr-mot"


@pytest.mark.parametrize("args, message", [
    (["--profile", "deptr-mot", "--window", "16"], f"window (--window) {DEFAULT_ONLY}"),
    (["--profile", "deptr-mot", "--stride", "2"], f"stride (--stride) {DEFAULT_ONLY}"),
    (["--profile", "deptr-mot", "--keep-overlaps"], f"keep_overlaps (--keep-overlaps) {DEFAULT_ONLY}"),
    (["--profile", "deptr-mot", "--labels-on", "host"], f"labels_on (--labels-on) {DEFAULT_ONLY}"),
    # the value given equals the default: still given, still refused
    (["--profile", "deptr-mot", "--window", "8"], f"window (--window) {DEFAULT_ONLY}"),
    (["--clip-length", "3"], f"clip_length (--clip-length) {DEPTR_ONLY}"),
    (["--clip-interval", "2"], f"clip_interval (--clip-interval) {DEPTR_ONLY}"),
    (["--trainer-input", "native"], f"trainer_inputs (--trainer-input) {DEPTR_ONLY}"),
    (["--feature-format", "raw"], f"feature_format (--feature-format) {DEPTR_ONLY}"),
    (["--depth-compression", "lzf"], "depth_compression (--depth-compression) is not read without --save-depth: no depth maps are stored"),
    (["--feature-compression", "gzip"], "feature_compression (--feature-compression) is not read: this run stores no feature maps (--features names them)"),
    (["--workers", "2"], "--workers is not read by --executor local; it needs --executor ray"),
    (["--ray-address", "auto"], "--ray-address is not read by --executor local; it needs --executor ray"),
])
def test_the_cli_refuses_an_option_nothing_reads(demo_root, tmp_path, args, message):
    out = tmp_path / "out"
    res = CliRunner().invoke(main, ["run", str(demo_root), "--out", str(out), "--depth", "file", "--segmenter", "box", *args])
    assert res.exit_code == 2, res.output
    assert res.output.strip().splitlines()[-1] == f"error: {message}"
    assert not out.exists()  # refused before anything was written


@pytest.mark.parametrize("fields, message", [
    ({"depth_compression": "lzf"}, "depth_compression (--depth-compression) is not read without --save-depth"),
    ({"feature_dtype": "int8"}, "feature_dtype (--feature-dtype) is not read: this run stores no feature maps"),
    ({"feature_compression": "gzip", "profile": "deptr-mot"},
     "feature_compression (--feature-compression) is not read: this run stores no feature maps"),
])
def test_python_refuses_an_option_the_run_does_not_read(fields, message):
    with pytest.raises(ConfigError) as err:
        RunConfig(depth="file", segmenter="box", **fields)
    assert str(err.value).startswith(message)


def test_a_profile_takes_only_its_own_settings():
    """In Python another profile's option cannot even be written: a profile's settings are its fields."""
    with pytest.raises(TypeError, match="unexpected keyword argument 'window'"):
        DeptrMotProfile(window=16)
    with pytest.raises(TypeError, match="unexpected keyword argument 'clip_length'"):
        DefaultProfile(clip_length=3)
    with pytest.raises(TypeError, match="unexpected keyword argument 'window'"):
        RunConfig(window=16)


def test_options_that_apply_are_accepted():
    RunConfig(depth="file", segmenter="box", save_depth=True, depth_compression="lzf")
    RunConfig(depth="file", segmenter="box", profile=DeptrMotProfile(clip_length=3, trainer_inputs=("native",)))
    config = RunConfig(depth="vda-random", segmenter="box", profile="deptr-mot", feature_dtype="int8")
    assert config.stored_features() == ("layer_2", "layer_3", "layer_4")  # the alignment loss's maps by default


def test_an_option_of_no_run_is_refused_in_python(demo_root, tmp_path):
    config = RunConfig(depth="file", segmenter="box", profile=DeptrMotProfile(trainer_inputs=("native",)))
    with pytest.raises(ConfigError, match=r"^run_dataset: unknown option\(s\) labels_on; known: "):
        run_dataset(demo_root, tmp_path / "out", config, progress=False, labels_on="host")
    with pytest.raises(TypeError, match="unexpected keyword argument 'labels_on'"):
        DeptrMotProfile(labels_on="host")
    assert not (tmp_path / "out").exists()


def test_each_flag_is_one_profiles_and_every_setting_has_one():
    flags = {}
    for name in profile_names():
        for field_name, (_, spec) in profile_class(name).option_specs().items():
            assert spec.flag.startswith("--") and spec.help, (name, field_name)
            assert flags.setdefault(spec.flag, name) == name, f"{spec.flag} is declared by two profiles"


@pytest.mark.parametrize("args, message", [
    (["--min-visibility", "1.5"], "box filter: min_visibility=1.5 must be in [0, 1]"),
    (["--decode-workers", "-1"], "Invalid value for '--decode-workers': -1 is not in the range x>=0."),
    (["--profile", "deptr-mot", "--trainer-input", "99999x99999"],
     "trainer input '99999x99999' is too large: at most 8192 pixels a side and 16.8 MP"),
    (["--summary-json", "{tmp}/run.txt"], "--summary-json {tmp}/run.txt: the file is written as JSON; give a name ending in .json"),
    (["--summary-json", "{tmp}/a-file/run.json"], "--summary-json {tmp}/a-file/run.json: cannot create its folder {tmp}/a-file"),
])
def test_values_outside_their_meaning_are_one_line_before_anything_loads(demo_root, tmp_path, args, message):
    args = [a.replace("{tmp}", str(tmp_path)) for a in args]
    (tmp_path / "a-file").write_text("a file where a folder would go")
    out = tmp_path / "out"
    res = CliRunner().invoke(main, ["run", str(demo_root), "--out", str(out), "--depth", "file", "--segmenter", "box", *args])
    assert res.exit_code == 2, res.output
    assert message.replace("{tmp}", str(tmp_path)) in res.output and "Traceback" not in res.output
    assert not out.exists()


def test_a_folder_where_a_shard_goes_is_refused_before_labelling(demo_root, tmp_path):
    out = tmp_path / "out"
    (out / "DEMO-01.h5").mkdir(parents=True)
    res = CliRunner().invoke(main, ["run", str(demo_root), "--out", str(out), "--depth", "file", "--segmenter", "box"])
    assert res.exit_code == 2, res.output
    assert f"error: {out / 'DEMO-01.h5'}: is a folder (or another non-file) where the shard of" in res.output
    assert sorted(p.name for p in out.iterdir()) == ["DEMO-01.h5"]  # nothing written beside it


def test_filters_that_leave_nothing_to_label_exit_2_unless_allowed(mot17_mini, tmp_path):
    args = ["run", str(mot17_mini), "--out", str(tmp_path / "out"), "--segmenter", "box", "--classes", "99"]
    res = CliRunner().invoke(main, args)
    assert res.exit_code == 2, res.output
    assert res.output.strip().splitlines()[-1] == (
        "error: nothing to label in 1 sequence(s) (filters: --classes 99): no gt boxes left after filtering "
        "(156 rows: 68 ignore flag, 88 class filter); --allow-empty accepts a run that labels nothing"
    )
    res = CliRunner().invoke(main, args + ["--allow-empty"])
    assert res.exit_code == 0, res.output
    assert "skipped  MOT17-02-FRCNN: no gt boxes left after filtering" in res.output


def test_an_empty_job_array_task_is_not_an_error(demo_root, tmp_path):
    summary = run_dataset(demo_root, tmp_path / "out", RunConfig(depth="file", segmenter="box"), shard=(1, 2), progress=False)
    assert summary.results == []


def test_features_the_teacher_lacks_are_refused_before_anything_runs(demo_root, tmp_path):
    res = CliRunner().invoke(main, ["run", str(demo_root), "--out", str(tmp_path / "out"), "--depth", "vda-random",
                                    "--features", "layer_2,layer_9"])
    assert res.exit_code == 2
    assert res.output.strip().splitlines()[-1] == (
        "error: --features layer_2,layer_9: depth teacher 'vda-random' offers no feature layer_9; it offers: "
        "layer_1, layer_2, layer_3, layer_4"
    )
    assert not (tmp_path / "out").exists()
