"""A new trainer's conventions are one module plus its schema section: a toy profile, written here
outside the package and installed as an entry point (a dist-info folder on PYTHONPATH, as pip
would leave it), runs end to end through the command line without editing labelgen."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import h5py
import pytest

TOY = '''
"""A toy profile: one teacher call per frame (no windows), labels as the default profile computes them."""

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from labelgen.labels import compute_labels, norm_sample, resize_depth_to_image
from labelgen.profiles.base import Profile, option
from teachers.base import MaskSet, SegmentRequest, WindowInput


@dataclass(frozen=True)
class ToyProfile(Profile):
    name: ClassVar[str] = "toy"
    summary: ClassVar[str] = "one teacher call per frame"
    why_not: ClassVar[str] = "it calls the depth teacher once per frame"
    schema_section: ClassVar[dict] = {"attributes": {"toy_calls": {"type": "int", "description": "teacher calls"}}}

    keep_overlaps: bool = option(False, "--toy-keep-overlaps", "Let masks share pixels.")

    def _label(self, task, sink):
        seq, teacher = task.seq, task.depth_teacher
        width, height = seq.size
        for frame in seq.frames():
            image = frame.load_image()
            depth = teacher.predict(WindowInput(image[None], [frame.image_path], [frame.frame], seq.path)).depth[0]
            full = resize_depth_to_image(depth, width, height)
            regions = frame.boxes.regions(width, height)
            masks = MaskSet([], np.zeros(0, bool))
            if len(frame.boxes):
                masks = task.segmenter.segment(SegmentRequest(image, frame.boxes.xywh, regions, frame.boxes.track_id,
                                                              frame.image_path, seq.path, full, teacher.kind))
            labels = compute_labels(full, teacher.kind, regions, masks, frame.boxes.clipped, self.keep_overlaps)
            sink.add_frame(frame, labels, norm_sample(depth, teacher.kind))
        return {"toy_calls": seq.num_frames, "window": 1, "stride": 1,
                "window_scale": np.ones(seq.num_frames), "window_shift": np.zeros(seq.num_frames)}
'''


@pytest.fixture(scope="module")
def plugin_path(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("toy-plugin")
    (root / "toy_profile.py").write_text(textwrap.dedent(TOY))
    info = root / "toy_profile-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: toy-profile\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text("[labelgen.profiles]\ntoy = toy_profile:ToyProfile\n")
    return root


def labelgen(plugin_path: Path, *args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(plugin_path))
    return subprocess.run([sys.executable, "-m", "labelgen", *args], capture_output=True, text=True, env=env, timeout=300)


def test_a_toy_profile_from_outside_runs_end_to_end(plugin_path, demo_root, tmp_path):
    out = tmp_path / "shards"
    run = labelgen(plugin_path, "run", str(demo_root), "--out", str(out), "--profile", "toy", "--depth", "file",
                   "--segmenter", "box")
    assert run.returncode == 0, run.stderr
    assert "1 done" in run.stdout
    shard = out / "DEMO-01.h5"
    with h5py.File(shard) as f:
        assert f.attrs["profile"] == "toy" and f.attrs["toy_calls"] == f["frames/frame"].shape[0] == 10
        assert f.attrs["teachers"] and f.attrs["config_hash"]
    for command in (["validate", str(shard)], ["inspect", str(shard)], ["export-coco", str(out), "--out", str(tmp_path / "c.json")]):
        done = labelgen(plugin_path, *command)
        assert done.returncode == 0, (command, done.stdout, done.stderr)
    again = labelgen(plugin_path, "run", str(demo_root), "--out", str(out), "--profile", "toy", "--depth", "file",
                     "--segmenter", "box")
    assert again.returncode == 0 and "1 skipped" in again.stdout  # its config hash and freshness as any profile's


def test_its_schema_section_is_checked(plugin_path, demo_root, tmp_path):
    out = tmp_path / "shards"
    assert labelgen(plugin_path, "run", str(demo_root), "--out", str(out), "--profile", "toy", "--depth", "file",
                    "--segmenter", "box").returncode == 0
    with h5py.File(out / "DEMO-01.h5", "a") as f:
        del f.attrs["toy_calls"]
    done = labelgen(plugin_path, "validate", str(out / "DEMO-01.h5"))
    assert done.returncode == 1 and "missing root attribute toy_calls" in done.stdout
    # without the plugin installed its shards are named, not guessed at
    bare = subprocess.run([sys.executable, "-m", "labelgen", "validate", str(out / "DEMO-01.h5")], capture_output=True,
                          text=True, timeout=120)
    assert bare.returncode == 1 and "'toy' is not a known profile" in bare.stdout


def test_another_profiles_flag_is_refused_for_it(plugin_path, demo_root, tmp_path):
    done = labelgen(plugin_path, "run", str(demo_root), "--out", str(tmp_path / "o"), "--profile", "toy", "--window", "4")
    assert done.returncode == 2
    assert "window (--window) is not read by --profile toy (it calls the depth teacher once per frame)" in done.stderr
