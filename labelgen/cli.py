"""``labelgen`` command line: a thin shell over the Python API."""

from __future__ import annotations

import json
import logging
import os
import sys
from pathlib import Path

import click

from labelgen import __version__
from labelgen.cli_consume import export_coco_command, preview_command, qa_command, shard_paths
from labelgen.cli_options import EXIT_FAILED, EXIT_STORAGE, EXIT_USAGE, box_filter, count, filter_options, names
from labelgen.cli_run import run_command, status_command
from labelgen.errors import LabelgenError
from labelgen.labels import FLAGGED_MEANING
from labelgen.profiles import profile_names

log = logging.getLogger("labelgen")


_EXIT_CODES_EPILOG = """\b
Exit codes:
  0    success
  1    run: a sequence failed (the others were done); validate: a shard is invalid;
       qa: a --fail-on rule is broken; status: the job is not complete
  2    usage, configuration or data error (one line naming the option or file)
  3    output storage failed: disk full, quota exceeded or file size limit; the run stops
       there (every later shard would fail the same way) and removes its temp file
  4    run: nothing failed, but shards were left to another run holding their locks
       (see them with `labelgen status`; --wait waits for them)
  129  stopped by SIGHUP, 130 by SIGINT (Ctrl-C), 143 by SIGTERM: the shard being written
       is discarded (nothing half-written is left under a shard's name), finished shards
       are kept, and a rerun goes on from them
  141  the reader of the output went away (`labelgen inspect X | head`)
"""


class _Group(click.Group):
    """Turns labelgen's own errors, and OS errors (which name their file), into one clear
    line and an exit status, no traceback: 3 for a full disk or a size limit, 2 otherwise.
    SIGTERM and SIGHUP stop a command as Ctrl-C does (every writer deletes its temp file on
    the way out), with status 128 + signal."""

    def invoke(self, ctx: click.Context):
        import signal

        from labelgen.atomic import StorageError, remove_own_partials, signal_name, stop_signals_interrupt, storage_errno

        with stop_signals_interrupt():
            try:
                return super().invoke(ctx)
            except KeyboardInterrupt as exc:
                signum = int(getattr(exc, "signum", signal.SIGINT))
                remove_own_partials()  # a temp file no writer had taken charge of yet (the signal came in its constructor)
                click.secho(
                    f"interrupted by {signal_name(signum)}: stopped; temp files removed, nothing half-written is left",
                    err=True, fg="yellow",
                )
                ctx.exit(128 + signum)
            except BrokenPipeError:
                # the reader of our output went away (`labelgen inspect X | head`): stop quietly with
                # 128 + SIGPIPE, as git does; stdout goes to /dev/null so the exit flush cannot fail
                devnull = os.open(os.devnull, os.O_WRONLY)
                os.dup2(devnull, sys.stdout.fileno())
                ctx.exit(128 + signal.SIGPIPE)
            except OSError as exc:
                if isinstance(exc, StorageError) or storage_errno(exc) is not None:
                    stopped = "run stopped, as every later shard would fail the same way; " if ctx.invoked_subcommand == "run" else ""
                    click.secho(
                        f"error: {exc} -- output storage failed: {stopped}free space or raise the limit, then rerun",
                        err=True, fg="red",
                    )
                    ctx.exit(EXIT_STORAGE)
                click.secho(f"error: {exc}", err=True, fg="red")
                ctx.exit(EXIT_USAGE)
            except LabelgenError as exc:
                click.secho(f"error: {exc}", err=True, fg="red")
                ctx.exit(EXIT_USAGE)


def _setup_logging(verbose: int, quiet: bool) -> None:
    level = logging.WARNING if quiet else (logging.DEBUG if verbose > 1 else logging.INFO)
    logging.basicConfig(level=level, format="%(levelname)s %(message)s", stream=sys.stderr, force=True)


@click.group(cls=_Group, epilog=_EXIT_CODES_EPILOG, context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 100})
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


@main.command()
@click.argument("root", type=click.Path(path_type=Path))
@filter_options
@click.option("--check-images", is_flag=True,
              help="Decode every image (default: only each sequence's first) and report the unreadable, corrupt, "
                   "truncated or mis-sized ones (--strict: an error, exit 2).")
@click.option("--workers", type=click.IntRange(min=1), default=None,
              help="Threads decoding images for --check-images [default: one per CPU, at most 32].")
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
def datasets(root: Path, seqmap, sequences, keep_ignored, classes, min_visibility, min_size, strict, check_images,
             workers, as_json) -> None:
    """Summarise the MOT sequences under ROOT.

    ROOT is a dataset root with train/ val/ test/ split folders, one split folder, or one
    sequence folder (with seqinfo.ini). Per sequence: frames on disk vs seqLength, image
    size, gt rows kept and dropped (by reason), classes, and problems found. Images: the
    first of each sequence is decoded and its size checked; --check-images decodes them all
    (in parallel, --workers) and lists every bad one. Exit 2 on an error (with --strict, on
    any problem).
    """
    from labelgen.errors import DataError
    from labelgen.mot import Sequence, discover
    from labelgen.mot.check import check_images as check

    flt = box_filter(keep_ignored, classes, min_visibility, min_size)
    progress = check_images and sys.stderr.isatty()
    summaries = []
    for path in discover(root, seqmap, names(sequences)):
        seq = Sequence.open(path, flt, strict=strict)
        info = seq.summary()
        checked = seq.num_frames if check_images else min(1, seq.num_frames)
        bad = check(seq, workers, progress=progress, limit=None if check_images else 1)
        info["images_checked"] = checked
        info["images_bad"] = len(bad)
        info["problems"] += [str(p) for p in bad]
        if strict and bad:
            for problem in bad[:_LISTED_IMAGES]:
                click.secho(f"problem {problem}", err=True, fg="yellow")
            raise DataError(
                f"{len(bad)} of {checked} decoded image(s) unusable (--strict); first: {bad[0].message}", bad[0].path
            )
        summaries.append(info)
    if as_json:
        click.echo(json.dumps(summaries, indent=2))
        return
    for info in summaries:
        split = f" [{info['split']}]" if info["split"] else ""
        click.secho(f"{info['name']}{split}", bold=True)
        frames_note = "" if info["frames_on_disk"] == info["seq_length"] else "  <-- differs"
        click.echo(f"  frames       {info['frames_on_disk']} on disk, seqLength {info['seq_length']}{frames_note}")
        numbered = f"numbered by name ({info['pattern']})" if info["numbering"] == "name" else "numbered by position"
        click.echo(f"  images       {info['size']} @ {info['frame_rate']:g} fps, {numbered}")
        for note in info["notes"]:
            click.echo(f"  note         {note}")
        verdict = f"{info['images_bad']} unusable" if info["images_bad"] else "fine"
        if check_images:
            click.echo(f"  decoded      {info['images_checked']} of {info['frames_on_disk']} images: {verdict}")
        else:
            click.echo(f"  decoded      the first image only: {verdict} (--check-images decodes all {info['frames_on_disk']})")
        if not info["has_gt"]:
            click.echo("  gt           none (test split?): the label job skips this sequence")
        else:
            click.echo(f"  gt rows      {info['rows_total']} total, {info['rows_kept']} kept in {info['frames_with_boxes']} frames")
            for reason, n in info["dropped"].items():
                click.echo(f"    dropped    {n:>6}  {reason}")
            click.echo("  classes      " + ", ".join(f"{k}: {v}" for k, v in info["classes_seen"].items()))
            click.echo("  kept classes " + (", ".join(f"{k}: {v}" for k, v in info["classes_kept"].items()) or "none"))
        n_data = len(info["problems"]) - info["images_bad"]  # seqinfo/gt problems first, then one per bad image
        for problem in info["problems"][: n_data + _LISTED_IMAGES]:
            click.secho(f"  problem      {problem}", fg="yellow")
        if info["images_bad"] > _LISTED_IMAGES:
            click.secho(f"  problem      ... and {info['images_bad'] - _LISTED_IMAGES} more unusable images (--json lists all)", fg="yellow")
    total_kept = sum(i["rows_kept"] for i in summaries)
    line = f"{len(summaries)} sequence(s), {total_kept} gt rows kept"
    if check_images:
        checked, bad = sum(i["images_checked"] for i in summaries), sum(i["images_bad"] for i in summaries)
        line += f", {checked} images decoded, {bad} unusable"
    click.echo(line)


_LISTED_IMAGES = 20  # bad images listed per sequence in the text summary (--json lists all)


@main.command()
def teachers() -> None:
    """List the depth teachers and segmenters, with their options and where each comes from.

    \b
    Give a teacher on the command line as
      NAME[:key=value,...]                  a listed teacher, e.g. --depth file:dir=depth,scale=0.001
                                            or --segmenter grabcut:iterations=5
      package.module:Class[:key=value,...]  any DepthTeacher/Segmenter class by module path (a name
                                            with a '.' is a module path; options after a second ':')

    Each teacher's origin is shown in brackets: built-in, or plugin DISTRIBUTION VERSION for a
    teacher an installed package adds through the entry-point group labelgen.teachers (entry
    point name depth.NAME or segmenter.NAME, value module:Class; see examples/plugin). A broken
    plugin is listed as BROKEN with the reason; a built-in wins over a plugin of the same name.
    """
    from teachers import registry

    for role, title in ((registry.DEPTH, "Depth teachers (--depth)"), (registry.SEGMENTER, "Segmenters (--segmenter)")):
        click.secho(title, bold=True)
        for entry in registry.entries(role):
            origin = entry.origin if entry.entry_point is None else f"{entry.origin}: {entry.entry_point}"
            try:
                cls = entry.load_class()
            except LabelgenError:  # a broken plugin: listed with its reason, the others unaffected
                click.echo(f"  {entry.name:<18} BROKEN: {entry.problem()} [{origin}]")
                continue
            extra = ""
            if role == registry.DEPTH:
                try:  # the contract for the default options, read from the declarations
                    contract = cls.resolve(cls.check_options({}, require=False))
                    extra = f" [kind: {contract.kind.value}{', features: ' if contract.features else ''}{', '.join(contract.features)}]"
                except LabelgenError:  # it depends on a required option (hf-depth: the model's config)
                    extra = " [kind: from its options]"
            click.echo(f"  {entry.name:<18} {cls.description}{extra} [{entry.origin}]")
            for key, opt in cls.options.items():
                choices = f" ({'|'.join(opt.choices)})" if opt.choices else ""
                # (an option without a fixed default says in its help what it falls back to)
                notes = ["required"] if opt.required else [] if opt.default is None else [f"default {opt.default}"]
                notes += [f"must be {opt.constraint()}"] if opt.constraint() else []
                click.echo(f"      {key}={opt.type.__name__}{choices}  {'; '.join([opt.help, *notes])}")
    warnings = registry.plugin_warnings()
    if warnings:
        click.secho("Plugin warnings", bold=True)
        for line in warnings:
            click.secho(f"  warning: {line}", fg="yellow")


@main.command()
@click.argument("shard", type=click.Path(exists=True, path_type=Path))
def inspect(shard: Path) -> None:
    """Print a summary of SHARD: provenance, sizes, label statistics, flags."""
    import numpy as np

    from labelgen.labels import FLAG_NAMES, FLAGGED, count_flagged
    from labelgen.shard.reader import open_shard

    with open_shard(shard) as s:
        a = s.attrs
        inst = s.instances
        click.secho(f"{shard}  (schema v{a.get('schema_version')}, labelgen {a.get('labelgen_version')})", bold=True)
        click.echo(f"  sequence     {a.get('sequence')}  ({a.get('dataset')})  {a.get('image_size')[0]}x{a.get('image_size')[1]}")
        if s.has_clips:
            clips = s.clip_rows
            click.echo(
                f"  frames       {s.num_frames}; profile {s.profile}: {clips.shape[0]} clips of {a.get('clip_length')} frames "
                f"{a.get('clip_interval')} apart"
            )
        else:
            click.echo(
                f"  frames       {s.num_frames}, window {a.get('window')} stride {a.get('stride')}, "
                f"{count(len(a.get('window_scale', [])), 'window')} (profile {s.profile})"
                + (f", labels computed on {a['label_device']}" if "label_device" in a else "")
            )
        for role in ("depth", "segmenter"):
            t = a.get("teachers", {}).get(role)
            if t is None:
                click.echo(f"  {role:<12} (not recorded)")
                continue
            tag = "  [STAND-IN]" if t.get("stand_in") else ""
            opts = ",".join(f"{k}={v}" for k, v in t.get("options", {}).items())
            click.echo(f"  {role:<12} {t['name']}{':' + opts if opts else ''}{tag}")
            if not str(t.get("class", "teachers.")).startswith("teachers."):  # a plugin's or a module path's
                click.echo(f"               class {t['class']}")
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
            k = count_flagged(inst["flags"])
            click.echo(f"  flagged      {k:>6} ({100 * k / n:.1f}%): {FLAGGED_MEANING}, by bit:")
            for bit, name in FLAG_NAMES.items():
                k = int(np.count_nonzero(inst["flags"] & bit))
                note = "  (box cut to the image: informational, not flagged)" if not bit & FLAGGED else ""
                click.echo(f"  flag {name:<18} {k:>6} ({100 * k / n:.1f}%){note}")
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
                    click.echo(f"               {kind} {feature} {tuple(ds.shape)} {ds.attrs.get('encoding', ds.dtype)}")
        if s.has_depth:
            click.echo(f"  depth maps   {tuple(s.h5['depth'].shape)} float16")
        for name in s.feature_names:
            ds = s.h5[f"features/{name}"]
            encoding = ds.attrs.get("encoding", str(ds.dtype))
            click.echo(f"  feature      {name} {tuple(ds.shape)} {encoding}, stride {s.feature_stride(name):g}, {ds.compression or 'uncompressed'}")
        click.echo(f"  file size    {shard.stat().st_size / 1e6:.2f} MB ({shard.stat().st_size / max(s.num_frames, 1) / 1e3:.1f} kB per frame)")


@main.command()
@click.argument("shards", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("--deep", is_flag=True,
              help="Also read every chunk of every dataset (checksum / gzip corruption) and check value "
                   "ranges and cross-dataset consistency (slower: reads the whole file).")
def validate(shards: tuple[Path, ...], deep: bool) -> None:
    """Check each SHARD (a file, or a folder standing for its *.h5 files) against its schema
    (schemas/shard_v<N>.json); exit 1 if any is invalid.

    Default: structure, attributes, offsets and the instance tables' invariants (a NaN
    normalisation with finite labels is an error). --deep adds every chunk of every dataset and
    the value checks of schemas/shard_v2.md ("Validation")."""
    from labelgen.shard.validate import validate_shard

    bad = 0
    for shard in shard_paths(shards):
        errors = validate_shard(shard, deep=deep) if shard.exists() else ["no such file"]
        if errors:
            bad += 1
            click.secho(f"INVALID {shard}", fg="red")
            for e in errors:  # the header names the file; a message that starts with it need not
                click.echo(f"  - {e.removeprefix(f'{shard}: ')}")
        else:
            click.secho(f"ok      {shard}", fg="green")
    if bad:
        sys.exit(EXIT_FAILED)


@main.command()
@click.option("--out", "out_dir", default="demo_out", show_default=True, type=click.Path(path_type=Path),
              help="Where the sample and its shards go (--profile deptr-mot: OUT/deptr-mot/).")
@click.option("--profile", default="default", show_default=True, type=click.Choice(profile_names()),
              help="default: the error table of each stand-in segmenter. deptr-mot: a deptr-mot shard made offline "
                   "with stand-ins (random-weight VDA, exact masks), as the DepTR-MOT trainer reads it.")
@click.option("--frames", "num_frames", type=click.IntRange(min=1), default=None,
              help="Frames of the synthetic sequence [default: 24; deptr-mot: 12].")
@click.option("--seed", default=0, show_default=True, type=click.IntRange(min=0), help="Random seed of the synthetic scene.")
def demo(out_dir: Path, profile: str, num_frames: int | None, seed: int) -> None:
    """The embedded default job, offline.

    \b
    default:   a synthetic sequence with exact depth and masks is labelled with exact depth and each
               stand-in segmenter; prints each one's soft-label error against the truth.
    deptr-mot: the same kind of sequence labelled with the deptr-mot profile by stand-ins (the Video
               Depth Anything network with random weights, the exact masks); prints what the shard
               holds for the DepTR-MOT trainer (see docs/deptr_trainer.md).
    """
    from labelgen.demo import DEMOS
    from labelgen.errors import ConfigError

    if profile not in DEMOS:
        raise ConfigError(f"--profile {profile}: no demo; the demos are {', '.join(DEMOS)}")
    click.echo(DEMOS[profile](out_dir, num_frames, seed))


main.add_command(run_command)
main.add_command(status_command)
main.add_command(export_coco_command)
main.add_command(preview_command)
main.add_command(qa_command)

if __name__ == "__main__":
    main()
