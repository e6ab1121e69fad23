"""A run's configuration: what decides a shard's content (:class:`RunConfig`, hashed) and how the
run goes (:class:`RunOptions`, not hashed).

:class:`RunConfig` holds what every profile reads (teachers, features, depth maps, storage, box
filters) and the chosen profile itself, a :class:`labelgen.profiles.base.Profile` whose fields are
its own settings: ``RunConfig(profile=DeptrMotProfile(trainer_inputs=("native",)))``, or a profile
name for its defaults (``RunConfig(profile="deptr-mot")``). An option a run does not read is an
error naming it (the one rule, :func:`check_options_read`): a depth compression without depth
maps, a feature dtype without features, on the command line another profile's option.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import MISSING, dataclass, field, fields
from pathlib import Path
from typing import Any, Iterable, Mapping

from labelgen.errors import ConfigError
from labelgen.mot import BoxFilter
from labelgen.profiles import profile_class, profile_names
from labelgen.profiles.base import Profile, get_profile
from labelgen.profiles.default import DefaultProfile
from labelgen.shard.storage import Storage
from schemas import CURRENT_VERSION
from teachers import registry


@dataclass(frozen=True)
class RunConfig:
    """Everything that decides a shard's content (hashed into ``config_hash``)."""

    depth: str = "groundplane"
    segmenter: str = "occluder"
    features: tuple[str, ...] = ()
    save_depth: bool = False
    depth_compression: str = "gzip"
    feature_compression: str = "none"
    feature_dtype: str = "float16"
    box_filter: BoxFilter = field(default_factory=BoxFilter)
    profile: Profile = field(default_factory=DefaultProfile)  # or a profile's name: its defaults

    def __post_init__(self) -> None:
        object.__setattr__(self, "profile", get_profile(self.profile))
        object.__setattr__(self, "features", tuple(self.features))
        self.storage  # noqa: B018 - checks the compressions and the feature dtype
        if self.features:  # the profile's rules for the maps asked for (e.g. deptr-mot: a loss-ready form)
            self.profile.stored_features(self.features, {})
        check_options_read(self, [f.name for f in fields(self) if getattr(self, f.name) != _default(f)])

    @property
    def storage(self) -> Storage:
        return Storage(self.depth_compression, self.feature_compression, self.feature_dtype)

    def offered_features(self) -> Mapping[str, float]:
        """The feature maps the depth teacher offers for its options (resolved without building it)."""
        depth_cls, depth_opts = registry.resolve(registry.DEPTH, self.depth)
        return depth_cls.resolve(depth_opts).features  # type: ignore[attr-defined]

    def stored_features(self) -> tuple[str, ...]:
        """The feature maps a run stores (the profile's choice from those asked for and offered)."""
        return self.profile.stored_features(self.features, self.offered_features())

    def config_hash(self) -> str:
        """Stable SHA-256 over the typed, defaulted teacher options, the run settings and the profile's."""
        depth_cls, depth_opts = registry.resolve(registry.DEPTH, self.depth)
        seg_cls, seg_opts = registry.resolve(registry.SEGMENTER, self.segmenter)
        payload = self.profile.hash_payload() | {
            "schema_version": CURRENT_VERSION,
            "depth": [depth_cls.name, _hashed_options(depth_cls, depth_opts)],
            "segmenter": [seg_cls.name, _hashed_options(seg_cls, seg_opts)],
            "features": list(self.features),
            "save_depth": self.save_depth,
            "depth_compression": self.depth_compression,
            "feature_compression": self.feature_compression,
            "feature_dtype": self.feature_dtype,
            "box_filter": self.box_filter.describe(),
        }
        return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()


def _default(f: Any) -> Any:
    return f.default_factory() if f.default_factory is not MISSING else f.default


def _hashed_options(cls: type, options: dict) -> dict[str, str]:
    """A teacher's options as the config hash sees them: those that change labels (not batch sizes)."""
    return {k: str(v) for k, v in options.items() if cls.options[k].affects_labels}


#: The common options' flags, for messages.
FLAGS = {"depth_compression": "--depth-compression", "feature_compression": "--feature-compression",
         "feature_dtype": "--feature-dtype"}


def check_options_read(config: RunConfig, given: Iterable[str]) -> None:
    """A ConfigError for an option in ``given`` (RunConfig field names) that a run of ``config``
    does not read: the depth compression without ``save_depth``, the feature storage without
    feature maps to store."""
    given = set(given)
    if "depth_compression" in given and not config.save_depth:
        raise ConfigError("depth_compression (--depth-compression) is not read without --save-depth: no depth maps are stored")
    storage = sorted(given & {"feature_compression", "feature_dtype"})
    if storage and not config.stored_features():
        raise ConfigError(
            f"{storage[0]} ({FLAGS[storage[0]]}) is not read: this run stores no feature maps (--features names them)"
        )


def profile_flags() -> dict[str, tuple[str, list[str]]]:
    """Each flag the built-in and installed profiles declare -> (its field name, the profiles that read it)."""
    out: dict[str, tuple[str, list[str]]] = {}
    for name in profile_names():
        try:
            cls = profile_class(name)
        except ConfigError:
            continue  # a broken plugin: using it says so
        for field_name, (_, spec) in cls.option_specs().items():
            out.setdefault(spec.flag, (field_name, []))[1].append(name)
    return out


def check_profile_flags(profile: Profile, given_flags: Iterable[str]) -> None:
    """A ConfigError for the first of ``given_flags`` (the command line's) that another profile
    reads and ``profile`` does not: ``--window`` with ``--profile deptr-mot``."""
    own = {spec.flag for _, spec in profile.option_specs().values()}
    readers = profile_flags()
    for flag in given_flags:
        if flag in readers and flag not in own:
            field_name, others = readers[flag]
            raise ConfigError(
                f"{field_name} ({flag}) is not read by --profile {profile.name} ({profile.why_not}); "
                f"it is read by --profile {' / '.join(others)}"
            )


@dataclass(frozen=True)
class RayOptions:
    """``--ray-address`` (None: $RAY_ADDRESS if set, else a new local Ray instance; ``auto``: the
    running cluster), ``--workers`` (actors; default one per GPU, or one per CPU without
    ``--device cuda``) and ``--gpus-per-worker`` (default 1 with ``--device cuda``)."""

    address: str | None = None
    workers: int | None = None
    gpus_per_worker: float | None = None
    #: CPUs each actor asks for (None: its decode threads and its main thread, decode_workers + 1).
    cpus_per_worker: float | None = None
    #: A Ray runtime environment for the actors (``py_modules``, ``working_dir``, ``pip`` ...): how
    #: plugin teachers and profiles reach the workers; a dict, or the path of a JSON file holding one.
    runtime_env: dict | str | Path | None = None


@dataclass(frozen=True)
class RunOptions:
    """How a run goes, beyond what its shards hold (not hashed).

    ``device``: where teachers run; ``seqmap``/``sequences``: restrict the sequences; ``strict``:
    data problems are errors; ``force``: redo current shards; ``progress``: a bar on stderr;
    ``keep_going``: a failing sequence is reported and the others run; ``decode_workers``: image
    decoding threads; ``verify_images``: hash image contents for freshness; ``wait_for_locks``:
    wait for shards another run writes; ``shard``: a job array task (index, count); ``executor``
    and ``ray``: where sequences are labelled; ``allow_empty``: a run with nothing to label is no
    error; ``retries``: with Ray, how often a sequence whose worker died (a lost node, an OOM kill)
    is started again on another worker (a data error is never retried).
    """

    device: str = "cpu"
    seqmap: Path | None = None
    sequences: tuple[str, ...] | None = None
    strict: bool = False
    force: bool = False
    progress: bool = True
    keep_going: bool = True
    decode_workers: int = 2
    verify_images: bool = False
    wait_for_locks: bool = False
    shard: tuple[int, int] | None = None
    executor: str = "local"
    ray: RayOptions = field(default_factory=RayOptions)
    allow_empty: bool = False
    retries: int = 2  # times a sequence whose worker died is started again elsewhere (Ray)

    def __post_init__(self) -> None:
        workers = self.decode_workers
        if isinstance(workers, bool) or not isinstance(workers, int) or workers < 0:
            raise ConfigError(f"decode_workers (--decode-workers) {workers!r}: must be a whole number >= 0 (0: no threads)")
        if self.sequences is not None:
            object.__setattr__(self, "sequences", tuple(self.sequences))
        if isinstance(self.retries, bool) or not isinstance(self.retries, int) or self.retries < 0:
            raise ConfigError(f"retries (--retries) {self.retries!r}: must be a whole number >= 0")

    @classmethod
    def names(cls) -> set[str]:
        return {f.name for f in fields(cls)}
