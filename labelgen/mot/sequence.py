"""One MOT sequence on disk: its metadata, its images, and its filtered gt boxes per frame.

Naming and numbering (:mod:`labelgen.mot.naming`): a sequence is named after its folder; a
frame's number is the number in its image's name (``000042.jpg`` is gt frame 42; names from
``000000`` are numbered from 0, frame = number + 1), so a gap in the images stays a gap and a
stray file never shifts a label onto another image. Files that do not follow the sequence's
naming pattern are left out and reported. Only when no image name carries a number is gt frame
k the k-th image of the sorted image directory.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

import numpy as np

from labelgen.errors import DataError
from labelgen.mot.boxes import Boxes, BoxFilter, DropCounts, MOT_CLASSES, pixel_regions
from labelgen.mot.gt import GtTable, read_gt
from labelgen.mot.images import load_rgb
from labelgen.mot.naming import listed, number_images, sequence_name
from labelgen.mot.seqinfo import SeqInfo, read_seqinfo
from teachers.base import SequenceInfo

SPLITS = ("train", "val", "test")

# Every reason a gt row is dropped at ingestion (the counts ``labelgen datasets`` prints); a row
# is counted under the first that applies. The first five are also reported as problems.
DROP_REASONS = {
    "negative size": "box width or height < 0",
    "frame < 1": "gt frames are 1-based",
    "negative track id": "gt ids are >= 0 (-1 marks an untracked detection)",
    "no image for frame": "the frame number has no image on disk",
    "duplicate (frame, id)": "a later row with the (frame, track id) of an earlier one",
    "ignore flag": "flag 0, unless BoxFilter.keep_ignored",
    "class filter": "class not in BoxFilter.classes",
    "visibility": "visibility below BoxFilter.min_visibility",
    "outside image or zero area": "no area, or no pixel, left after clipping to the image (in float32)",
    "too small": "clipped width or height below BoxFilter.min_size",
}


@dataclass
class Frame:
    """One frame on disk. The image is decoded only by :meth:`load_image`."""

    index: int  # 0-based position among the sequence's images
    frame: int  # gt frame number (1-based)
    image_path: Path
    boxes: Boxes
    size: tuple[int, int]  # (width, height) from seqinfo.ini

    def load_image(self, out: np.ndarray | None = None) -> np.ndarray:
        """(H, W, 3) uint8 RGB (into ``out`` when it fits, see :func:`load_rgb`); an unreadable,
        corrupt or wrongly sized image is a DataError."""
        return load_rgb(self.image_path, self.size, out)


@dataclass
class Problem:
    """A data problem that leaves the sequence usable; ``--strict`` turns it into an error."""

    message: str
    path: Path  # the file at fault
    line: int | None = None  # 1-based line of the first occurrence, if any
    count: int = 1

    def __str__(self) -> str:
        where = f"{self.path}:{self.line}" if self.line is not None else str(self.path)
        times = f" ({self.count} rows)" if self.count > 1 else ""
        return f"{where}: {self.message}{times}"

    def as_error(self) -> DataError:
        return DataError(self.message + " (--strict)", self.path, self.line)


@dataclass
class Sequence:
    """A sequence folder with ``seqinfo.ini``, images and (except test splits) ``gt/gt.txt``."""

    path: Path
    info: SeqInfo
    split: str
    image_paths: list[Path]
    frame_numbers: np.ndarray  # (F,) int64, gt frame number of each image
    numbering: str  # "name" or "position", see the module docstring
    box_filter: BoxFilter
    gt_path: Path | None
    folder_name: str = ""  # the sequence's name: its folder's (labelgen.mot.naming.sequence_name)
    pattern: str = ""  # the image naming pattern, e.g. ######.jpg
    rows_total: int = 0
    rows_kept: int = 0
    drops: DropCounts = field(default_factory=DropCounts)
    problems: list[Problem] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)  # what a user should know (logged at INFO), never an error
    classes_seen: dict[int, int] = field(default_factory=dict)  # all gt rows, before filters
    classes_kept: dict[int, int] = field(default_factory=dict)
    _boxes: dict[int, Boxes] = field(default_factory=dict, repr=False)

    @property
    def name(self) -> str:
        """The sequence's name: its folder's, whatever seqinfo.ini says (the one naming rule)."""
        return self.folder_name or sequence_name(self.path)

    @property
    def has_gt(self) -> bool:
        return self.gt_path is not None

    @property
    def num_frames(self) -> int:
        return len(self.image_paths)

    @property
    def size(self) -> tuple[int, int]:
        return self.info.width, self.info.height

    @classmethod
    def open(cls, path: Path, box_filter: BoxFilter = BoxFilter(), strict: bool = False) -> "Sequence":
        """Read metadata and gt of the sequence folder ``path`` (no image is decoded)."""
        path = Path(path)
        folder_name = sequence_name(path)
        info = read_seqinfo(path / "seqinfo.ini")
        image_dir = path / info.im_dir
        if not image_dir.is_dir():
            raise DataError(f"image directory {info.im_dir!r} named in seqinfo.ini does not exist", info.path, info.line("imDir"))
        found = number_images(image_dir, info.im_ext)
        images, numbers = list(found.paths), found.frames
        parent = path.resolve().parent.name
        split = parent if parent in SPLITS else ""
        seq = cls(
            path=path,
            info=info,
            split=split,
            image_paths=images,
            frame_numbers=numbers,
            numbering=found.numbering,
            box_filter=box_filter,
            gt_path=_gt_file(path),
            folder_name=folder_name,
            pattern=found.pattern,
        )
        seq.notes += found.notes
        if info.name and info.name != folder_name:
            seq._problem(
                f"name={info.name} differs from the folder name {folder_name}: the shard, the logs and COCO file "
                "names use the folder name",
                info.path, info.line("name"),
            )
        if found.left_out:
            seq._problem(
                f"left out {len(found.left_out)} file(s) that are not images of the naming pattern {found.pattern}: "
                f"{listed(found.left_out)}",
                image_dir,
            )
        for image, reason in found.unreadable:
            seq._problem(f"cannot read image: {reason}", image)
        if numbers[0] > 1:
            seq._problem(
                f"images start at {images[0].name}, not at frame 1: frame numbers follow the image names",
                image_dir,
            )
        if len(images) < info.seq_length:
            seq._problem(
                f"seqLength={info.seq_length} but only {len(images)} images in {info.im_dir}/ "
                f"(processing the {len(images)} that exist)",
                info.path, info.line("seqLength"),
            )
        elif len(images) > info.seq_length:
            seq._problem(
                f"seqLength={info.seq_length} but {len(images)} images in {info.im_dir}/ "
                f"(processing the first {info.seq_length})",
                info.path, info.line("seqLength"),
            )
            seq.image_paths = images[: info.seq_length]
            seq.frame_numbers = numbers[: info.seq_length]
        if seq.gt_path is not None:
            seq._load_boxes(read_gt(seq.gt_path, box_filter.gt_columns))
        if strict and seq.problems:
            raise seq.problems[0].as_error()
        return seq

    def _problem(self, message: str, path: Path, line: int | None = None, count: int = 1) -> None:
        self.problems.append(Problem(message, Path(path), line, count))

    def _load_boxes(self, gt: GtTable) -> None:
        width, height = self.size
        self.rows_total = len(gt)
        if len(gt) == 0:
            self._problem("gt file is empty: no boxes, so no labels for this sequence", gt.path)
            return
        for c, n in zip(*np.unique(gt.cls, return_counts=True)):
            self.classes_seen[int(c)] = int(n)
        keep = np.ones(len(gt), bool)

        def drop(mask: np.ndarray, reason: str, problem: str | None = None) -> None:
            assert reason in DROP_REASONS, reason
            hit = mask & keep
            count = int(hit.sum())
            if count:
                self.drops.add(reason, count)
                if problem is not None:
                    self._problem(problem, gt.path, int(gt.line[np.flatnonzero(hit)[0]]), count)
                keep[hit] = False

        w, h = gt.xywh[:, 2], gt.xywh[:, 3]
        drop((w < 0) | (h < 0), "negative size", "negative box width or height, row dropped")
        drop(gt.frame < 1, "frame < 1", "frame number < 1 (gt frames are 1-based), row dropped")
        drop(
            gt.track_id < 0,
            "negative track id",
            "negative track id (gt ids are >= 0; -1 marks an untracked detection), row dropped",
        )
        on_disk = np.isin(gt.frame, self.frame_numbers)
        last = int(self.frame_numbers.max())
        drop(
            ~on_disk,
            "no image for frame",
            f"frame number has no image (images cover frames up to {last}), row dropped",
        )
        # Duplicated (frame, track id) among the rows still kept: keep the first, drop the rest.
        alive = np.flatnonzero(keep)
        order = alive[np.lexsort((alive, gt.track_id[alive], gt.frame[alive]))]  # by frame, id, then line
        dup = np.zeros(len(gt), bool)
        same = (gt.frame[order[1:]] == gt.frame[order[:-1]]) & (gt.track_id[order[1:]] == gt.track_id[order[:-1]])
        dup[order[1:][same]] = True
        drop(dup, "duplicate (frame, id)", "duplicate (frame, track id), later row dropped")

        flt = self.box_filter
        if not flt.keep_ignored:
            drop(gt.flag == 0, "ignore flag")
        if flt.classes is not None:
            drop(~np.isin(gt.cls, list(flt.classes)), "class filter")
        if flt.min_visibility > 0:  # MOT15-style gt has visibility -1: only filter when asked
            drop(gt.visibility < flt.min_visibility, "visibility")

        with np.errstate(over="ignore"):  # x + w of a huge box is inf, then clipped like any other
            right, bottom = gt.xywh[:, 0] + w, gt.xywh[:, 1] + h
        x0 = np.clip(gt.xywh[:, 0], 0, width)
        y0 = np.clip(gt.xywh[:, 1], 0, height)
        x1 = np.clip(right, 0, width)
        y1 = np.clip(bottom, 0, height)
        # The stored box is float32: a sliver (or a box on the image's edge) can lose its area in that
        # cast, or then touch no pixel column or row (Boxes.regions); it would have no pixels to label.
        xywh32 = np.stack([x0, y0, x1 - x0, y1 - y0], 1).astype(np.float32)
        region = pixel_regions(xywh32, width, height)
        empty = (x1 <= x0) | (y1 <= y0) | (xywh32[:, 2] <= 0) | (xywh32[:, 3] <= 0)
        empty |= (region[:, 2] <= region[:, 0]) | (region[:, 3] <= region[:, 1])
        drop(empty, "outside image or zero area")
        if flt.min_size > 0:
            drop(((x1 - x0) < flt.min_size) | ((y1 - y0) < flt.min_size), "too small")

        clipped = (x0 != gt.xywh[:, 0]) | (y0 != gt.xywh[:, 1]) | (x1 != right) | (y1 != bottom)
        rows = np.flatnonzero(keep)
        self.rows_kept = int(rows.size)
        for c, n in zip(*np.unique(gt.cls[rows], return_counts=True)):
            self.classes_kept[int(c)] = int(n)
        rows = rows[np.lexsort((gt.track_id[rows], gt.frame[rows]))]
        frames = gt.frame[rows]
        starts = np.flatnonzero(np.r_[True, frames[1:] != frames[:-1]]) if rows.size else np.zeros(0, int)
        ends = np.r_[starts[1:], rows.size]
        for start, end in zip(starts, ends):
            sel = rows[start:end]
            self._boxes[int(frames[start])] = Boxes(
                track_id=gt.track_id[sel].astype(np.int32),
                xywh=xywh32[sel],
                cls=gt.cls[sel].astype(np.int32),
                visibility=gt.visibility[sel].astype(np.float32),
                clipped=clipped[sel],
            )

    def boxes(self, frame: int) -> Boxes:
        """The kept boxes of gt frame ``frame``, sorted by track id (empty if none)."""
        return self._boxes.get(int(frame)) or Boxes.empty()

    def teacher_info(self) -> SequenceInfo:
        """The record a teacher gets before this sequence's first frame: every kept gt box, in frame
        order (none for a sequence without gt)."""
        kept = [self._boxes[f] for f in sorted(self._boxes)] or [Boxes.empty()]
        return SequenceInfo(
            self.path, self.size,
            boxes=np.concatenate([b.xywh for b in kept]),
            clipped=np.concatenate([b.clipped for b in kept]),
            visibility=np.concatenate([b.visibility for b in kept]),
        )

    def frame_at(self, index: int) -> Frame:
        number = int(self.frame_numbers[index])
        return Frame(index, number, self.image_paths[index], self.boxes(number), self.size)

    def frames(self) -> Iterator[Frame]:
        """Every frame on disk in order; images are decoded lazily, one at a time."""
        for index in range(self.num_frames):
            yield self.frame_at(index)

    def summary(self) -> dict:
        """Counts for ``labelgen datasets`` (and the run log)."""
        return {
            "name": self.name,
            "path": str(self.path),
            "split": self.split,
            "frames_on_disk": self.num_frames,
            "seq_length": self.info.seq_length,
            "size": f"{self.info.width}x{self.info.height}",
            "frame_rate": self.info.frame_rate,
            "numbering": self.numbering,
            "pattern": self.pattern,
            "has_gt": self.has_gt,
            "rows_total": self.rows_total,
            "rows_kept": self.rows_kept,
            "dropped": dict(self.drops.counts),
            "classes_seen": {MOT_CLASSES.get(c, str(c)) + f" ({c})": n for c, n in sorted(self.classes_seen.items())},
            "classes_kept": {MOT_CLASSES.get(c, str(c)) + f" ({c})": n for c, n in sorted(self.classes_kept.items())},
            "frames_with_boxes": len(self._boxes),
            "problems": [str(p) for p in self.problems],
            "notes": list(self.notes),
        }


def _gt_file(path: Path) -> Path | None:
    """``gt/gt.txt`` of the sequence folder ``path``, or None when there is none (a test split); one
    that exists but is not a readable file is a DataError, not "no gt"."""
    gt = path / "gt" / "gt.txt"
    if gt.is_file():
        return gt
    if gt.is_symlink() and not gt.exists():
        raise DataError("gt file is a broken symbolic link", gt)
    if gt.exists():
        raise DataError("gt file is not a file (a folder?): labels need a gt.txt with one box per line", gt)
    return None
