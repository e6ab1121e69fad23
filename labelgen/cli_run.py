"""``labelgen run``: the command-line shell over :func:`labelgen.pipeline.run_dataset`.

Its options are built from what owns them: every profile's settings from that profile's class
(:meth:`labelgen.profiles.base.Profile.option_specs`: flag, help, default, choices), the common
ones from :class:`labelgen.run.config.RunConfig` and :class:`labelgen.run.config.RunOptions`. The
command parses them into those two records and calls the Python API.
"""

from __future__ import annotations

import json
import logging
import sys
from pathlib import Path
from typing import Any, Callable

import click

from labelgen.cli_options import EXIT_FAILED, EXIT_LOCKED, box_filter, filter_options, given_params, names
from labelgen.labels import FLAGGED_MEANING
from labelgen.profiles import profile_class, profile_names
from labelgen.profiles.registry import BUILT_IN
from labelgen.run.config import RunConfig, RunOptions
from labelgen.run.executor import EXECUTORS
from labelgen.shard.encoding import FEATURE_DTYPES
from labelgen.shard.storage import COMPRESSIONS

log = logging.getLogger("labelgen")

#: RunConfig fields the command line sets directly (the box filter and the profile are built).
_CONFIG_FIELDS = ("depth", "segmenter", "features", "save_depth", "depth_compression", "feature_compression",
                  "feature_dtype")


def _default(record: type, name: str) -> Any:
    return record.__dataclass_fields__[name].default


def profile_options(fn: Callable) -> Callable:
    """Each built-in profile's settings as options: flag, help, default and choices from its class."""
    seen: set[str] = set()
    for name in reversed(list(BUILT_IN)):
        for field_name, (f, spec) in reversed(list(profile_class(name).option_specs().items())):
            if spec.flag in seen:
                continue
            seen.add(spec.flag)
            default = f.default
            kwargs: dict[str, Any] = {"help": f"{name}: {spec.help}", "show_default": True}
            if isinstance(default, bool):
                kwargs |= {"is_flag": True, "show_default": False}
            elif spec.choices is not None:
                kwargs |= {"type": click.Choice(spec.choices), "default": default}
            elif spec.many:
                kwargs |= {"default": ",".join(default)}
            else:
                kwargs |= {"type": type(default), "default": default}
            fn = click.option(spec.flag, field_name, **kwargs)(fn)
    return fn


def config_options(fn: Callable) -> Callable:
    """The options that decide what the shards hold (RunConfig and the profile's settings), and the
    ingestion filters: what ``run`` and ``status`` share, so that ``status`` judges the shards a
    ``run`` with the same options writes."""
    options = [
        click.option("--out", "out_dir", required=True, type=click.Path(path_type=Path), help="Output folder: one <sequence>.h5 per sequence."),
        click.option("--depth", default=_default(RunConfig, "depth"), show_default=True,
                     help="Depth teacher spec: NAME[:key=value,...] (see `labelgen teachers`: built-ins and installed plugins), "
                          "or any DepthTeacher class by module path: package.module:Class[:key=value,...] (a name with a '.' is a "
                          "module path, the class follows the first ':', options the second)."),
        click.option("--segmenter", default=_default(RunConfig, "segmenter"), show_default=True,
                     help="Segmenter spec: NAME[:key=value,...], or any Segmenter class by module path: "
                          "package.module:Class[:key=value,...] (as --depth)."),
        click.option("--features", help="Comma-separated teacher feature maps to store (e.g. layer_2,layer_3,layer_4)."),
        click.option("--save-depth", is_flag=True, help="Also store the depth map of every frame (float16)."),
        click.option("--depth-compression", default=_default(RunConfig, "depth_compression"), show_default=True,
                     type=click.Choice(COMPRESSIONS), help="HDF5 compression of --save-depth maps (gzip and lzf need no plugin)."),
        click.option("--feature-compression", default=_default(RunConfig, "feature_compression"), show_default=True,
                     type=click.Choice(COMPRESSIONS),
                     help="HDF5 compression of feature maps (gzip: level 1, lossless; with int8-token it brings loss-ready "
                          "maps to about a third of float16's bytes; writing costs about 25 ms per MB of float16)."),
        click.option("--feature-dtype", default=_default(RunConfig, "feature_dtype"), show_default=True,
                     type=click.Choice(FEATURE_DTYPES),
                     help="Storage type of feature maps; readers decode every one to float32 (schemas/shard_v2.md, 'Feature "
                          "encodings'). float32: exact teacher output, twice the bytes; bfloat16: float32's range, 2^-8 relative "
                          "error, in a uint16 dataset; int8: half of float16's bytes, symmetric per (frame, channel) with a float32 "
                          "scale beside the data (per-token cosine to float32 >= 0.9999 on VDA-S maps); int8-token: int8 with a "
                          "float32 scale per (frame, channel) and a float16 step per (frame, position), a fixed error per token "
                          "whatever outlier channels or high-norm tokens the maps have; with --feature-compression gzip 0.34x "
                          "float16's bytes, the alignment loss within 1e-3 (benchmarks/bench_feature_bytes.py)."),
        click.option("--profile", default="default", show_default=True, type=click.Choice(profile_names()),
                     help="Whose conventions the supervision follows. default: labelgen's B/S windows stitched into one depth "
                          "per frame, official VDA preprocessing, masks cut to their box. deptr-mot: exactly what the DepTR-MOT "
                          "training code computes online, per training clip (see README, 'Profiles'). Each profile reads only "
                          "its own options below (named after it); another's is an error."),
        profile_options,
        click.option("--verify-images", is_flag=True,
                     help="Also hash the contents of every image (and of file teachers' per-sequence files) to decide whether a "
                          "shard is current; by default their names, sizes and modification times decide. A first run over "
                          "shards written without them records the hashes where names, sizes and times are unchanged."),
        click.option("--shard", "shard", metavar="I/N|slurm",
                     help="Only task I's share of N (0-based: 0/N .. N-1/N cover every sequence once, balanced by frames), "
                          "for job arrays; 'slurm': this Slurm array task's share, from SLURM_ARRAY_TASK_ID/MIN/MAX/STEP "
                          "(any --array range, e.g. --array=1-8 or 0-30:3)."),
        filter_options,
    ]
    for option in reversed(options):
        fn = option(fn)
    return fn


@click.command("run")
@click.argument("root", type=click.Path(path_type=Path))
@config_options
@click.option("--device", default=_default(RunOptions, "device"), show_default=True, type=click.Choice(["cpu", "cuda"]),
              help="Where teachers run.")
@click.option("--decode-workers", type=click.IntRange(min=0), default=_default(RunOptions, "decode_workers"), show_default=True,
              help="Threads decoding the next frames' images while the teacher runs (0: none).")
@click.option("--force", is_flag=True, help="Redo shards that are already complete with the same configuration and inputs.")
@click.option("--wait", "wait_for_locks", is_flag=True,
              help="Wait for shards another labelgen run is writing (default: skip them, reported as locked, exit 4).")
@click.option("--summary-json", type=click.Path(dir_okay=False, path_type=Path),
              help="Also write the run summary as JSON here (checked before labelling starts; written on an interrupt too).")
@click.option("--allow-empty", is_flag=True, help="Accept a run with nothing to label (no gt, or filters that keep no box): exit 0 instead of 2.")
@click.option("--executor", default=_default(RunOptions, "executor"), show_default=True, type=click.Choice(list(EXECUTORS)),
              help="local: sequences one after another in this process. ray: on Ray actors, one per GPU (or --workers "
                   "CPU actors), longest sequences first, each actor writing its shards (needs: pip install \"labelgen[ray]\").")
@click.option("--ray-address", metavar="ADDR",
              help="ray: the cluster to use ('auto': the running one, or host:port, which must answer within 30 s); default "
                   "$RAY_ADDRESS if set, else a new local instance.")
@click.option("--workers", type=int, help="ray: number of actors (default: one per GPU with --device cuda, else as many as the cluster's CPUs hold "
                   "at --cpus-per-worker each).")
@click.option("--gpus-per-worker", type=float, help="ray: GPUs per actor with --device cuda (default 1; 0.5 puts two actors on a GPU).")
@click.option("--cpus-per-worker", type=float,
              help="ray: CPUs each actor asks for [default: --decode-workers + 1, its decode threads and its main thread].")
@click.option("--retries", type=click.IntRange(min=0), default=_default(RunOptions, "retries"), show_default=True,
              help="ray: times a sequence whose worker died (a lost node, an OOM kill) is started again on another worker; "
                   "a data error is never retried.")
@click.option("--ray-runtime-env", "runtime_env", type=click.Path(exists=True, dir_okay=False, path_type=Path),
              help="ray: a JSON file with the actors' runtime environment, e.g. {\"py_modules\": [\"my_plugin\"]} (paths "
                   "relative to the file): how plugin teachers and profiles reach the workers.")
def run_command(root: Path, out_dir: Path, **params: Any) -> None:
    """Write soft depth labels (and teacher features) for every sequence under ROOT.

    Sequences without gt (test splits) are skipped with a message. A shard on disk is skipped
    when it is complete and valid, with the same configuration and the same inputs (gt.txt,
    seqinfo.ini, the image list, the teachers' checkpoints and files, the source folder);
    otherwise it is redone and the log says what changed (--force redoes every shard). Shards
    are written under a temporary name and renamed only when complete, one writer at a time:
    a shard another run is writing is reported as locked (exit 4), or waited for with --wait.
    Two sequences of one name in two splits are an error (label each split into its own --out).
    `labelgen status` with the same options says where a job stands.
    """
    from labelgen.atomic import check_output_file
    from labelgen.pipeline import run_dataset
    from labelgen.run.job import RunSummary

    summary_json = params.pop("summary_json")
    if summary_json is not None:
        check_output_file(summary_json, "--summary-json", ".json")
    config = run_config(params, given_params(click.get_current_context()))
    options = run_options(params)
    summary = RunSummary()
    try:
        run_dataset(root, out_dir, config, options, summary=summary)
    except KeyboardInterrupt:
        if summary_json:
            write_summary(summary_json, summary, options, interrupted=True)
        raise
    report(summary, out_dir)
    if summary_json:
        write_summary(summary_json, summary, options)
    if summary.count("failed"):
        sys.exit(EXIT_FAILED)
    if summary.count("locked"):
        sys.exit(EXIT_LOCKED)


def write_summary(path: Path, summary: Any, options: RunOptions, interrupted: bool = False) -> None:
    """The run summary as JSON, atomically: the results, and which task on which host wrote it."""
    import os
    import socket

    from labelgen.atomic import atomic_write
    from labelgen.pipeline import summary_dict

    data = summary_dict(summary) | {
        "interrupted": interrupted, "task": "/".join(map(str, options.shard)) if options.shard else None,
        "host": socket.gethostname(), "pid": os.getpid(),
    }
    with atomic_write(path) as partial:
        partial.write_text(json.dumps(data, indent=2))


@click.command("status")
@click.argument("root", type=click.Path(path_type=Path))
@config_options
@click.option("--json", "as_json", is_flag=True, help="Print the states as JSON.")
def status_command(root: Path, out_dir: Path, as_json: bool, **params: Any) -> None:
    """Where a labelling job stands: each sequence of ROOT done, stale (and why), missing, failed
    (its last error), locked (by which run) or skipped (nothing to label), read from --out alone
    (the shards, their locks and failure records), so it works for a Slurm array or several Ray
    drivers on one --out. Give the options the run was given. Exit 0 only when every sequence with
    something to label is done and current, else 1. Writes nothing."""
    from labelgen.run.status import STATES, job_status

    config = run_config(params, given_params(click.get_current_context()))
    status = job_status(root, out_dir, config, run_options(params | _STATUS_DEFAULTS))
    if as_json:
        click.echo(json.dumps(status.as_dict(), indent=2))
    else:
        width = max([len(s.name) for s in status.sequences] + [8])
        colours = {"done": "green", "stale": "yellow", "missing": None, "failed": "red", "locked": "cyan", "skipped": None}
        for s in status.sequences:
            click.secho(f"{s.state:<8} {s.name:<{width}}  {s.detail}".rstrip(), fg=colours[s.state])
        click.echo(", ".join(f"{status.count(state)} {state}" for state in STATES) + f" -> {out_dir}")
    if not status.complete:
        sys.exit(EXIT_FAILED)


#: What ``status`` does not take from the command line (the run options it has no use for).
_STATUS_DEFAULTS = {"device": "cpu", "decode_workers": 0, "force": False, "wait_for_locks": False, "executor": "local",
                    "ray_address": None, "workers": None, "gpus_per_worker": None, "cpus_per_worker": None,
                    "retries": 0, "runtime_env": None, "allow_empty": True}


def run_config(params: dict[str, Any], given: list[str]) -> RunConfig:
    """The RunConfig of the command's parameters; ``given`` (the parameters on the command line)
    are checked against what the run reads: another profile's option is an error."""
    from labelgen.run.config import check_options_read, check_profile_flags

    cls = profile_class(params["profile"])
    settings = {}
    for field_name, (_, spec) in cls.option_specs().items():
        value = params[field_name]
        settings[field_name] = tuple(names(value) or ()) if spec.many else value
    profile = cls(**settings)
    flags = {p.name: p.opts[0] for p in click.get_current_context().command.params if p.opts}
    check_profile_flags(profile, [flags[name] for name in given if name in flags])
    config = RunConfig(
        **{name: params[name] for name in _CONFIG_FIELDS if name != "features"},
        features=tuple(names(params["features"]) or ()),
        box_filter=box_filter(params["keep_ignored"], params["classes"], params["min_visibility"], params["min_size"]),
        profile=profile,
    )
    check_options_read(config, given)  # also those given at their default value
    return config


def run_options(params: dict[str, Any]) -> RunOptions:
    from labelgen.run.config import RayOptions
    from labelgen.run.split import parse_shard

    ray = RayOptions(params["ray_address"], params["workers"], params["gpus_per_worker"], params["cpus_per_worker"],
                     params["runtime_env"])
    return RunOptions(
        device=params["device"], seqmap=params["seqmap"], sequences=names(params["sequences"]), strict=params["strict"],
        force=params["force"], progress=sys.stderr.isatty() or log.isEnabledFor(logging.INFO),
        decode_workers=params["decode_workers"], verify_images=params["verify_images"],
        wait_for_locks=params["wait_for_locks"], shard=parse_shard(params["shard"]) if params["shard"] else None,
        executor=params["executor"], ray=ray, allow_empty=params["allow_empty"], retries=params["retries"],
    )


def report(summary: Any, out_dir: Path) -> None:
    """What a run prints when it is done: the sequences not done, degenerate labels, totals."""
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
            click.secho(f"{verb} {summary.replaced(why)} shard(s) {what} (see the log for each)",
                        fg="yellow" if why == "config" else None)
