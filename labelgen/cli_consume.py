"""The shard-consuming commands ``labelgen export-coco`` and ``labelgen preview``.

Plain click commands; the main group registers them with ``main.add_command(...)`` and turns
the :class:`~labelgen.errors.LabelgenError` they raise into one ``error:`` line (exit status 2).
"""

from __future__ import annotations

from pathlib import Path

import click

from labelgen.atomic import atomic_write
from labelgen.errors import ShardError


def shard_paths(inputs: tuple[Path, ...]) -> list[Path]:
    """Shard files, a folder standing for the ``*.h5`` files in it (sorted)."""
    paths: list[Path] = []
    for item in inputs:
        if item.is_dir():
            found = sorted(item.glob("*.h5"))
            if not found:
                raise click.BadParameter(f"{item}: folder holds no *.h5 shard", param_hint="SHARDS")
            paths += found
        else:
            paths.append(item)
    return paths


def _check_boxes(shard, row: int) -> None:
    """Refuse to draw boxes a corrupt shard holds (non-finite, or far beyond the image: matplotlib
    fails on those with an internal error)."""
    import numpy as np

    from labelgen.shard.reader import shard_image_size

    if not 0 <= row < shard.num_frames:
        return  # plot_frame says so
    width, height = shard_image_size(shard.attrs, shard.path)
    box = np.asarray(shard.frame_instances(row)["box"], np.float64).reshape(-1, 4)
    bad = ~np.all(np.isfinite(box), axis=1)
    with np.errstate(invalid="ignore"):
        bad |= (box[:, 0] < -1) | (box[:, 1] < -1) | (box[:, 2] < 0) | (box[:, 3] < 0)
        bad |= (box[:, 0] + box[:, 2] > width + 1) | (box[:, 1] + box[:, 3] > height + 1)
    if bad.any():
        frame = int(shard.frames["frame"][row])
        raise ShardError(
            f"{shard.path}: frame {frame}: {int(bad.sum())} of {len(box)} boxes in instances/box are not finite or "
            f"lie beyond the {width}x{height} image (`labelgen validate` reports it)"
        )


@click.command("export-coco")
@click.argument("shards", nargs=-1, required=True, type=click.Path(exists=True, path_type=Path))
@click.option("--out", "out_file", required=True, type=click.Path(dir_okay=False, path_type=Path),
              help="COCO JSON file to write (written to a temp file, then renamed).")
@click.option("--image-root", type=click.Path(path_type=Path), default=None,
              help="Split folder containing <sequence>/ that the file names are relative to, checked to hold every "
                   "image (default: each shard's recorded source folder's parent).")
def export_coco_command(shards: tuple[Path, ...], out_file: Path, image_root: Path | None) -> None:
    """Export SHARDS (files or folders of *.h5) as one COCO-with-depth JSON file.

    Images are named <sequence>/<image path in the sequence>, relative to the split folder;
    each annotation carries track_id, depth, depth_norm (0 = near), flags and the booleans
    depth_valid / depth_norm_valid (where false the value is the placeholder 0.0; the file
    holds no null). info.sequences gives each sequence's depth_kind and profile; info.depth_kind
    and info.profile are the shared value or "mixed" (explained in info.notes).
    """
    from labelgen.atomic import check_output_file
    from labelgen.export import export_coco

    check_output_file(out_file, "--out", ".json")
    coco = export_coco(shard_paths(shards), out_file, image_root)
    for note in coco["info"]["notes"]:
        if "file names not checked" in note:
            click.secho(f"warning: {note}", fg="yellow", err=True)
    click.echo(
        f"wrote {out_file}: {len(coco['images'])} images, {len(coco['annotations'])} annotations, "
        f"{len(coco['categories'])} categories from {len(coco['info']['sequences'])} sequences"
    )


@click.command("preview")
@click.argument("shard", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option("--frame", "frame", type=int, default=None,
              help="gt frame number (1-based, as in gt.txt); default: the shard's first frame.")
@click.option("--out", "out_file", required=True, type=click.Path(dir_okay=False, path_type=Path),
              help="PNG file to write.")
@click.option("--image-root", type=click.Path(exists=True, file_okay=False, path_type=Path), default=None,
              help="Split folder containing <sequence>/ (default: the shard's recorded source folder).")
@click.option("--dpi", type=click.IntRange(min=10), default=100, show_default=True, help="Pixels per inch.")
def preview_command(shard: Path, frame: int | None, out_file: Path, image_root: Path | None, dpi: int) -> None:
    """Draw one frame of SHARD (boxes coloured by soft depth, depth map beside) to a PNG."""
    from labelgen.atomic import check_output_file
    from labelgen.plotting import plot_frame
    from labelgen.shard.reader import open_shard

    check_output_file(out_file, "--out", ".png")
    with open_shard(shard) as sh:
        if frame is None:
            row = 0
        else:
            try:
                row = sh.frame_index(frame)
            except KeyError:
                numbers = sh.frames["frame"]
                has = f"frames {int(numbers.min())}..{int(numbers.max())}" if numbers.size else "no frames"
                raise ShardError(f"{shard}: no frame {frame} (the shard has {has})") from None
        _check_boxes(sh, row)
        fig = plot_frame(sh, row, image_root=image_root)
    with atomic_write(out_file) as partial:
        fig.savefig(partial, dpi=dpi, format="png")
    width, height = (int(v) for v in fig.get_size_inches() * dpi)  # what Agg renders: truncated
    click.echo(f"wrote {out_file} ({width}x{height} px)")


class _QACommand(click.Command):
    """``labelgen qa --help`` lists every metric a --fail-on rule can name (imported only for the help)."""

    def format_epilog(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        from labelgen.qa import default_gates_help, metrics_help

        formatter.write_paragraph()
        formatter.write("Metrics (for --fail-on; each is computed per sequence and per dataset: pooled, or the\n"
                        "largest / smallest of its sequences where it says so):\n")
        formatter.write(metrics_help() + "\n")
        formatter.write_paragraph()
        formatter.write("Default gates (labelgen/health.py: degenerate labels), applied with or without --fail-on\n"
                        "(--no-default-gates turns them off); each is checked like a --fail-on rule:\n")
        formatter.write(default_gates_help() + "\n")
        formatter.write_paragraph()
        formatter.write("Exit status: 0 every rule holds (or none given); 1 a default gate or a --fail-on rule is\n"
                        "broken (each one is printed with its value and sequence); 2 bad input: a missing file, a\n"
                        "file that is not a shard, a bad --fail-on rule (one 'error:' line).\n")


def _qa_inputs(inputs: tuple[Path, ...]) -> list[Path]:
    """Shard files, a folder standing for its ``*.h5`` files; a missing path is one ShardError line."""
    paths: list[Path] = []
    for item in inputs:
        if item.is_dir():
            found = sorted(item.glob("*.h5"))
            if not found:
                raise ShardError(f"{item}: folder holds no *.h5 shard")
            paths += found
        elif item.exists():
            paths.append(item)
        else:
            raise ShardError(f"{item}: no such file")
    return paths


@click.command("qa", cls=_QACommand)
@click.argument("shards", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("--out", "out_dir", required=True, type=click.Path(path_type=Path),
              help="Report folder: report.html (self-contained, opens from disk) and summary.json.")
@click.option("--fail-on", "fail_on", default=None, metavar="RULES",
              help='Comma-separated rules METRIC>VALUE (or >=, <, <=), e.g. "empty_mask_rate>0.05,boundary_jump_p95>0.1": '
                   "exit 1 if any sequence or dataset breaks one. Checked together with the default gates.")
@click.option("--no-default-gates", "no_default_gates", is_flag=True, default=False,
              help="Do not apply the default gates that fail degenerate labels (a constant or all-zero teacher, labels "
                   "that do not vary, most labels at a clamp, frozen tracks, no usable label; listed below).")
@click.option("--image-root", type=click.Path(path_type=Path), default=None,
              help="Split folder containing <sequence>/ for the outlier thumbnails (default: each shard's source folder).")
@click.option("--thumbnails", type=click.IntRange(min=0, max=20), default=20, show_default=True,
              help="Outliers per criterion drawn as a crop of their frame (0: none; no image is read).")
@click.option("--feature-frames", type=click.IntRange(min=0), default=8, show_default=True,
              help="Frames per shard whose stored feature maps are read for norms and NaN/Inf counts.")
def qa_command(shards: tuple[Path, ...], out_dir: Path, fail_on: str | None, no_default_gates: bool,
               image_root: Path | None, thumbnails: int, feature_frames: int) -> None:
    """Check the labels in SHARDS (files or folders of *.h5) before training on them.

    Writes REPORT_DIR/report.html and summary.json: per dataset and per sequence, coverage
    (flag rates, labels without depth, stand-in teachers), temporal consistency of each track's
    label, window seams (deptr-mot: spread across clips), geometry sanity (lower boxes nearer),
    mask quality, label health (degenerate labels), outliers with thumbnails and their
    (sequence, frame, track) for `labelgen preview`, and feature-map norms. Streams over the
    shards, reading their instance tables. The default gates fail degenerate labels even without
    --fail-on (see below; --no-default-gates turns them off).
    """
    import sys

    from labelgen.errors import ConfigError
    from labelgen.qa import METRICS, parse_rules, run_qa

    rules = parse_rules(fail_on)  # a bad rule is an error before any shard is read
    if out_dir.exists() and not out_dir.is_dir():
        raise ConfigError(f"--out {out_dir}: is a file, not a folder")
    if image_root is not None and not image_root.is_dir():
        raise ConfigError(f"--image-root {image_root}: no such folder")
    paths = _qa_inputs(shards)
    result = run_qa(paths, out_dir, rules, image_root=image_root, thumbnails=thumbnails, feature_frames=feature_frames,
                    default_gates=not no_default_gates)
    sequences = sum(len(d.sequences) for d in result.datasets)
    instances = sum(d.instances for d in result.datasets)
    click.echo(f"qa: {len(result.datasets)} dataset(s), {sequences} sequence(s), {instances:,} instances "
               f"in {result.seconds:.1f} s -> {result.report}, {result.summary}")
    columns = ("instances", "empty_mask_rate", "no_depth_rate", "label_spread", "saturated_rate", "temporal_change_p95",
               "track_change_ratio", "boundary_jump_ratio", "clip_spread_p95", "geometry_corr_median", "mask_fill_median")
    width = max([len(q.sequence) for d in result.datasets for q in d.sequences] + [8])
    click.echo(f"{'sequence':<{width}} " + " ".join(f"{METRICS[c].short:>{max(len(METRICS[c].short), 9)}}" for c in columns))
    for d in result.datasets:
        for name, values in [(q.sequence, q.metrics) for q in d.sequences] + ([(f"[{d.name}]", d.metrics)] if len(d.sequences) > 1 else []):
            click.echo(f"{name:<{width}} " + " ".join(
                f"{METRICS[c].format(values.get(c)):>{max(len(METRICS[c].short), 9)}}" for c in columns))
    for d in result.datasets:
        for q in d.sequences:
            for line in q.problems:
                click.secho(f"degenerate labels: {q.sequence}: {line}", fg="yellow")
    for violation in result.violations:
        click.secho(violation.line(), fg="red")
    for res in result.rules:
        if not res.checked:
            what = "default gate" if res.rule.default else "rule"
            click.secho(f"{what} {res.rule}: not checked, no sequence has a value for {res.rule.metric}", fg="yellow")
    if result.verdict == "fail":
        click.secho(f"verdict: {result.verdict_line()}", fg="red", bold=True)
        sys.exit(1)
    click.secho(f"verdict: {result.verdict_line()}", fg="green")
