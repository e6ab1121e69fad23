"""The command line, as a user runs it."""

import json

import pytest
from click.testing import CliRunner

from labelgen.cli import main


@pytest.fixture
def runner():
    return CliRunner()


def test_help_explains_the_commands(runner):
    res = runner.invoke(main, ["--help"])
    assert res.exit_code == 0
    for command in ("datasets", "teachers", "run", "inspect", "validate", "demo", "export-coco", "preview"):
        assert command in res.output
    res = runner.invoke(main, ["run", "--help"])
    assert "--window" in res.output and "NAME[:key=value" in res.output


def test_datasets_on_mot17_mini(runner, mot17_mini):
    res = runner.invoke(main, ["datasets", str(mot17_mini)])
    assert res.exit_code == 0, res.output
    out = res.output
    assert "MOT17-02-FRCNN [train]" in out
    assert "4 on disk, seqLength 600" in out
    assert "156 total, 88 kept in 4 frames" in out
    assert "68  ignore flag" in out
    assert "pedestrian (1): 88" in out and "static_person (7): 28" in out
    assert "seqLength=600 but only 4 images" in out


def test_datasets_json(runner, mot17_mini):
    res = runner.invoke(main, ["datasets", str(mot17_mini), "--json"])
    data = json.loads(res.output)
    assert data[0]["rows_kept"] == 88 and data[0]["dropped"] == {"ignore flag": 68}


def test_strict_fails_with_a_located_message(runner, mot17_mini):
    res = runner.invoke(main, ["datasets", str(mot17_mini), "--strict"])
    assert res.exit_code == 2
    assert "seqinfo.ini:5: seqLength=600 but only 4 images" in res.output
    assert "Traceback" not in res.output


def test_teachers_lists_stand_ins_and_real_teachers(runner):
    res = runner.invoke(main, ["teachers"])
    assert res.exit_code == 0
    for name in ("file", "groundplane", "vda", "depth-anything-v2", "box", "ellipse", "grabcut", "occluder", "sam2", "edgetam"):
        assert f"  {name} " in res.output
    assert res.output.count("STAND-IN") == 8  # file x2, groundplane, vda-random, box, ellipse, grabcut, occluder


def test_run_inspect_validate_on_mot17_mini(runner, mot17_mini, tmp_path):
    out = tmp_path / "shards"
    res = runner.invoke(main, ["run", str(mot17_mini), "--out", str(out), "--depth", "groundplane", "--segmenter", "ellipse",
                               "--window", "2", "--stride", "1", "--save-depth"])
    assert res.exit_code == 0, res.output
    assert "sequences: 1 done, 0 skipped, 0 failed; 4 frames, 88 instances" in res.output
    shard = out / "MOT17-02-FRCNN.h5"
    res = runner.invoke(main, ["inspect", str(shard)])
    assert res.exit_code == 0, res.output
    assert "groundplane" in res.output and "[STAND-IN]" in res.output and "instances    88" in res.output
    assert runner.invoke(main, ["validate", str(shard)]).exit_code == 0
    again = runner.invoke(main, ["run", str(mot17_mini), "--out", str(out), "--depth", "groundplane", "--segmenter", "ellipse",
                                 "--window", "2", "--stride", "1", "--save-depth"])
    assert "1 skipped" in again.output and "up to date" in again.output


@pytest.mark.parametrize(
    "args, message",
    [
        (["--depth", "nosuch"], "unknown depth teacher 'nosuch'"),
        (["--segmenter", "grabcut:iters=3"], "unknown option(s) iters"),
        (["--window", "4", "--stride", "5"], "stride 5 > window 4"),
        (["--classes", "a,b"], "--classes expects comma-separated integers"),
        (["--depth", "vda:checkpoint=/nonexistent/vda.pth"], "/nonexistent/vda.pth"),
    ],
)
def test_run_bad_options_are_one_clear_line(runner, mot17_mini, tmp_path, args, message):
    res = runner.invoke(main, ["run", str(mot17_mini), "--out", str(tmp_path)] + args)
    assert res.exit_code == 2, res.output
    assert message in res.output and "Traceback" not in res.output


def test_run_on_the_synthetic_demo_root(runner, demo_root, tmp_path):
    res = runner.invoke(main, ["run", str(demo_root), "--out", str(tmp_path), "--depth", "file", "--segmenter", "occluder"])
    assert res.exit_code == 0, res.output
    assert "1 done" in res.output
    assert runner.invoke(main, ["validate", str(tmp_path / "DEMO-01.h5")]).exit_code == 0


def test_demo_prints_the_error_table(runner, tmp_path):
    res = runner.invoke(main, ["demo", "--out", str(tmp_path), "--frames", "6"])
    assert res.exit_code == 0, res.output
    lines = {line.split()[0]: line.split() for line in res.output.splitlines() if line.split() and line.split()[0] in ("box", "ellipse", "grabcut", "occluder", "file")}
    assert set(lines) == {"box", "ellipse", "grabcut", "occluder", "file"}
    mae = {k: float(v[2]) for k, v in lines.items()}
    assert mae["file"] == 0.0  # exact masks + exact depth = the truth
    assert mae["occluder"] < mae["ellipse"] < mae["box"]  # masks beat boxes, as the paper argues


def test_cuda_without_a_gpu_is_a_clear_error(runner, demo_root, tmp_path):
    import torch

    if torch.cuda.is_available():
        pytest.skip("this machine has a CUDA GPU")
    res = runner.invoke(main, ["run", str(demo_root), "--out", str(tmp_path), "--device", "cuda"])
    assert res.exit_code == 2 and "sees no CUDA GPU" in res.output


def test_validate_names_a_file_it_cannot_open_once(runner, tmp_path):
    bad = tmp_path / "bad.h5"
    bad.write_bytes(b"garbage")
    res = runner.invoke(main, ["validate", str(bad)])
    assert res.exit_code == 1
    assert res.output.splitlines()[0] == f"INVALID {bad}"
    assert res.output.count(str(bad)) == 1 and "  - cannot open as HDF5: " in res.output


def test_a_reader_that_goes_away_stops_the_output_quietly(runner):
    """``labelgen teachers | head -1``: the pipe's reader closes early; exit 141, no error line, no traceback.

    Deterministic on any machine: the reader goes away only once labelgen has written its first
    byte (its imports are done, it is writing), through a pipe shrunk to one page, smaller than
    the rest of the output, so labelgen cannot have written it all before: a later write of its
    meets the closed pipe."""
    import fcntl
    import os
    import select
    import subprocess
    import sys

    if not hasattr(fcntl, "F_SETPIPE_SZ"):
        pytest.skip("needs Linux's F_SETPIPE_SZ (a pipe smaller than the output)")
    output = runner.invoke(main, ["teachers"]).output.encode()  # what it writes, in-process
    read_end, write_end = os.pipe()
    try:
        capacity = fcntl.fcntl(read_end, fcntl.F_SETPIPE_SZ, 4096)  # one page (the kernel may round up)
        assert len(output) > capacity + 1, f"'labelgen teachers' writes {len(output)} bytes: the pipe ({capacity}) could hold it all"
        proc = subprocess.Popen([sys.executable, "-m", "labelgen.cli", "teachers"], stdout=write_end, stderr=subprocess.PIPE)
    finally:
        os.close(write_end)
    try:
        assert select.select([read_end], [], [], 60)[0], "labelgen wrote nothing in 60 s"
        assert os.read(read_end, 1) == output[:1]
    finally:
        os.close(read_end)  # the reader goes away: at most capacity + 1 bytes were taken
    stderr = proc.stderr.read().decode()
    assert proc.wait(timeout=60) == 141, stderr  # 128 + SIGPIPE, as git
    for text in ("error", "Broken pipe", "BrokenPipeError", "Traceback", "Exception ignored"):
        assert text not in stderr, stderr


def test_python_m_labelgen_is_the_command(tmp_path):
    import subprocess
    import sys

    res = subprocess.run([sys.executable, "-m", "labelgen", "datasets", "--help"], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    assert res.stdout.startswith("Usage: labelgen datasets [OPTIONS] ROOT")
    res = subprocess.run([sys.executable, "-m", "labelgen", "inspect", str(tmp_path)], capture_output=True, text=True)
    assert res.returncode == 2 and res.stderr.strip() == f"error: {tmp_path}: cannot open as HDF5: is a folder, not a shard file"


def test_validate_takes_a_folder_of_shards(runner, demo_root, tmp_path):
    out = tmp_path / "shards"
    assert runner.invoke(main, ["run", str(demo_root), "--out", str(out), "--depth", "file", "--segmenter", "box"]).exit_code == 0
    res = runner.invoke(main, ["validate", str(out)])
    assert res.exit_code == 0 and res.output.strip() == f"ok      {out / 'DEMO-01.h5'}"
    res = runner.invoke(main, ["preview", str(out / "DEMO-01.h5"), "--out", str(tmp_path / "frame.jpg")])
    assert res.exit_code == 2
    assert f"error: --out {tmp_path / 'frame.jpg'}: the file is written as PNG; give a name ending in .png" in res.output


def test_demo_deptr_mot_makes_a_stand_in_shard_offline(runner, tmp_path):
    from labelgen.shard.reader import open_shard

    res = runner.invoke(main, ["demo", "--profile", "deptr-mot", "--out", str(tmp_path), "--frames", "8"])
    assert res.exit_code == 0, res.output
    shard = tmp_path / "deptr-mot" / "shards" / "DEMO-01.h5"
    assert f"deptr-mot shard: {shard}" in res.output
    assert "depth vda-random [STAND-IN]" in res.output and "segmenter file [STAND-IN]" in res.output
    assert "2 training clips of 4 frames 2 apart" in res.output and "docs/deptr_trainer.md" in res.output
    with open_shard(shard) as s:
        assert s.profile == "deptr-mot" and s.clip_rows.shape == (2, 4)
        assert all(t["stand_in"] for t in s.attrs["teachers"].values())
        assert s.trainer("native").feature_names("aligned") == ["layer_2", "layer_3", "layer_4"]
    assert runner.invoke(main, ["validate", str(shard)]).exit_code == 0


def test_inspect_counts_flagged_as_run_does(runner, mot17_mini, tmp_path):
    import re

    run = runner.invoke(main, ["run", str(mot17_mini), "--out", str(tmp_path), "--segmenter", "box"])
    flagged = int(re.search(r"(\d+) flagged \(empty mask or segmenter fallback\)", run.output).group(1))
    assert run.exit_code == 0 and flagged > 0  # box masks lose contested pixels: some end up empty
    res = runner.invoke(main, ["inspect", str(tmp_path / "MOT17-02-FRCNN.h5")])
    lines = res.output.splitlines()
    assert f"  flagged      {flagged:>6} ({100 * flagged / 88:.1f}%): empty mask or segmenter fallback, by bit:" in lines
    clipped = next(line for line in lines if line.startswith("  flag clipped"))
    assert clipped.endswith("(box cut to the image: informational, not flagged)")
