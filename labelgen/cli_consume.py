"""The shard-consuming commands ``labelgen export-coco`` and ``labelgen preview``.

Plain click commands; the main group registers them with ``main.add_command(...)`` and turns
the :class:`~labelgen.errors.LabelgenError` they raise into one ``error:`` line (exit status 2).
"""

from __future__ import annotations

from pathlib import Path

import click

from labelgen.atomic import atomic_write
from labelgen.errors import ShardError


def _shard_paths(inputs: tuple[Path, ...]) -> list[Path]:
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


@click.command("export-coco")
@click.argument("shards", nargs=-1, required=True, type=click.Path(exists=True, path_type=Path))
@click.option("--out", "out_file", required=True, type=click.Path(dir_okay=False, path_type=Path),
              help="COCO JSON file to write (written to a temp file, then renamed).")
def export_coco_command(shards: tuple[Path, ...], out_file: Path) -> None:
    """Export SHARDS (files or folders of *.h5) as one COCO-with-depth JSON file.

    Images are named <sequence>/<image path in the sequence>, relative to the split folder;
    each annotation carries track_id, depth, depth_norm (0 = near), flags and the booleans
    depth_valid / depth_norm_valid (where false the value is the placeholder 0.0; the file
    holds no null). info.sequences gives each sequence's depth_kind and profile; info.depth_kind
    and info.profile are the shared value or "mixed" (explained in info.notes).
    """
    from labelgen.export import export_coco

    coco = export_coco(_shard_paths(shards), out_file)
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
    from labelgen.plotting import plot_frame
    from labelgen.shard.reader import open_shard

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
        fig = plot_frame(sh, row, image_root=image_root)
    with atomic_write(out_file) as partial:
        fig.savefig(partial, dpi=dpi, format="png")
    width, height = (int(v) for v in fig.get_size_inches() * dpi)  # what Agg renders: truncated
    click.echo(f"wrote {out_file} ({width}x{height} px)")
