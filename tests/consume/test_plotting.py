"""Plots return figures; ``labelgen preview`` writes a PNG of the expected size."""

from __future__ import annotations

import cv2
import matplotlib
import numpy as np
import pytest
from click.testing import CliRunner

matplotlib.use("Agg")

from matplotlib.figure import Figure  # noqa: E402

from consume_shards import write_shard  # noqa: E402
from labelgen.cli import main  # noqa: E402
from labelgen.errors import ShardError  # noqa: E402
from labelgen.plotting import plot_distributions, plot_frame, plot_track  # noqa: E402
from labelgen.shard.reader import open_shard  # noqa: E402


def texts(fig: Figure) -> str:
    return " ".join(t.get_text() for ax in fig.axes for t in ax.texts)


def image_shown(fig: Figure) -> bool:
    return bool(fig.axes[0].images)


def test_plot_frame_finds_the_image_through_source_or_image_root(shard_set):
    with_source = plot_frame(shard_set.shards[0], 2)  # SEQ-A's source folder exists
    assert isinstance(with_source, Figure) and image_shown(with_source)
    assert "image not found" not in texts(with_source)
    with_root = plot_frame(shard_set.shards[1], 0, image_root=shard_set.split)
    assert image_shown(with_root)
    with_map = plot_frame(shard_set.shards[1], 0, image_root={"SEQ-B": shard_set.split / "SEQ-B"})
    assert image_shown(with_map)


def test_plot_frame_without_image_or_depth(shard_set, tmp_path):
    blank = plot_frame(shard_set.shards[1], 1)  # SEQ-B's recorded source has moved
    assert not image_shown(blank) and "image not found: pass image_root" in texts(blank)
    with open_shard(shard_set.shards[1]) as shard:
        assert len(blank.axes[0].patches) == int(shard.frames["instance_count"][1])
    bare = write_shard(tmp_path / "BARE.h5", "BARE", 2, features={}, depth=False)
    no_depth = plot_frame(bare, 0)
    assert "no depth maps in this shard" in texts(no_depth)


def test_plot_track_and_distributions(shard_set):
    with open_shard(shard_set.shards[0]) as shard:
        track = int(shard.instances["track_id"][0])
        fig = plot_track(shard, track)
        assert isinstance(fig, Figure) and len(fig.axes) == 2
        rows = int(np.count_nonzero(shard.instances["track_id"] == track))
        assert len(fig.axes[0].lines[0].get_xdata()) == rows
    dist = plot_distributions(shard_set.shards[0])
    assert isinstance(dist, Figure) and len(dist.axes) == 4


def test_bad_frame_or_track(shard_set):
    with pytest.raises(ShardError, match=r"no frame row 7 \(the shard has rows 0..6\)"):
        plot_frame(shard_set.shards[0], 7)
    with pytest.raises(ShardError, match="no track 1000 "):
        plot_track(shard_set.shards[0], 1000)


@pytest.mark.parametrize("dpi", [50, 80])
def test_preview_writes_a_png(shard_set, tmp_path, dpi):
    out = tmp_path / "preview" / "frame.png"
    args = ["preview", str(shard_set.shards[1]), "--frame", "2", "--out", str(out), "--image-root", str(shard_set.split), "--dpi", str(dpi)]
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 0, result.output
    image = cv2.imread(str(out), cv2.IMREAD_UNCHANGED)
    assert image is not None
    height, width = image.shape[:2]
    assert f"({width}x{height} px)" in result.output
    np.testing.assert_allclose([width, height], plot_frame(shard_set.shards[1], 1).get_size_inches() * dpi, atol=1)
    assert [p.name for p in out.parent.iterdir()] == ["frame.png"]


def test_preview_unknown_frame(shard_set, tmp_path):
    out = tmp_path / "frame.png"
    result = CliRunner().invoke(main, ["preview", str(shard_set.shards[1]), "--frame", "9", "--out", str(out)])
    assert result.exit_code == 2
    assert "no frame 9 (the shard has frames 1..3)" in result.output
    assert not out.exists()


def test_preview_of_a_real_mot17_frame(mot17_mini, tmp_path):
    from labelgen.pipeline import DefaultProfile, RunConfig, run_dataset

    config = RunConfig(depth="groundplane", segmenter="ellipse", save_depth=True, profile=DefaultProfile(window=2, stride=1))
    shard = run_dataset(mot17_mini, tmp_path / "shards", config, progress=False).results[0].path
    out = tmp_path / "frame.png"
    result = CliRunner().invoke(main, ["preview", str(shard), "--out", str(out), "--dpi", "40"])  # image via ``source``
    assert result.exit_code == 0, result.output
    fig = plot_frame(shard, 0)
    assert cv2.imread(str(out)).shape[:2] == (197, 560)  # 14 x (7 * 1080 / 1920 + 1) inches at 40 dpi
    assert image_shown(fig) and "image not found" not in texts(fig)
