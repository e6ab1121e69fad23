"""What a shard's labels were computed from, fingerprinted cheaply, so that a rerun knows whether a
shard on disk is still current (``labelgen run`` redoes it when not, saying what changed).

A shard records the fingerprint in its root attribute ``input_fingerprint`` (a JSON string):

* ``source``: the absolute path of the sequence folder;
* ``seqinfo.ini`` and ``gt/gt.txt``: the SHA-256 of their contents (``null`` without gt);
* ``images``: the image folder, the number of images labelled and one SHA-256 over their names,
  sizes and modification times; with ``verify`` (``--verify-images``) also ``content``, one
  SHA-256 over their names and contents;
* ``teachers``: per role (``depth``, ``segmenter``) the teacher's name and what it reads besides
  the frames (:meth:`teachers.base.Teacher.input_paths`, found from its options without loading
  it): a checkpoint file or model folder by SHA-256 (cached, see :class:`HashCache`), a
  per-sequence file or folder (``file`` teachers' maps and masks) like the images.

Cost: a stat per image and per teacher file, and reading seqinfo.ini and gt.txt; a checkpoint is
hashed once and then found in the cache while its size, modification time and inode stay the
same. The run options themselves are ``config_hash``, not part of this fingerprint.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from pathlib import Path
from typing import Any, Iterable, Mapping

from labelgen.mot import Sequence
from teachers.base import sha256_file

VERSION = 1
ATTRIBUTE = "input_fingerprint"
CACHE_NAME = ".labelgen-sha256-cache.json"  # in the output folder


class HashCache:
    """SHA-256 of files, reused while a file's (size, mtime, inode, ctime) stay the same.

    With ``path`` the cache is also kept in that JSON file (the output folder's
    ``.labelgen-sha256-cache.json``), so a multi-GB checkpoint is hashed once, not once per run;
    it is rewritten atomically, and an unreadable cache file is simply ignored. Replacing a file
    at the same path changes its stamp, so it is hashed again.
    """

    def __init__(self, path: Path | None = None) -> None:
        self.path = Path(path) if path is not None else None
        self._entries: dict[str, dict[str, Any]] = {}
        self._dirty = False
        if self.path is not None:
            self._entries = self._read()

    def _read(self) -> dict[str, dict[str, Any]]:
        try:
            data = json.loads(self.path.read_text())  # type: ignore[union-attr]
        except (OSError, ValueError):
            return {}
        files = data.get("files") if isinstance(data, dict) and data.get("version") == VERSION else None
        return {k: v for k, v in files.items() if isinstance(v, dict)} if isinstance(files, dict) else {}

    @staticmethod
    def _stamp(stat: os.stat_result) -> list[int]:
        return [stat.st_size, stat.st_mtime_ns, stat.st_ino, stat.st_ctime_ns]

    def sha256(self, path: Path) -> str:
        """Hex SHA-256 of the file ``path`` (from the cache when its stamp is unchanged)."""
        path = Path(path)
        key = str(path.resolve())
        stamp = self._stamp(path.stat())
        entry = self._entries.get(key)
        if entry is not None and entry.get("stamp") == stamp and isinstance(entry.get("sha256"), str):
            return entry["sha256"]
        digest = sha256_file(path)
        self._entries[key] = {"stamp": stamp, "sha256": digest}
        self._dirty = True
        return digest

    def known_valid(self, shard: Path) -> bool:
        """True if ``shard`` passed ``labelgen validate`` with its present stamp (size, mtime,
        inode, ctime): a shard is replaced by a rename, which changes the stamp, so a rerun over
        1,000 current shards need not read each one's tables again."""
        try:
            stamp = self._stamp(Path(shard).stat())
        except OSError:
            return False
        entry = self._entries.get(f"valid:{Path(shard).resolve()}")
        return entry is not None and entry.get("stamp") == stamp

    def mark_valid(self, shard: Path) -> None:
        try:
            stamp = self._stamp(Path(shard).stat())
        except OSError:
            return
        self._entries[f"valid:{Path(shard).resolve()}"] = {"stamp": stamp}
        self._dirty = True

    def sha256_dir(self, path: Path) -> str:
        """One SHA-256 over a model folder, as :func:`teachers.base.sha256_dir` computes it
        (relative names and contents of its files, sorted), each file through the cache."""
        digest = hashlib.sha256()
        for file in sorted(p for p in Path(path).rglob("*") if p.is_file()):
            digest.update(str(file.relative_to(path)).encode())
            digest.update(bytes.fromhex(self.sha256(file)))
        return digest.hexdigest()

    def save(self) -> None:
        """Write the cache file if anything new was hashed (merged with what another run wrote
        meanwhile); a cache that cannot be written is only a lost speed-up."""
        if self.path is None or not self._dirty:
            return
        merged = self._read() | self._entries
        try:
            fd, tmp = tempfile.mkstemp(dir=self.path.parent, prefix=f"{self.path.name}.", suffix=".tmp")
            try:
                with os.fdopen(fd, "w") as handle:
                    json.dump({"version": VERSION, "files": merged}, handle)
                os.replace(tmp, self.path)
            finally:
                Path(tmp).unlink(missing_ok=True)
        except OSError:
            return
        self._dirty = False


def _listing(files: Iterable[Path], base: Path, verify: bool) -> dict[str, Any]:
    """Count and SHA-256 over (name, size, mtime) of ``files``; with ``verify`` also a SHA-256
    over (name, content SHA-256)."""
    stat_digest = hashlib.sha256()
    content_digest = hashlib.sha256() if verify else None
    count = 0
    for file in files:
        name = str(file.relative_to(base)) if file.is_relative_to(base) else str(file)
        st = file.stat()
        stat_digest.update(f"{name}\0{st.st_size}\0{st.st_mtime_ns}\n".encode())
        if content_digest is not None:
            content_digest.update(f"{name}\0{sha256_file(file)}\n".encode())
        count += 1
    out: dict[str, Any] = {"count": count, "stat": stat_digest.hexdigest()}
    if content_digest is not None:
        out["content"] = content_digest.hexdigest()
    return out


def _sequence_input(path: Path, sequence_dir: Path, verify: bool) -> dict[str, Any]:
    shown = str(path.relative_to(sequence_dir)) if path.is_relative_to(sequence_dir) else str(path)
    if path.is_dir():
        files = sorted(p for p in path.rglob("*") if p.is_file())
        return {"kind": "sequence", "path": shown} | _listing(files, path, verify)
    if path.is_file():
        return {"kind": "sequence", "path": shown} | _listing([path], path.parent, verify)
    return {"kind": "sequence", "path": shown, "missing": True}


def _model_input(path: Path, cache: HashCache) -> dict[str, Any]:
    shown = str(path)
    try:
        if path.is_file():
            return {"kind": "model", "path": shown, "sha256": cache.sha256(path)}
        if path.is_dir():
            return {"kind": "model", "path": shown, "sha256": cache.sha256_dir(path)}
    except OSError as exc:
        return {"kind": "model", "path": shown, "unreadable": exc.strerror or str(exc)}
    # Not there: the teacher says so when it loads; the fingerprint only records it.
    return {"kind": "model", "path": shown, "missing": True}


def _hub_snapshot(model_id: str) -> Path | None:
    """The locally cached snapshot of a hub model id, or None (never downloads)."""
    try:
        from huggingface_hub import snapshot_download

        return Path(snapshot_download(model_id, local_files_only=True, allow_patterns=["*.json", "*.safetensors"]))
    except Exception:  # noqa: BLE001 - not cached, not a hub id, no huggingface_hub: nothing to record
        return None


def teacher_inputs(
    cls: type, options: Mapping[str, Any], sequence_dir: Path, cache: HashCache, verify: bool = False
) -> dict[str, Any]:
    """The fingerprint of what teacher class ``cls`` with ``options`` reads for ``sequence_dir``."""
    record: dict[str, Any] = {"name": getattr(cls, "name", cls.__name__)}
    inputs: dict[str, Any] = {}
    input_paths = getattr(cls, "input_paths", None)
    found = input_paths(options, sequence_dir) if input_paths is not None else {}
    for key, (kind, path) in sorted(found.items()):
        path = Path(path)
        inputs[key] = _sequence_input(path, sequence_dir, verify) if kind == "sequence" else _model_input(path, cache)
    if not getattr(cls, "stand_in", False):
        # A real teacher given a hub id loads the locally cached snapshot: fingerprint that.
        for key, opt in getattr(cls, "options", {}).items():
            value = options.get(key, getattr(opt, "default", None))
            if key in inputs or not isinstance(value, str) or value.count("/") != 1 or Path(value).expanduser().exists():
                continue
            snapshot = _hub_snapshot(value)
            inputs[key] = (
                _model_input(snapshot, cache) | {"hub": value} if snapshot is not None
                else {"kind": "hub", "path": value, "missing": True}
            )
    if inputs:
        record["inputs"] = inputs
    return record


def sequence_fingerprint(
    seq: Sequence,
    teachers: Mapping[str, tuple[type, Mapping[str, Any]]],
    cache: HashCache | None = None,
    verify: bool = False,
) -> dict[str, Any]:
    """The fingerprint of ``seq`` labelled by ``teachers`` (role -> (class, options)).

    ``verify`` also hashes the contents of every image (and of the teachers' per-sequence files).
    """
    cache = cache if cache is not None else HashCache()
    base = seq.path
    image_dir = seq.image_paths[0].parent if seq.image_paths else base
    fingerprint: dict[str, Any] = {
        "version": VERSION,
        "source": str(seq.path.resolve()),
        "seqinfo.ini": sha256_file(seq.info.path),
        "gt/gt.txt": sha256_file(seq.gt_path) if seq.gt_path is not None else None,
        "images": {"dir": str(image_dir.relative_to(base)) if image_dir.is_relative_to(base) else str(image_dir)}
        | _listing(seq.image_paths, base, verify),
        "teachers": {
            role: teacher_inputs(cls, options, seq.path, cache, verify) for role, (cls, options) in sorted(teachers.items())
        },
    }
    return fingerprint


def encode(fingerprint: Mapping[str, Any]) -> str:
    """The attribute's text: compact JSON, keys sorted."""
    return json.dumps(fingerprint, sort_keys=True, separators=(",", ":"))


def decode(text: Any) -> dict[str, Any] | None:
    """A recorded fingerprint, or None if ``text`` is not one."""
    if isinstance(text, bytes):
        text = text.decode("utf-8", "replace")
    if not isinstance(text, str):
        return None
    try:
        value = json.loads(text)
    except ValueError:
        return None
    return value if isinstance(value, dict) and "version" in value else None


def _listing_changed(old: Any, new: Mapping[str, Any], verify: bool) -> str | None:
    """Why two listings differ ("", "count", ...) or None if they are the same. With ``verify``
    and a content hash on both sides the contents decide, whatever the modification times."""
    if not isinstance(old, dict):
        return "unrecorded"
    if old.get("missing") != new.get("missing"):
        return "missing" if new.get("missing") else "appeared"
    if old.get("count") != new.get("count"):
        return f"{old.get('count')} -> {new.get('count')} files"
    if verify:
        if "content" not in old:
            return "no content hash recorded"
        return "contents" if old["content"] != new.get("content") else None
    return "names, sizes or modification times" if old.get("stat") != new.get("stat") else None


def lacks_content(old: Mapping[str, Any]) -> bool:
    """Whether a recorded fingerprint lacks the content hash of its images or of a per-sequence
    teacher input (written without ``--verify-images``)."""
    listings = [old.get("images") or {}] + [
        value for teacher in (old.get("teachers") or {}).values() for value in (teacher.get("inputs") or {}).values()
        if isinstance(value, dict) and value.get("kind") == "sequence" and not value.get("missing")
    ]
    return any(isinstance(listing, dict) and "content" not in listing for listing in listings)


def differences(old: Mapping[str, Any], new: Mapping[str, Any], verify: bool = False) -> list[str]:
    """What changed between a shard's recorded fingerprint ``old`` and the current ``new``, each
    as a short phrase ("gt/gt.txt changed"); empty when the shard is current."""
    if old.get("version") != new.get("version"):
        return [f"input fingerprint format {old.get('version')} (this labelgen records {new.get('version')})"]
    changes: list[str] = []
    if old.get("source") != new.get("source"):
        changes.append(f"source folder changed (the shard was written from {old.get('source')})")
    for name in ("seqinfo.ini", "gt/gt.txt"):
        if old.get(name) != new.get(name):
            changes.append(f"{name} changed" if old.get(name) and new.get(name) else f"{name} {'removed' if old.get(name) else 'added'}")
    images_old, images_new = old.get("images") or {}, new.get("images") or {}
    why = _listing_changed(images_old, images_new, verify)
    if why == "no content hash recorded":
        changes.append("the shard records no image content hash (first --verify-images run)")
    elif why == "contents":
        changes.append(f"image contents changed in {images_new.get('dir')}/")
    elif why is not None:
        changes.append(f"images changed in {images_new.get('dir')}/ ({why})")
    teachers_old, teachers_new = old.get("teachers") or {}, new.get("teachers") or {}
    for role in sorted(set(teachers_old) | set(teachers_new)):
        was, now = teachers_old.get(role) or {}, teachers_new.get(role) or {}
        label = f"{role} teacher '{now.get('name', was.get('name'))}'"
        if was.get("name") != now.get("name"):
            changes.append(f"{role} teacher changed ({was.get('name')} -> {now.get('name')})")
            continue
        inputs_old, inputs_new = was.get("inputs") or {}, now.get("inputs") or {}
        for key in sorted(set(inputs_old) | set(inputs_new)):
            a, b = inputs_old.get(key), inputs_new.get(key)
            if a == b:
                continue
            if b is None:
                changes.append(f"{label}: input {key}={a.get('path')} no longer found")
                continue
            where = f"{label}: {key}={b.get('path')}"
            if b.get("kind") == "sequence":
                why = _listing_changed(a, b, verify)
                if why is None:
                    continue
                changes.append(f"{where} changed ({why})" if why != "unrecorded" else f"{where} is new")
            elif a is None:
                changes.append(f"{where} is new")
            elif b.get("missing") or a.get("missing"):
                changes.append(f"{where} {'is missing' if b.get('missing') else 'appeared'}")
            elif a.get("sha256") != b.get("sha256") or a.get("path") != b.get("path"):
                changes.append(
                    f"{where} changed (sha256 {str(a.get('sha256'))[:12]} -> {str(b.get('sha256'))[:12]})"
                )
            else:
                changes.append(f"{where} changed")
    known = {"version", "source", "seqinfo.ini", "gt/gt.txt", "images", "teachers"}
    for key in sorted((set(old) | set(new)) - known):
        if old.get(key) != new.get(key):
            changes.append(f"{key} changed")
    return changes
