"""One thing, one place: the one HDF5 open of an existing shard, and the flag bits named only in
:mod:`labelgen.labels`."""

from __future__ import annotations

import re
from pathlib import Path

import h5py
import numpy as np
import pytest

import labelgen
import labelgen.run.freshness
import labelgen.shard.hdf5
import labelgen.shard.reader
import labelgen.shard.validate
from labelgen.errors import ShardError
from labelgen.pipeline import shard_state
from labelgen.shard.reader import open_hdf5, open_shard
from labelgen.shard.validate import validate_shard

PACKAGE = Path(labelgen.__file__).parent


def small_hdf5(path: Path) -> Path:
    with h5py.File(path, "w") as f:
        f.create_dataset("x", data=np.arange(4096, dtype=np.float64))
    return path


def truncated_hdf5(path: Path) -> Path:
    small_hdf5(path)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])  # superblock kept, end of file gone
    return path


def not_hdf5(path: Path) -> Path:
    path.write_text("gt rows, not a shard\n")
    return path


BAD_FILES = {
    "missing": lambda tmp: tmp / "missing.h5",
    "not-hdf5": lambda tmp: not_hdf5(tmp / "notes.h5"),
    "truncated": lambda tmp: truncated_hdf5(tmp / "cut.h5"),
    "folder": lambda tmp: tmp,
}


WHY = {
    "missing": "no such file",
    "not-hdf5": "not an HDF5 file (no HDF5 signature at its start)",
    "truncated": "corrupt or truncated HDF5 file (",
    "folder": "is a folder, not a shard file",
}


@pytest.mark.parametrize("kind", list(BAD_FILES))
def test_open_hdf5_names_the_file_in_one_line_without_hdf5_internals(tmp_path, kind):
    path = BAD_FILES[kind](tmp_path)
    with pytest.raises(ShardError) as err:
        open_hdf5(path)
    message = str(err.value)
    assert message.startswith(f"{path}: cannot open as HDF5: {WHY[kind]}")
    assert "\n" not in message and "file read failed" not in message and "buf = " not in message


def test_open_hdf5_opens_a_good_file(tmp_path):
    with open_hdf5(small_hdf5(tmp_path / "ok.h5")) as f:
        assert f["x"].shape == (4096,) and f.mode == "r"


@pytest.mark.parametrize("kind", ["not-hdf5", "truncated"])
def test_every_reader_says_the_same(tmp_path, kind):
    path = BAD_FILES[kind](tmp_path)
    with pytest.raises(ShardError) as err:
        open_hdf5(path)
    message = str(err.value)
    assert validate_shard(path) == [message]
    with pytest.raises(ShardError) as err:
        open_shard(path)
    assert str(err.value) == message
    state = shard_state(path, "any-config-hash")
    assert not state.current and state.reason == message and state.replaced == "invalid"


@pytest.fixture
def opened(monkeypatch):
    """Every path given to the one open helper, whichever module calls it."""
    seen: list[Path] = []
    real = labelgen.shard.hdf5.open_hdf5

    def spy(path, mode="r"):
        seen.append(Path(path))
        return real(path, mode)

    for module in (labelgen.shard.reader, labelgen.shard.validate, labelgen.run.freshness):
        assert module.open_hdf5 is real  # each imports it by name: patched in each
        monkeypatch.setattr(module, "open_hdf5", spy)
    return seen


def test_validate_reader_and_pipeline_open_through_the_helper(tmp_path, opened):
    path = not_hdf5(tmp_path / "x.h5")
    validate_shard(path)
    assert opened == [path]
    with pytest.raises(ShardError):
        open_shard(path)
    assert opened == [path, path]
    shard_state(path, "any-config-hash")
    assert opened == [path, path, path]


def test_only_the_writer_calls_h5py_file():
    """Reads of a shard go through open_hdf5 (labelgen/shard/hdf5.py); the writer creates its file with its own options."""
    callers = sorted(
        str(p.relative_to(PACKAGE)) for p in PACKAGE.rglob("*.py") if "h5py.File(" in p.read_text()
    )
    assert callers == ["shard/hdf5.py", "shard/writer.py"]


# A bit operation on a literal where flags are concerned: `flags & 1`, `flags & ~np.uint8(0b111)`, `| 4`.
LITERAL_BITS = re.compile(r"[&|^]=?\s*~?\s*(?:np\.uint8\()?\s*(?:0b[01]+|0x[0-9a-fA-F]+|\d+)\b")


def test_flag_bits_are_named_only_in_labels():
    offenders = []
    for path in sorted(PACKAGE.rglob("*.py")):
        if path.name == "labels.py" and path.parent == PACKAGE:
            continue  # where FLAG_* are defined
        for number, line in enumerate(path.read_text().splitlines(), 1):
            if "flag" in line.lower() and LITERAL_BITS.search(line.split("#")[0]):
                offenders.append(f"{path.relative_to(PACKAGE)}:{number}: {line.strip()}")
    assert offenders == []


@pytest.mark.parametrize("module", ["shard/contents.py", "demo.py", "qa/metrics.py"])
def test_flag_readers_import_the_labels_constants(module):
    source = (PACKAGE / module).read_text()
    assert re.search(r"^from labelgen\.labels import .*\b(FLAG_|FLAGGED|count_flagged)", source, re.MULTILINE), module
