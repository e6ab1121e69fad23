"""What several ``labelgen`` commands share: the ingestion options and small parsers."""

from __future__ import annotations

from pathlib import Path

import click

from labelgen.errors import ConfigError

#: Exit statuses (documented in ``labelgen --help`` and the README, "Exit codes").
EXIT_FAILED = 1  # run: a sequence failed; validate: a shard is invalid; status: not complete
EXIT_USAGE = 2  # a bad option or command line, a configuration or data error, an unreadable file
EXIT_STORAGE = 3  # output storage failed: disk full, quota exceeded, file size limit
EXIT_LOCKED = 4  # run: shards left to another run that holds their locks
# 128 + signal when stopped by SIGINT (130), SIGTERM (143) or SIGHUP (129); 141 (SIGPIPE) when the
# reader of the output goes away.


def count(n: int, noun: str) -> str:
    """``1 window``, ``3 windows``."""
    return f"{n} {noun}{'' if n == 1 else 's'}"


def filter_options(fn):
    """The ingestion options shared by ``datasets`` and ``run``."""
    options = [
        click.option("--seqmap", type=click.Path(path_type=Path), help="TrackEval seqmap (header 'name', one sequence per line)."),
        click.option("--sequences", help="Comma-separated sequence names to restrict to."),
        click.option("--keep-ignored", is_flag=True, help="Keep gt rows with flag 0 (dropped by default)."),
        click.option("--classes", help="Comma-separated class ids to keep (default: all; MOT17 1 = pedestrian)."),
        click.option("--min-visibility", type=float, default=0.0, show_default=True, help="Drop boxes less visible than this."),
        click.option("--min-size", type=float, default=0.0, show_default=True, help="Drop boxes narrower or shorter than this (pixels, after clipping)."),
        click.option("--strict", is_flag=True, help="Fail on any data problem (e.g. seqLength beyond the images on disk) instead of reporting it."),
        # Not passed to the command: box_filter reads it from the context, so each command's signature stays.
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


def box_filter(keep_ignored: bool, classes: str | None, min_visibility: float, min_size: float,
                gt_columns: int | None = None):
    """The BoxFilter of the ingestion options; ``gt_columns`` defaults to the command's --gt-columns."""
    from labelgen.mot import BoxFilter

    try:
        wanted = frozenset(int(c) for c in classes.split(",")) if classes else None
    except ValueError:
        raise ConfigError(f"--classes expects comma-separated integers, got {classes!r}") from None
    if gt_columns is None:
        ctx = click.get_current_context(silent=True)
        gt_columns = ctx.meta.get(_GT_COLUMNS_KEY, 9) if ctx is not None else 9
    return BoxFilter(keep_ignored, wanted, min_visibility, min_size, gt_columns)


def given_params(ctx: click.Context) -> list[str]:
    """The parameters of ``ctx``'s command given on the command line (or in the environment)."""
    from click.core import ParameterSource

    given = (ParameterSource.COMMANDLINE, ParameterSource.ENVIRONMENT)
    return [p.name for p in ctx.command.params if p.name and ctx.get_parameter_source(p.name) in given]


def names(text: str | None) -> list[str] | None:
    return [s.strip() for s in text.split(",") if s.strip()] if text else None
