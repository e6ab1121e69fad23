"""Finding sequences: a dataset root with split folders, one split folder, or one sequence."""

from __future__ import annotations

from pathlib import Path

from labelgen.errors import DataError
from labelgen.mot.sequence import SPLITS


def _is_sequence_dir(path: Path) -> bool:
    return (path / "seqinfo.ini").is_file()


def _looks_like_sequence(path: Path) -> bool:
    """A folder meant as a sequence even if broken: has seqinfo.ini, img1/ or gt/."""
    return _is_sequence_dir(path) or (path / "img1").is_dir() or (path / "gt").is_dir()


def read_seqmap(path: Path) -> list[str]:
    """TrackEval seqmap: a header line ``name``, then one sequence name per line."""
    return [name for name, _ in _seqmap_entries(path)]


def _seqmap_entries(path: Path) -> list[tuple[str, int]]:
    """(name, 1-based line number) of each non-blank line after the header."""
    path = Path(path)
    try:
        lines = path.read_text(encoding="utf-8-sig").splitlines()
    except OSError as exc:
        raise DataError(f"cannot read seqmap: {exc.strerror or exc}", path) from None
    if not lines or lines[0].strip().lower() != "name":
        raise DataError("a seqmap starts with the header line 'name'", path, 1)
    return [(line.strip(), number) for number, line in enumerate(lines[1:], start=2) if line.strip()]


def discover(
    root: Path, seqmap: Path | None = None, sequences: list[str] | None = None
) -> list[Path]:
    """Sequence folders under ``root``, sorted by split then name, optionally restricted.

    ``seqmap`` and ``sequences`` each restrict the list (given both, a sequence must be in
    both); a name that matches no folder is an error, naming the seqmap file and line when
    it came from one. The order stays split, then name.
    """
    root = Path(root)
    if not root.is_dir():
        raise DataError("dataset root does not exist or is not a folder", root)
    if _is_sequence_dir(root):
        found = [root]
    else:
        candidates: list[Path] = []
        split_dirs = [root / s for s in SPLITS if (root / s).is_dir()]
        for folder in split_dirs or [root]:
            candidates += sorted(p for p in folder.iterdir() if p.is_dir() and _looks_like_sequence(p))
        if not candidates:
            raise DataError(
                "no sequences found: expected a sequence folder (with seqinfo.ini), a split folder of "
                "sequences, or a dataset root with train/, val/ or test/",
                root,
            )
        found = candidates
    names = {p.resolve().name for p in found}  # folder names: a sequence is its folder (labelgen.mot.naming)
    if seqmap is not None:
        entries = _seqmap_entries(seqmap)
        if not entries:
            raise DataError("seqmap lists no sequences after its header", seqmap)
        for name, line in entries:
            if name not in names:
                raise DataError(f"sequence {name!r} not found under {root}", seqmap, line)
        found = [p for p in found if p.resolve().name in {name for name, _ in entries}]
    if sequences:
        for name in sequences:
            if name not in names:
                raise DataError(f"sequence {name!r} (from --sequences) not found", root)
        found = [p for p in found if p.resolve().name in set(sequences)]
    return found
