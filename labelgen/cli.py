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
from labelgen.errors import LabelgenError
from labelgen.labels import FLAGGED_MEANING
from labelgen.profiles import PROFILES
from labelgen.profiles.default import LABELS_ON
from labelgen.shard.writer import COMPRESSIONS, FEATURE_DTYPES

log = logging.getLogger("labelgen")


#: Exit statuses (documented in ``labelgen --help`` and the README, "Exit codes").
EXIT_FAILED = 1  # run: a sequence failed; validate: a shard is invalid
EXIT_USAGE = 2  # a bad option or command line, a configuration or data error, an unreadable file
EXIT_STORAGE = 3  # output storage failed: disk full, quota exceeded, file size limit
# 128 + signal when stopped by SIGINT (130), SIGTERM (143) or SIGHUP (129); 141 (SIGPIPE) when the
# reader of the output goes away.

_EXIT_CODES_EPILOG = """\b
Exit codes:
  0    success
  1    run: a sequence failed (the others were done); validate: a shard is invalid;
       qa: a --fail-on rule is broken
  2    usage, configuration or data error (one line naming the option or file)
  3    output storage failed: disk full, quota exceeded or file size limit; the run stops
       there (every later shard would fail the same way) and removes its temp file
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


def _count(n: int, noun: str) -> str:
    """``1 window``, ``3 windows``."""
    return f"{n} {noun}{'' if n == 1 else 's'}"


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
        # Not passed to the command: _box_filter reads it from the context, so each command's signature stays.
        click.option("--gt-columns", type=click.IntRange(6, 9), default=9, show_default=True, expose_value=False,
                     callback=_remember_gt_columns,
                     help="Accept gt.txt files with as few as N columns (6: frame,id,x,y,w,h, as in det-style or "
                          "truncated exports; 7: + flag; 8: + class), reading the missing flag, class and visibility "
                          "as 1. By default a gt.txt line needs the 9 MOT columns (MOT15-style 10 work too) and a "
                          "shorter one is an error naming the file and line."),
    ]
    for option in reversed(options):
        fn = option(fn)
    return fn


_GT_COLUMNS_KEY = "labelgen.gt_columns"


def _remember_gt_columns(ctx: click.Context, param: click.Parameter, value: int) -> int:
    ctx.meta[_GT_COLUMNS_KEY] = value
    return value


def _box_filter(keep_ignored: bool, classes: str | None, min_visibility: float, min_size: float,
                gt_columns: int | None = None):
    """The BoxFilter of the ingestion options; ``gt_columns`` defaults to the command's --gt-columns."""
    from labelgen.errors import ConfigError
    from labelgen.mot import BoxFilter

    try:
        wanted = frozenset(int(c) for c in classes.split(",")) if classes else None
    except ValueError:
        raise ConfigError(f"--classes expects comma-separated integers, got {classes!r}") from None
    if gt_columns is None:
        ctx = click.get_current_context(silent=True)
        gt_columns = ctx.meta.get(_GT_COLUMNS_KEY, 9) if ctx is not None else 9
    return BoxFilter(keep_ignored, wanted, min_visibility, min_size, gt_columns)


def _given(ctx: click.Context) -> list[str]:
    """The parameters of ``ctx``'s command given on the command line (or in the environment)."""
    from click.core import ParameterSource

    given = (ParameterSource.COMMANDLINE, ParameterSource.ENVIRONMENT)
    return [p.name for p in ctx.command.params if p.name and ctx.get_parameter_source(p.name) in given]


def _names(text: str | None) -> list[str] | None:
    return [s.strip() for s in text.split(",") if s.strip()] if text else None


@main.command()
@click.argument("root", type=click.Path(path_type=Path))
@_filter_options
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

    flt = _box_filter(keep_ignored, classes, min_visibility, min_size)
    progress = check_images and sys.stderr.isatty()
    summaries = []
    for path in discover(root, seqmap, _names(sequences)):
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
@click.argument("root", type=click.Path(path_type=Path))
@click.option("--out", "out_dir", required=True, type=click.Path(path_type=Path), help="Output folder: one <sequence>.h5 per sequence.")
@click.option("--depth", default="groundplane", show_default=True, help="Depth teacher spec: NAME[:key=value,...] (see `labelgen teachers`: built-ins and installed plugins), "
                   "or any DepthTeacher class by module path: package.module:Class[:key=value,...] (a name with a '.' is a "
                   "module path, the class follows the first ':', options the second).")
@click.option("--segmenter", default="occluder", show_default=True, help="Segmenter spec: NAME[:key=value,...], or any Segmenter class by module path: "
                   "package.module:Class[:key=value,...] (as --depth).")
@click.option("--window", type=int, default=8, show_default=True, help="Frames per depth-teacher window (B).")
@click.option("--stride", type=int, default=4, show_default=True, help="Frames between window starts (S). Per-frame stand-ins (--depth file, groundplane) run windows side by side (S = B): overlap would only repeat their work.")
@click.option("--features", help="Comma-separated teacher feature maps to store (e.g. layer_2,layer_3,layer_4).")
@click.option("--save-depth", is_flag=True, help="Also store the stitched depth map of every frame (float16).")
@click.option("--keep-overlaps", is_flag=True, help="Let overlapping masks share pixels (default: the nearest instance takes them).")
@click.option("--device", default="cpu", show_default=True, type=click.Choice(["cpu", "cuda"]), help="Where teachers run.")
@click.option("--depth-compression", default="gzip", show_default=True, type=click.Choice(COMPRESSIONS), help="HDF5 compression of --save-depth maps (gzip and lzf need no plugin).")
@click.option("--feature-compression", default="none", show_default=True, type=click.Choice(COMPRESSIONS), help="HDF5 compression of feature maps (float16 features barely compress; gzip reads ~10x slower).")
@click.option("--feature-dtype", default="float16", show_default=True, type=click.Choice(FEATURE_DTYPES),
              help="Storage type of feature maps; readers decode every one to float32 (schemas/shard_v2.md, 'Feature "
                   "encodings'). float32: exact teacher output, twice the bytes; bfloat16: float32's range, 2^-8 relative "
                   "error, in a uint16 dataset; int8: half of float16's bytes, symmetric per (frame, channel) with a float32 "
                   "scale beside the data (per-token cosine to float32 >= 0.9999 on VDA-S maps).")
@click.option("--decode-workers", type=click.IntRange(min=0), default=2, show_default=True, help="Threads decoding the next window's images while the teacher runs (0: none).")
@click.option("--labels-on", default="auto", show_default=True, type=click.Choice(LABELS_ON),
              help="Where the per-instance labels are computed. host: numpy on the CPU. device: torch on the depth "
                   "teacher's device, where its depth and the segmenter's masks stay (only labels, features and "
                   "--save-depth maps are copied back). auto: device with --device cuda, else host. Both give the "
                   "same labels to float rounding (1e-5). Default profile only.")
@click.option("--profile", default="default", show_default=True, type=click.Choice(PROFILES),
              help="Whose conventions the supervision follows. default: labelgen's B/S windows stitched into one depth "
                   "per frame, official VDA preprocessing, masks cut to their box. deptr-mot: exactly what the DepTR-MOT "
                   "training code computes online, per training clip (see README, 'Profiles').")
@click.option("--clip-length", type=int, default=4, show_default=True, help="deptr-mot: frames per training clip (L, the trainer's window_len).")
@click.option("--clip-interval", type=int, default=2, show_default=True, help="deptr-mot: frame positions between a clip's frames (K, window_interval).")
@click.option("--trainer-input", "trainer_inputs", default="480x2048,native", show_default=True,
              help="deptr-mot: comma-separated trainer input sizes, HxW or 'native' (the authors train epochs 0-71 at 480x2048, 72-79 native).")
@click.option("--feature-format", default="loss-ready", show_default=True, type=click.Choice(["loss-ready", "raw", "both"]),
              help="deptr-mot: store features resampled for the alignment loss (loss-ready, ~2.6x smaller at 480x2048), raw, or both.")
@click.option("--force", is_flag=True, help="Redo shards that are already complete with the same configuration and inputs.")
@click.option("--verify-images", is_flag=True,
              help="Also hash the contents of every image (and of file teachers' per-sequence files) to decide whether a "
                   "shard is current; by default their names, sizes and modification times decide.")
@click.option("--wait", "wait_for_locks", is_flag=True,
              help="Wait for shards another labelgen run is writing (default: skip them with a message naming that run).")
@click.option("--summary-json", type=click.Path(dir_okay=False, path_type=Path), help="Also write the run summary as JSON here (checked before labelling starts).")
@click.option("--allow-empty", is_flag=True, help="Accept a run with nothing to label (no gt, or filters that keep no box): exit 0 instead of 2.")
@click.option("--shard", "shard", metavar="I/N",
              help="Label only task I's share of N (0-based: 0/N .. N-1/N cover every sequence once, balanced by frames), "
                   "for job arrays: Slurm --array=0-<N-1> with --shard $SLURM_ARRAY_TASK_ID/$SLURM_ARRAY_TASK_COUNT.")
@click.option("--executor", default="local", show_default=True, type=click.Choice(["local", "ray"]),
              help="local: sequences one after another in this process. ray: on Ray actors, one per GPU (or --workers "
                   "CPU actors), longest sequences first, each actor writing its shards (needs: pip install \"labelgen[ray]\").")
@click.option("--ray-address", metavar="ADDR",
              help="ray: the cluster to use ('auto': the running one, or host:port); default $RAY_ADDRESS if set, else a new local instance.")
@click.option("--workers", type=int, help="ray: number of actors (default: one per GPU with --device cuda, else one per CPU).")
@click.option("--gpus-per-worker", type=float, help="ray: GPUs per actor with --device cuda (default 1; 0.5 puts two actors on a GPU).")
@_filter_options
def run(root, out_dir, depth, segmenter, window, stride, features, save_depth, keep_overlaps, device,
        depth_compression, feature_compression, feature_dtype, decode_workers, labels_on, profile, clip_length, clip_interval, trainer_inputs,
        feature_format, force, verify_images, wait_for_locks, summary_json, allow_empty, shard, executor, ray_address, workers,
        gpus_per_worker, seqmap, sequences, keep_ignored, classes, min_visibility, min_size, strict) -> None:
    """Write soft depth labels (and teacher features) for every sequence under ROOT.

    Sequences without gt (test splits) are skipped with a message. A shard on disk is skipped
    when it is complete and valid, with the same configuration and the same inputs (gt.txt,
    seqinfo.ini, the image list, the teachers' checkpoints and files, the source folder);
    otherwise it is redone and the log says what changed (--force redoes every shard). Shards
    are written under a temporary name and renamed only when complete, one writer at a time:
    a shard another run is writing is skipped with a message, or waited for with --wait. Two
    sequences of one name in two splits are an error (label each split into its own --out).
    """
    from labelgen.executors import parse_shard
    from labelgen.pipeline import RunConfig, run_dataset, summary_dict
    from labelgen.profiles import all_profiles, check_options_read, get_profile

    shard = parse_shard(shard) if shard is not None else None
    if summary_json is not None:
        from labelgen.atomic import check_output_file

        check_output_file(summary_json, "--summary-json", ".json")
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
    check_options_read(get_profile(profile), all_profiles(), config, _given(click.get_current_context()))
    summary = run_dataset(
        root, out_dir, config, device=device, seqmap=seqmap, sequences=_names(sequences),
        strict=strict, force=force, decode_workers=decode_workers, progress=sys.stderr.isatty() or log.isEnabledFor(logging.INFO),
        verify_images=verify_images, wait_for_locks=wait_for_locks, shard=shard, executor=executor,
        ray_address=ray_address, workers=workers, gpus_per_worker=gpus_per_worker, labels_on=labels_on,
        allow_empty=allow_empty,
    )
    for result in summary.results:
        if result.status != "done":
            color = "red" if result.status == "failed" else "yellow"
            click.secho(f"{result.status:<8} {result.name}: {result.reason}", fg=color)
        for warning in result.warnings:
            click.secho(f"warning  {result.name}: degenerate labels: {warning}", fg="yellow")
    click.echo(
        f"sequences: {summary.count('done')} done, {summary.count('skipped')} skipped, {summary.count('failed')} failed; "
        f"{summary.frames} frames, {summary.instances} instances, {summary.flagged} flagged ({FLAGGED_MEANING}) -> {out_dir}"
    )
    for why, what in (
        ("config", "written with another configuration"),
        ("inputs", "whose inputs changed"),
        ("invalid", "that were incomplete, invalid or from an older labelgen"),
    ):
        if summary.replaced(why):
            verb = "replaced" if why == "config" else "redid"
            click.secho(f"{verb} {summary.replaced(why)} shard(s) {what} (see the log for each)", fg="yellow" if why == "config" else None)
    if summary_json:
        from labelgen.atomic import atomic_write

        with atomic_write(summary_json) as partial:
            partial.write_text(json.dumps(summary_dict(summary), indent=2))
    if summary.count("failed"):
        sys.exit(1)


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
        if s.profile == "deptr-mot":
            clips = s.clip_rows
            click.echo(
                f"  frames       {s.num_frames}; profile deptr-mot: {clips.shape[0]} clips of {a.get('clip_length')} frames "
                f"{a.get('clip_interval')} apart"
            )
        else:
            click.echo(
                f"  frames       {s.num_frames}, window {a.get('window')} stride {a.get('stride')}, "
                f"{_count(len(a.get('window_scale', [])), 'window')} (profile {s.profile})"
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
        sys.exit(1)


@main.command()
@click.option("--out", "out_dir", default="demo_out", show_default=True, type=click.Path(path_type=Path),
              help="Where the sample and its shards go (--profile deptr-mot: OUT/deptr-mot/).")
@click.option("--profile", default="default", show_default=True, type=click.Choice(PROFILES),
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
    if profile != "default":
        from labelgen.demo import format_deptr, run_deptr_demo

        made = run_deptr_demo(out_dir / profile, num_frames=num_frames or 12, seed=seed, progress=False)
        click.echo(format_deptr(made))
        return
    from labelgen.demo import format_table, run_demo

    rows = run_demo(out_dir, num_frames=num_frames or 24, seed=seed, progress=False)
    click.echo(f"Synthetic sequence: {out_dir / 'data'}   (depth teacher: file = exact metric depth)")
    click.echo("Soft-label error against the exact labels (mean true depth over the visible mask):")
    click.echo(format_table(rows))
    click.echo(f"Shards: {out_dir / 'shards'}/<segmenter>/DEMO-01.h5   (try: labelgen inspect {rows[-2].shard})")


main.add_command(export_coco_command)
main.add_command(preview_command)
main.add_command(qa_command)

if __name__ == "__main__":
    main()
