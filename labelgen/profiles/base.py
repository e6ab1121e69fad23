"""What every labelling profile shares: the run options, and which of them a profile reads.

**One rule for every option.** An option that the chosen profile (or executor) does not read is
an error naming the option and what reads it, never silently ignored: ``--window`` with
``--profile deptr-mot``, ``--clip-length`` without it, ``--depth-compression`` without
``--save-depth``. :func:`check_options_read` applies the rule to the options a caller *gave*:
the command line's explicit options, or in Python the :class:`~labelgen.pipeline.RunConfig`
fields (and :func:`~labelgen.pipeline.run_dataset` keywords) that differ from their defaults.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, ClassVar, Iterable

from labelgen.errors import ConfigError

if TYPE_CHECKING:
    from labelgen.pipeline import RunConfig

#: Every run option a profile may read, by its Python name (RunConfig field or run_dataset keyword) ->
#: its flag. (The executors' own options are checked by :func:`labelgen.executors.check_executor`.)
OPTION_FLAGS: dict[str, str] = {
    "depth": "--depth", "segmenter": "--segmenter", "features": "--features", "save_depth": "--save-depth",
    "depth_compression": "--depth-compression", "feature_compression": "--feature-compression",
    "feature_dtype": "--feature-dtype", "box_filter": "the box filters", "profile": "--profile",
    "window": "--window", "stride": "--stride", "keep_overlaps": "--keep-overlaps", "labels_on": "--labels-on",
    "clip_length": "--clip-length", "clip_interval": "--clip-interval", "trainer_inputs": "--trainer-input",
    "feature_format": "--feature-format", "decode_workers": "--decode-workers", "device": "--device",
}

#: Options read only when feature maps are stored.
FEATURE_STORAGE_OPTIONS = frozenset({"feature_compression", "feature_dtype"})
#: Options every profile reads (whatever the executor).
COMMON_OPTIONS = frozenset({"depth", "segmenter", "features", "save_depth", "box_filter", "profile", "decode_workers",
                            "device"})


def flag(name: str) -> str:
    """``window (--window)``: how an option is named in messages, for the CLI and Python alike."""
    shown = OPTION_FLAGS.get(name)
    return f"{name} ({shown})" if shown and shown.startswith("--") else name


class Profile:
    """A labelling profile's declarations; the label job of each profile lives in its module.

    ``reads``: the run options this profile reads beyond :data:`COMMON_OPTIONS`; :meth:`options_read`
    adds those that apply only with others (``depth_compression`` with ``save_depth``, the feature
    storage options when feature maps are stored).
    """

    name: ClassVar[str] = ""
    summary: ClassVar[str] = ""  # one line: what the profile is for
    reads: ClassVar[frozenset[str]] = frozenset()
    why_not: ClassVar[str] = ""  # completes "... is not read by --profile NAME (...)": how this profile works

    def stored_features(self, config: "RunConfig") -> tuple[str, ...]:
        """The feature maps a run of ``config`` stores (by default the ones asked for)."""
        return tuple(config.features)

    def options_read(self, config: "RunConfig") -> frozenset[str]:
        """Every option a run of ``config`` under this profile reads."""
        read = set(COMMON_OPTIONS | self.reads)
        if config.save_depth:
            read.add("depth_compression")
        if self.stored_features(config):
            read |= FEATURE_STORAGE_OPTIONS
        return frozenset(read)


def check_options_read(profile: Profile, others: Iterable[Profile], config: "RunConfig", given: Iterable[str]) -> None:
    """A ConfigError for the first option in ``given`` (names of :data:`OPTION_FLAGS`; others are
    not a profile's business) that a run of ``config`` under ``profile`` does not read, saying what
    reads it."""
    read = profile.options_read(config)
    order = list(OPTION_FLAGS)
    for name in sorted(set(given) & set(OPTION_FLAGS), key=order.index):
        if name in read:
            continue
        if name == "depth_compression" and not config.save_depth:
            raise ConfigError(f"{flag(name)} is not read without --save-depth: no depth maps are stored")
        if name in FEATURE_STORAGE_OPTIONS:
            raise ConfigError(f"{flag(name)} is not read: this run stores no feature maps (--features names them)")
        readers = [p.name for p in others if p.name != profile.name and name in p.reads]
        where = f"; it is read by --profile {' / '.join(readers)}" if readers else ""
        raise ConfigError(f"{flag(name)} is not read by --profile {profile.name} ({profile.why_not}){where}")
