"""``labelgen`` command line: a thin shell over the Python API."""

from __future__ import annotations

import json
import logging
import sys
from pathlib import Path

import click

from labelgen import __version__
from labelgen.cli_consume import export_coco_command, preview_command
from labelgen.errors import LabelgenError

log = logging.getLogger("labelgen")


class _Group(click.Group):
    """Turns labelgen's own errors, and OS errors such as a full disk (which name their file),
    into one clear line and exit status 2, no traceback."""

    def invoke(self, ctx: click.Context):
        try:
            return super().invoke(ctx)
        except (LabelgenError, OSError) as exc:
            click.secho(f"error: {exc}", err=True, fg="red")
            ctx.exit(2)


def _setup_logging(verbose: int, quiet: bool) -> None:
    level = logging.WARNING if quiet else (logging.DEBUG if verbose > 1 else logging.INFO)
    logging.basicConfig(level=level, format="%(levelname)s %(message)s", stream=sys.stderr, force=True)


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 100})
@click.version_option(__version__, prog_name="labelgen")
@click.option("-v", "--verbose", count=True, help="More log output (-vv for debug).")
@click.option("-q", "--quiet", is_flag=True, help="Only warnings and errors.")
def main(verbose: int, quiet: bool) -> None:
    """Offline teacher labels for depth-aware multi-object tracking (DepTR-MOT).

    For every MOT sequence, runs a depth teacher over sliding windows of frames and a
    box-prompted segmenter on every ground-truth box, and writes per-instance soft depth
    labels (the depth averaged over the instance mask) and dense teacher feature maps into
    one HDF5 shard per sequence.

    \b
    Typical use:
      labelgen datasets /data/MOT17                 # what is there, what is wrong
      labelgen teachers                             # available teachers and options
      labelgen run /data/MOT17/train --out shards --depth vda:checkpoint=vda_vits.pth,size=vits \\
          --segmenter sam2:model=/models/sam2.1-hiera-tiny --window 32 --stride 16 --features layer_4
      labelgen inspect shards/MOT17-02-FRCNN.h5
      labelgen validate shards/*.h5
    """
    _setup_logging(verbose, quiet)


def _filter_options(fn):
    """The ingestion options shared by ``datasets`` and ``run``."""
    options = [
        click.option("--seqmap", type=click.Path(path_type=Path), help="TrackEval seqmap (header 'name', one sequence per line)."),
        click.option("--sequences", help="Comma-separated sequence names to restrict to."),
        click.option("--keep-ignored", is_flag=True, help="Keep gt rows with flag 0 (dropped by default)."),
        click.option("--classes", help="Comma-separated class ids to keep (default: all; MOT17 1 = pedestrian)."),
        click.option("--min-visibility", type=float, default=0.0, show_default=True, help="Drop boxes less visible than this."),
        click.option("--min-size", type=float, default=0.0, show_default=True, help="Drop boxes narrower or shorter than this (pixels, after clipping)."),
        click.option("--strict", is_flag=True, help="Fail on any data problem (e.g. seqLength beyond the images on disk) instead of reporting it."),
    ]
    for option in reversed(options):
        fn = option(fn)
    return fn


def _box_filter(keep_ignored: bool, classes: str | None, min_visibility: float, min_size: float):
    from labelgen.errors import ConfigError
    from labelgen.mot import BoxFilter

    try:
        wanted = frozenset(int(c) for c in classes.split(",")) if classes else None
    except ValueError:
        raise ConfigError(f"--classes expects comma-separated integers, got {classes!r}") from None
    return BoxFilter(keep_ignored, wanted, min_visibility, min_size)


def _names(text: str | None) -> list[str] | None:
    return [s.strip() for s in text.split(",") if s.strip()] if text else None


@main.command()
@click.argument("root", type=click.Path(path_type=Path))
@_filter_options
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
def datasets(root: Path, seqmap, sequences, keep_ignored, classes, min_visibility, min_size, strict, as_json) -> None:
    """Summarise the MOT sequences under ROOT.

    ROOT is a dataset root with train/ val/ test/ split folders, one split folder, or one
    sequence folder (with seqinfo.ini). Per sequence: frames on disk vs seqLength, image
    size, gt rows kept and dropped (by reason), classes, and problems found.
    """
    from labelgen.mot import Sequence, discover
    from labelgen.mot.images import image_size

    flt = _box_filter(keep_ignored, classes, min_visibility, min_size)
    summaries = []
    for path in discover(root, seqmap, _names(sequences)):
        seq = Sequence.open(path, flt, strict=strict)
        info = seq.summary()
        width, height = image_size(seq.image_paths[0])
        if (width, height) != seq.size:
            info["problems"].append(f"{seq.image_paths[0]}: image is {width}x{height}, seqinfo.ini says {seq.size[0]}x{seq.size[1]}")
        summaries.append(info)
    if as_json:
        click.echo(json.dumps(summaries, indent=2))
        return
    for info in summaries:
        split = f" [{info['split']}]" if info["split"] else ""
        click.secho(f"{info['name']}{split}", bold=True)
        frames_note = "" if info["frames_on_disk"] == info["seq_length"] else "  <-- differs"
        click.echo(f"  frames       {info['frames_on_disk']} on disk, seqLength {info['seq_length']}{frames_note}")
        click.echo(f"  images       {info['size']} @ {info['frame_rate']:g} fps, numbered by {info['numbering']}")
        if not info["has_gt"]:
            click.echo("  gt           none (test split?): the label job skips this sequence")
        else:
            click.echo(f"  gt rows      {info['rows_total']} total, {info['rows_kept']} kept in {info['frames_with_boxes']} frames")
            for reason, n in info["dropped"].items():
                click.echo(f"    dropped    {n:>6}  {reason}")
            click.echo("  classes      " + ", ".join(f"{k}: {v}" for k, v in info["classes_seen"].items()))
            click.echo("  kept classes " + (", ".join(f"{k}: {v}" for k, v in info["classes_kept"].items()) or "none"))
        for problem in info["problems"]:
            click.secho(f"  problem      {problem}", fg="yellow")
    total_kept = sum(i["rows_kept"] for i in summaries)
    click.echo(f"{len(summaries)} sequence(s), {total_kept} gt rows kept")


@main.command()
def teachers() -> None:
    """List the depth teachers and segmenters, with their options.

    Give a teacher on the command line as NAME or NAME:key=value,key=value, e.g.
    --depth file:dir=depth,scale=0.001 or --segmenter grabcut:iterations=5.
    """
    from teachers import registry

    for role, title in ((registry.DEPTH, "Depth teachers (--depth)"), (registry.SEGMENTER, "Segmenters (--segmenter)")):
        click.secho(title, bold=True)
        for entry in registry.entries(role):
            cls = entry.load_class()
            extra = ""
            if role == registry.DEPTH:
                feats = ", ".join(getattr(cls, "feature_strides", {}) or {})
                extra = f" [features: {feats}]" if feats else ""
            click.echo(f"  {entry.name:<18} {cls.description}{extra}")
            for key, opt in cls.options.items():
                choices = f" ({'|'.join(opt.choices)})" if opt.choices else ""
                default = "required" if opt.default is None else f"default {opt.default}"
                click.echo(f"      {key}={opt.type.__name__}{choices}  {opt.help}; {default}")


@main.command()
@click.argument("root", type=click.Path(path_type=Path))
@click.option("--out", "out_dir", required=True, type=click.Path(path_type=Path), help="Output folder: one <sequence>.h5 per sequence.")
@click.option("--depth", default="groundplane", show_default=True, help="Depth teacher spec: NAME[:key=value,...] (see `labelgen teachers`).")
@click.option("--segmenter", default="occluder", show_default=True, help="Segmenter spec: NAME[:key=value,...].")
@click.option("--window", type=int, default=8, show_default=True, help="Frames per depth-teacher window (B).")
@click.option("--stride", type=int, default=4, show_default=True, help="Frames between window starts (S).")
@click.option("--features", help="Comma-separated teacher feature maps to store (e.g. layer_2,layer_3,layer_4).")
@click.option("--save-depth", is_flag=True, help="Also store the stitched depth map of every frame (float16).")
@click.option("--keep-overlaps", is_flag=True, help="Let overlapping masks share pixels (default: the nearest instance takes them).")
@click.option("--device", default="cpu", show_default=True, type=click.Choice(["cpu", "cuda"]), help="Where teachers run.")
@click.option("--depth-compression", default="gzip", show_default=True, type=click.Choice(["gzip", "lzf", "none"]), help="HDF5 compression of --save-depth maps (gzip and lzf need no plugin).")
@click.option("--feature-compression", default="none", show_default=True, type=click.Choice(["gzip", "lzf", "none"]), help="HDF5 compression of feature maps (float16 features barely compress; gzip reads ~10x slower).")
@click.option("--feature-dtype", default="float16", show_default=True, type=click.Choice(["float16", "float32"]), help="Storage type of feature maps (float32: exact teacher output, twice the bytes).")
@click.option("--decode-workers", type=int, default=2, show_default=True, help="Threads decoding the next window's images while the teacher runs (0: none).")
@click.option("--profile", default="default", show_default=True, type=click.Choice(["default", "deptr-mot"]),
              help="Whose conventions the supervision follows. default: labelgen's B/S windows stitched into one depth "
                   "per frame, official VDA preprocessing, masks cut to their box. deptr-mot: exactly what the DepTR-MOT "
                   "training code computes online, per training clip (see README, 'Profiles').")
@click.option("--clip-length", type=int, default=4, show_default=True, help="deptr-mot: frames per training clip (L, the trainer's window_len).")
@click.option("--clip-interval", type=int, default=2, show_default=True, help="deptr-mot: frame positions between a clip's frames (K, window_interval).")
@click.option("--trainer-input", "trainer_inputs", default="480x2048,native", show_default=True,
              help="deptr-mot: comma-separated trainer input sizes, HxW or 'native' (the authors train epochs 0-71 at 480x2048, 72-79 native).")
@click.option("--feature-format", default="loss-ready", show_default=True, type=click.Choice(["loss-ready", "raw", "both"]),
              help="deptr-mot: store features resampled for the alignment loss (loss-ready, ~2.6x smaller at 480x2048), raw, or both.")
@click.option("--force", is_flag=True, help="Redo shards that are already complete with the same configuration.")
@click.option("--summary-json", type=click.Path(path_type=Path), help="Also write the run summary as JSON here.")
@_filter_options
def run(root, out_dir, depth, segmenter, window, stride, features, save_depth, keep_overlaps, device,
        depth_compression, feature_compression, feature_dtype, decode_workers, profile, clip_length, clip_interval, trainer_inputs,
        feature_format, force, summary_json, seqmap, sequences, keep_ignored, classes, min_visibility, min_size, strict) -> None:
    """Write soft depth labels (and teacher features) for every sequence under ROOT.

    Sequences without gt (test splits) are skipped with a message; a complete shard with the
    same configuration is skipped (use --force to redo it). Shards are written under a
    temporary name and renamed only when complete.
    """
    from labelgen.pipeline import RunConfig, run_dataset, summary_dict

    config = RunConfig(
        depth=depth,
        segmenter=segmenter,
        window=window,
        stride=stride,
        features=tuple(_names(features) or ()),
        save_depth=save_depth,
        keep_overlaps=keep_overlaps,
        depth_compression=depth_compression,
        feature_compression=feature_compression,
        feature_dtype=feature_dtype,
        box_filter=_box_filter(keep_ignored, classes, min_visibility, min_size),
        profile=profile,
        clip_length=clip_length,
        clip_interval=clip_interval,
        trainer_inputs=tuple(_names(trainer_inputs) or ()),
        feature_format=feature_format,
    )
    summary = run_dataset(
        root, out_dir, config, device=device, seqmap=seqmap, sequences=_names(sequences),
        strict=strict, force=force, decode_workers=decode_workers, progress=sys.stderr.isatty() or log.isEnabledFor(logging.INFO),
    )
    for result in summary.results:
        if result.status != "done":
            color = "red" if result.status == "failed" else "yellow"
            click.secho(f"{result.status:<8} {result.name}: {result.reason}", fg=color)
    click.echo(
        f"sequences: {summary.count('done')} done, {summary.count('skipped')} skipped, {summary.count('failed')} failed; "
        f"{summary.frames} frames, {summary.instances} instances, {summary.flagged} flagged -> {out_dir}"
    )
    if summary_json:
        summary_json.write_text(json.dumps(summary_dict(summary), indent=2))
    if summary.count("failed"):
        sys.exit(1)


@main.command()
@click.argument("shard", type=click.Path(exists=True, path_type=Path))
def inspect(shard: Path) -> None:
    """Print a summary of SHARD: provenance, sizes, label statistics, flags."""
    import numpy as np

    from labelgen.labels import FLAG_NAMES
    from labelgen.shard.reader import open_shard

    with open_shard(shard) as s:
        a = s.attrs
        inst = s.instances
        click.secho(f"{shard}  (schema v{a.get('schema_version')}, labelgen {a.get('labelgen_version')})", bold=True)
        click.echo(f"  sequence     {a.get('sequence')}  ({a.get('dataset')})  {a.get('image_size')[0]}x{a.get('image_size')[1]}")
        if s.profile == "deptr-mot":
            clips = s.clip_rows
            click.echo(
                f"  frames       {s.num_frames}; profile deptr-mot: {clips.shape[0]} clips of {a.get('clip_length')} frames "
                f"{a.get('clip_interval')} apart"
            )
        else:
            click.echo(
                f"  frames       {s.num_frames}, window {a.get('window')} stride {a.get('stride')}, "
                f"{len(a.get('window_scale', []))} windows (profile {s.profile})"
            )
        for role in ("depth", "segmenter"):
            t = a["teachers"][role]
            tag = "  [STAND-IN]" if t.get("stand_in") else ""
            opts = ",".join(f"{k}={v}" for k, v in t.get("options", {}).items())
            click.echo(f"  {role:<12} {t['name']}{':' + opts if opts else ''}{tag}")
            for path, digest in t.get("checkpoints", {}).items():
                click.echo(f"               checkpoint {path}  sha256 {digest[:16]}...")
        click.echo(f"  depth kind   {a['depth_kind']}, normalisation [{a['depth_norm_low']:.4g}, {a['depth_norm_high']:.4g}]")
        depth = inst["depth"]
        n = depth.shape[0]
        click.echo(f"  instances    {n} ({n / max(s.num_frames, 1):.1f} per frame), {np.unique(inst['track_id']).size} tracks")
        if n:
            q = np.nanpercentile(depth, [0, 25, 50, 75, 100])
            click.echo("  depth        min {:.4g}  q25 {:.4g}  median {:.4g}  q75 {:.4g}  max {:.4g}".format(*q))
            click.echo(f"  mask pixels  median {int(np.median(inst['mask_pixels']))}")
            for bit, name in FLAG_NAMES.items():
                k = int(np.count_nonzero(inst["flags"] & bit))
                click.echo(f"  flag {name:<18} {k:>6} ({100 * k / n:.1f}%)")
        for name in s.trainer_inputs:
            trainer = s.trainer(name)
            height, width = trainer.input_hw
            targets = trainer.targets["depth"]
            empty = int(np.count_nonzero(trainer.mask_area == 0))
            click.echo(
                f"  trainer      {name} ({height}x{width}): {targets.size} clip targets, "
                f"median {np.median(targets) if targets.size else float('nan'):.4g}, {empty} empty masks (target 0)"
            )
            for kind in ("aligned", "features"):
                for feature in trainer.feature_names(kind):
                    ds = trainer.group[f"{kind}/{feature}"]
                    click.echo(f"               {kind} {feature} {tuple(ds.shape)} {ds.dtype}")
        if s.has_depth:
            click.echo(f"  depth maps   {tuple(s.h5['depth'].shape)} float16")
        for name in s.feature_names:
            ds = s.h5[f"features/{name}"]
            click.echo(f"  feature      {name} {tuple(ds.shape)} float16, stride {s.feature_stride(name):g}, {ds.compression or 'uncompressed'}")
        click.echo(f"  file size    {shard.stat().st_size / 1e6:.2f} MB ({shard.stat().st_size / max(s.num_frames, 1) / 1e3:.1f} kB per frame)")


@main.command()
@click.argument("shards", nargs=-1, required=True, type=click.Path(path_type=Path))
def validate(shards: tuple[Path, ...]) -> None:
    """Check each SHARD against its schema (schemas/shard_v<N>.json); exit 1 if any is invalid."""
    from labelgen.shard.validate import validate_shard

    bad = 0
    for shard in shards:
        errors = validate_shard(shard) if shard.exists() else ["no such file"]
        if errors:
            bad += 1
            click.secho(f"INVALID {shard}", fg="red")
            for e in errors:
                click.echo(f"  - {e}")
        else:
            click.secho(f"ok      {shard}", fg="green")
    if bad:
        sys.exit(1)


@main.command()
@click.option("--out", "out_dir", default="demo_out", show_default=True, type=click.Path(path_type=Path), help="Where the sample and its shards go.")
@click.option("--frames", "num_frames", default=24, show_default=True, help="Frames of the synthetic sequence.")
@click.option("--seed", default=0, show_default=True, help="Random seed of the synthetic scene.")
def demo(out_dir: Path, num_frames: int, seed: int) -> None:
    """The embedded default job: a synthetic sequence with exact depth and masks is labelled
    with exact depth and each stand-in segmenter; prints each one's soft-label error."""
    from labelgen.demo import format_table, run_demo

    rows = run_demo(out_dir, num_frames=num_frames, seed=seed, progress=False)
    click.echo(f"Synthetic sequence: {out_dir / 'data'}   (depth teacher: file = exact metric depth)")
    click.echo("Soft-label error against the exact labels (mean true depth over the visible mask):")
    click.echo(format_table(rows))
    click.echo(f"Shards: {out_dir / 'shards'}/<segmenter>/DEMO-01.h5   (try: labelgen inspect {rows[-2].shard})")


main.add_command(export_coco_command)
main.add_command(preview_command)

if __name__ == "__main__":
    main()
