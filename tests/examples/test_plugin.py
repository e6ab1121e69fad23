"""examples/plugin: pip-installed into a temporary folder (never the shared venv), its teachers
found through their entry points, listed with their origin and used by ``labelgen run``."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
PLUGIN = REPO / "examples" / "plugin"
ORIGIN = "plugin labelgen-example-plugin 0.1.0"


@pytest.fixture(scope="module")
def plugin_site(tmp_path_factory) -> Path:
    """The example plugin installed with pip into a temp target, offline: no index, no build
    isolation (setuptools comes from this venv), no dependencies (labelgen is this checkout)."""
    work = tmp_path_factory.mktemp("plugin")
    source = work / "src"  # a copy, so the build leaves nothing (build/, *.egg-info) in examples/plugin
    shutil.copytree(PLUGIN, source, ignore=shutil.ignore_patterns("build", "*.egg-info", "__pycache__"))
    target = work / "site"
    env = dict(os.environ, PIP_NO_INDEX="1", PIP_DISABLE_PIP_VERSION_CHECK="1", PIP_NO_INPUT="1")
    done = subprocess.run(
        [sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-build-isolation", "--no-index",
         "--no-cache-dir", "--target", str(target), str(source)],
        capture_output=True, text=True, env=env, timeout=120,
    )
    assert done.returncode == 0, f"pip install of examples/plugin failed:\n{done.stdout}\n{done.stderr}"
    assert (target / "labelgen_example_plugin-0.1.0.dist-info" / "entry_points.txt").is_file()
    return target


def _labelgen(args: list[str], pythonpath: Path, cwd: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(pythonpath))
    return subprocess.run([sys.executable, "-m", "labelgen.cli", *args], capture_output=True, text=True,
                          env=env, cwd=cwd, timeout=120)


def test_the_example_plugin_installs_lists_and_labels(plugin_site, demo_root, tmp_path):
    listed = _labelgen(["teachers"], plugin_site, tmp_path)
    assert listed.returncode == 0, listed.stderr
    lines = listed.stdout.splitlines()
    ramp = next(line for line in lines if line.startswith("  vertical-ramp "))
    box = next(line for line in lines if line.startswith("  centre-box "))
    assert ramp.endswith(f"[{ORIGIN}]") and "STAND-IN" in ramp
    assert box.endswith(f"[{ORIGIN}]") and "STAND-IN" in box
    assert "      far=float  pseudo-depth of the top row (> near); default 50.0; must be in (0, 1000]" in lines
    assert "      fraction=float  kept share of the box's width and height; default 0.6; must be in (0, 1]" in lines
    assert lines.index("Segmenters (--segmenter)") < lines.index(box)  # each under its role
    assert lines.index(ramp) < lines.index("Segmenters (--segmenter)")
    assert "BROKEN" not in listed.stdout and "Plugin warnings" not in listed.stdout

    out = tmp_path / "shards"
    run = ["-q", "run", str(demo_root), "--out", str(out), "--window", "4", "--stride", "2"]
    done = _labelgen([*run, "--depth", "vertical-ramp:far=80", "--segmenter", "centre-box:fraction=0.5"], plugin_site, tmp_path)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "1 done, 0 skipped, 0 failed" in done.stdout
    shard = out / "DEMO-01.h5"
    valid = _labelgen(["validate", "--deep", str(shard)], plugin_site, tmp_path)
    assert valid.returncode == 0, valid.stdout
    inspected = _labelgen(["inspect", str(shard)], plugin_site, tmp_path)
    assert "vertical-ramp" in inspected.stdout and "centre-box" in inspected.stdout and "[STAND-IN]" in inspected.stdout
    assert "class labelgen_example_plugin.depth:VerticalRampDepth" in inspected.stdout  # which code made the labels
    assert "class labelgen_example_plugin.segment:CentreBoxSegmenter" in inspected.stdout

    # The same classes named by module path, without the installed plugin: the same configuration,
    # so the shard is up to date (a teacher is known by its name and options, not by where it came from).
    by_path = _labelgen([*run, "--depth", "labelgen_example_plugin.depth:VerticalRampDepth:far=80",
                         "--segmenter", "labelgen_example_plugin.segment:CentreBoxSegmenter:fraction=0.5"],
                        PLUGIN / "src", tmp_path)
    assert by_path.returncode == 0, by_path.stdout + by_path.stderr
    assert "0 done, 1 skipped" in by_path.stdout

    # Options are checked by the plugin's declarations, before anything runs.
    bad = _labelgen([*run, "--depth", "vertical-ramp:far=1", "--segmenter", "centre-box"], plugin_site, tmp_path)
    assert bad.returncode == 2 and "error: teacher 'vertical-ramp': option far=1 must be > near=2" in bad.stderr
