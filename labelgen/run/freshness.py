"""What a run finds on disk: the state of each shard under its final name, and the output folder.

A shard is current only when it opens, has this labelgen's schema version, was written with the
same configuration (``config_hash``), records the same input fingerprint
(:mod:`labelgen.fingerprint`) and follows its schema; otherwise :func:`shard_state` says why it
is (re)done. Shards are ``OUT/<sequence folder>.h5`` (:func:`shard_name`); two sequences that
would write one shard, and an ``--out`` that cannot take shards, are errors before anything runs.
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

from labelgen import fingerprint as fp
from labelgen.errors import ConfigError, ShardError
from labelgen.mot import Sequence
from labelgen.shard.hdf5 import open_hdf5
from schemas import CURRENT_VERSION


@dataclass(frozen=True)
class ShardState:
    """What a rerun finds under a shard's final name.

    ``current``: complete, valid, same configuration and same inputs (skip it). Otherwise
    ``reason`` says why it is (re)done, and ``replaced`` is the SequenceResult.replaced kind
    ("" when there is no shard yet).
    """

    current: bool
    reason: str = ""
    replaced: str = ""
    #: Current but for the content hashes a first ``--verify-images`` run asks for, its images'
    #: names, sizes and times unchanged: record them in the shard instead of relabelling it.
    record_hashes: bool = False


def _attr_text(value: object) -> str | None:
    if isinstance(value, bytes):
        return value.decode("utf-8", "replace")
    return value if isinstance(value, str) else None


def shard_state(
    path: Path, config_hash: str, fingerprint: dict | None = None, verify_images: bool = False,
    cache: fp.HashCache | None = None,
) -> ShardState:
    """Is the shard under ``path`` current for ``config_hash`` and the input ``fingerprint``
    (:func:`labelgen.fingerprint.sequence_fingerprint`; None: compare the configuration only)?

    A shard is current only when it opens, has this labelgen's schema version, was written with
    the same configuration, records an input fingerprint equal to ``fingerprint`` and follows
    its schema (``labelgen validate``; skipped when ``cache`` knows it valid with its present
    size, times and inode); the reason otherwise is a phrase such as "gt/gt.txt changed".
    """
    path = Path(path)
    if not path.exists():
        return ShardState(False)
    try:
        f = open_hdf5(path)
    except ShardError as exc:
        return ShardState(False, str(exc), "invalid")
    with f:
        version = f.attrs.get("schema_version")
        if version is None or "instances" not in f:
            return ShardState(False, f"{path.name} is not a complete labelgen shard", "invalid")
        if int(version) != CURRENT_VERSION:
            return ShardState(
                False, f"{path.name} has schema version {int(version)}, this labelgen writes {CURRENT_VERSION}", "invalid"
            )
        if _attr_text(f.attrs.get("config_hash")) != config_hash:
            return ShardState(False, f"{path.name} was written with another configuration (config_hash differs)", "config")
        recorded = f.attrs.get(fp.ATTRIBUTE)
    if fingerprint is not None:
        if recorded is None:
            return ShardState(False, f"{path.name} records no input fingerprint (written by an older labelgen)", "invalid")
        old = fp.decode(recorded)
        if old is None:
            return ShardState(False, f"{path.name}: its input fingerprint is unreadable", "invalid")
        changes = fp.differences(old, fingerprint, verify_images)
        if changes and verify_images and not fp.differences(old, fingerprint, False) and fp.lacks_content(old):
            return ShardState(False, f"{path.name} records no content hashes yet (names, sizes and times unchanged)",
                              record_hashes=True)
        if changes:
            return ShardState(False, "; ".join(changes), "inputs")
    from labelgen.shard.validate import validate_shard

    if cache is None or not cache.known_valid(path):
        errors = validate_shard(path)
        if errors:
            more = f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""
            return ShardState(False, f"{path.name} does not follow its schema: {errors[0]}{more}", "invalid")
        if cache is not None:
            cache.mark_valid(path)
    return ShardState(True, "shard is up to date (same configuration and inputs; --force redoes it)")


def check_out_dir(out_dir: Path) -> None:
    """Create ``out_dir`` if needed and make sure files can be written in it, before any teacher
    loads: a file, or a folder that cannot be created or written, is one ConfigError naming it."""
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise ConfigError(f"--out {out_dir}: exists and is not a folder")
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"--out {out_dir}: cannot create the output folder: {exc.strerror or exc}") from None
    try:
        fd, probe = tempfile.mkstemp(dir=out_dir, prefix=".labelgen-write-test-")
    except OSError as exc:
        raise ConfigError(f"--out {out_dir}: cannot write in the output folder: {exc.strerror or exc}") from None
    os.close(fd)
    Path(probe).unlink(missing_ok=True)


def shard_name(seq: Sequence) -> str:
    """The shard file name of a sequence: ``<name>.h5`` (its seqinfo.ini name)."""
    return f"{seq.name}.h5"


def check_collisions(seqs: list[Sequence], out_dir: Path) -> None:
    """Two sequences that would write the same ``OUT/<name>.h5`` are a ConfigError naming both
    folders, raised before anything runs.

    Shards stay ``OUT/<name>.h5`` whatever the root holds (rather than ``OUT/<split>/<name>.h5``
    for roots with several splits): a shard's path then never depends on which other folders
    the root happens to contain (adding a ``val/`` beside ``train/`` would otherwise move every
    shard and orphan the ones on disk), the single-split layout the README, the Makefile, the
    tests and every consumer use is the only layout, and the rare root that holds one name in
    two splits (half-train / half-val MOT17) is labelled one split per ``--out``, which the
    error says.
    """
    seen: dict[str, Sequence] = {}
    for seq in seqs:
        name = shard_name(seq)
        other = seen.setdefault(name, seq)
        if other is not seq:
            raise ConfigError(
                f"sequences {other.path} and {seq.path} would both write {Path(out_dir) / name}; "
                "label each split into its own --out (e.g. labelgen run ROOT/train --out OUT/train)"
            )


# -- what a failed attempt leaves: a small record beside the shards ------------------------------


def failure_path(shard: Path) -> Path:
    """The failure record of a shard: ``.<name>.h5.failed.json`` beside it."""
    shard = Path(shard)
    return shard.with_name(f".{shard.name}.failed.json")


def record_failure(shard: Path, reason: str, attempts: int = 1) -> None:
    """Keep why the last attempt at ``shard`` failed (read by ``labelgen status``, for every task
    of a job array); best effort: a record that cannot be written is only a lost note."""
    import json
    import socket
    import time

    from labelgen.atomic import atomic_write

    record = {"reason": reason, "attempts": attempts, "host": socket.gethostname(), "pid": os.getpid(),
              "time": time.strftime("%Y-%m-%d %H:%M:%S %Z")}
    try:
        with atomic_write(failure_path(shard)) as partial:
            partial.write_text(json.dumps(record))
    except OSError:
        pass


def read_failure(shard: Path) -> dict | None:
    """The failure record of ``shard`` (None: none, or unreadable)."""
    import json

    try:
        record = json.loads(failure_path(shard).read_text())
    except (OSError, ValueError):
        return None
    return record if isinstance(record, dict) and isinstance(record.get("reason"), str) else None


def clear_failure(shard: Path) -> None:
    failure_path(shard).unlink(missing_ok=True)


def record_hashes(path: Path, fingerprint: dict) -> None:
    """Write ``fingerprint`` (with content hashes) into the current shard ``path``: the first
    ``--verify-images`` run over shards written without them (the caller holds the shard's lock).
    The shard is copied, changed and renamed over itself: a stop midway leaves the old shard whole."""
    import shutil

    from labelgen.atomic import atomic_write
    from labelgen.shard.hdf5 import open_hdf5

    with atomic_write(path) as partial:
        shutil.copyfile(path, partial)
        with open_hdf5(partial, "r+") as f:
            f.attrs[fp.ATTRIBUTE] = fp.encode(fingerprint)
