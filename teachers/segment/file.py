"""Stand-in segmenter ``file``: masks read from disk (mask annotations, or masks computed elsewhere).

Three formats, chosen with ``format=auto|png|npz|mots`` (default ``auto``). In every format a
mask belongs to the gt box whose **track id** it names; a box whose track id has no mask gets an
**empty mask** (all False) over its region, which the label engine flags as ``empty_mask``.

``png`` -- one instance map per frame at ``<sequence>/<dir>/<image stem>.png`` (``dir`` defaults
    to ``masks``): single-channel 8- or 16-bit, pixel value = track id, 0 = no object. One id per
    pixel, so it cannot express overlapping masks. (MOTSChallenge / KITTI MOTS instance PNGs,
    value = class_id * 1000 + instance, work as they are when the gt track ids are those values.)

``npz`` -- per-box masks per frame at ``<sequence>/<dir>/<image stem>.npz`` (``np.savez``), with
    two arrays: ``masks`` (K, H, W) bool, or uint8 holding only 0 and 1, and ``track_ids`` (K,)
    of an integer dtype; mask k belongs to the box whose track id is ``track_ids[k]``. Masks may
    overlap (each box keeps its full mask). Track ids must be distinct; K may be 0.

``mots`` -- MOTS text annotations, one file per sequence at ``<sequence>/<file>`` (default
    ``gt/mots.txt``; an absolute path is used as is). One object per line, six fields separated
    by white space::

        frame object_id class_id img_height img_width rle

    ``rle`` is the COCO compressed RLE counts string of the object's (img_height, img_width) mask
    (see :mod:`teachers.segment.rle`). ``object_id`` is ``class_id * 1000 + instance``; ``mots_ids`` says
    which gt track id an object matches: ``full`` (default) the whole ``object_id``, ``instance``
    ``object_id % 1000``. The frame of an image is the number in its name (``000001.jpg`` is frame
    1, KITTI MOTS ``000000.png`` frame 0), which is how MOTS files number frames. The file is
    parsed once per sequence (cached by path and modification time) and indexed by frame; the
    masks of a frame are decoded only when it is segmented. Blank lines are skipped. Masks may
    overlap.

``auto`` -- per frame: ``<stem>.png`` if it exists, else ``<stem>.npz``, else a DataError saying
    what was looked for.

Size: when ``request.source_size`` is None the masks on disk must have the image's size exactly.
When it is set (``request.image`` is the frame resized, e.g. to a trainer's input size), the
masks on disk must have ``source_size`` and are resized to the image's size with nearest
neighbour (``cv2.INTER_NEAREST``) before cropping. Every mask is then cropped to its box's region
(``request.region_of(i)``); full-frame regions give full-frame masks.

Every problem with a file (missing, unreadable, wrong shape, dtype, values or size, duplicate
ids, a MOTS line that does not parse) is a DataError naming the file, and for MOTS the 1-based
line.
"""

from __future__ import annotations

import zipfile
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from teachers.errors import DataError
from teachers.base import MaskSet, Option, SegmentRequest, Segmenter
from teachers.segment.rle import RleError, decode_rle, encode_rle

FORMATS = ("auto", "png", "npz", "mots")
_MOTS_CACHE_SIZE = 4  # parsed MOTS files kept (one per sequence; a run goes sequence by sequence)


@dataclass(frozen=True)
class MotsObject:
    """One line of a MOTS file (its mask still encoded)."""

    object_id: int
    class_id: int
    height: int
    width: int
    rle: str
    line: int  # 1-based


@dataclass
class MotsIndex:
    """A parsed MOTS file: its objects by frame."""

    path: Path
    stamp: tuple[int, int]  # (mtime_ns, size) when parsed
    frames: dict[int, list[MotsObject]]


def parse_mots(path: Path) -> MotsIndex:
    """Parse a MOTS text file into its objects by frame (masks are not decoded)."""
    path = Path(path)
    try:
        stat = path.stat()
        text = path.read_text(encoding="ascii")
    except FileNotFoundError:
        raise DataError("missing MOTS annotation file", path) from None
    except UnicodeDecodeError as exc:
        raise DataError(f"MOTS file is not ASCII text ({exc.reason} at byte {exc.start})", path) from None
    except OSError as exc:
        raise DataError(f"cannot read MOTS file: {exc.strerror or exc}", path) from None
    frames: dict[int, list[MotsObject]] = {}
    first_line: dict[tuple[int, int], int] = {}
    names = ("frame", "object_id", "class_id", "img_height", "img_width")
    for number, raw in enumerate(text.splitlines(), start=1):
        fields = raw.split()
        if not fields:
            continue
        if len(fields) != 6:
            raise DataError(
                f"expected 6 fields 'frame object_id class_id img_height img_width rle', got {len(fields)}", path, number
            )
        values = []
        for name, field in zip(names, fields[:5]):
            try:
                values.append(int(field))
            except ValueError:
                raise DataError(f"{name} must be an integer, got {field!r}", path, number) from None
        frame, object_id, class_id, height, width = values
        if frame < 0 or object_id < 0:
            raise DataError(f"frame and object_id must not be negative, got {frame} and {object_id}", path, number)
        if height < 1 or width < 1:
            raise DataError(f"img_height and img_width must be at least 1, got {height} and {width}", path, number)
        key = (frame, object_id)
        if key in first_line:
            raise DataError(
                f"duplicate object {object_id} in frame {frame} (first on line {first_line[key]})", path, number
            )
        first_line[key] = number
        frames.setdefault(frame, []).append(MotsObject(object_id, class_id, height, width, fields[5], number))
    return MotsIndex(path, (stat.st_mtime_ns, stat.st_size), frames)


class FileSegmenter(Segmenter):
    """Masks from disk: instance-map PNG, per-box NPZ or MOTS RLE text (see the module docstring)."""

    name = "file"
    description = "STAND-IN: masks from disk (instance-map PNG, per-box NPZ, MOTS RLE)"
    stand_in = True
    options = {
        "dir": Option(
            str, "masks", "folder inside each sequence holding <image stem>.png / .npz",
            check=bool, check_text="a non-empty folder name",
        ),
        "format": Option(
            str, "auto", "png (instance map), npz (per-box masks), mots (RLE text), auto (png, else npz)", choices=FORMATS
        ),
        "file": Option(
            str, "gt/mots.txt", "format=mots: the MOTS file, relative to the sequence folder",
            check=bool, check_text="a non-empty file name",
        ),
        "mots_ids": Option(
            str, "full", "format=mots: a track id matches object_id (full) or object_id % 1000 (instance)",
            choices=("full", "instance"),
        ),
    }

    def __init__(self, device: str = "cpu", **options) -> None:
        merged = {key: opt.default for key, opt in self.options.items()}
        merged.update(options)
        super().__init__(device, **merged)
        self.format = merged["format"]
        self.dir = merged["dir"]
        self.file = merged["file"]
        self.mots_ids = merged["mots_ids"]
        self._mots: OrderedDict[Path, MotsIndex] = OrderedDict()

    # ----------------------------------------------------------------------------------------
    def _segment(self, request: SegmentRequest) -> MaskSet:
        if self.format == "mots":
            return self._segment_mots(request)
        folder = Path(request.sequence_dir) / self.dir
        stem = Path(request.image_path).stem
        png, npz = folder / f"{stem}.png", folder / f"{stem}.npz"
        if self.format == "png" or (self.format == "auto" and png.is_file()):
            if not png.is_file():
                raise DataError(f"missing instance map for {Path(request.image_path).name}", png)
            return self._segment_png(request, png)
        if self.format == "npz" or npz.is_file():
            if not npz.is_file():
                raise DataError(f"missing per-box masks for {Path(request.image_path).name}", npz)
            return self._segment_npz(request, npz)
        raise DataError(
            f"missing instance map for {Path(request.image_path).name} "
            f"(format=auto looked for {self.dir}/{stem}.png, then {self.dir}/{stem}.npz)",
            png,
        )

    # ----------------------------------------------------------------------------------------
    @staticmethod
    def _check_size(request: SegmentRequest, got: tuple[int, int], what: str, path: Path, line: int | None = None):
        """``got`` (width, height) of masks on disk must be the image's size, or source_size if set."""
        h, w = request.image.shape[:2]
        if request.source_size is None:
            expected, meaning = (w, h), "the image size"
        else:
            expected, meaning = tuple(int(v) for v in request.source_size), f"request.source_size (the image is {w}x{h})"
        if tuple(got) != expected:
            raise DataError(
                f"{what} is {got[0]}x{got[1]} (width x height), expected {expected[0]}x{expected[1]}, {meaning}",
                path,
                line,
            )

    @staticmethod
    def _to_image(request: SegmentRequest, plane: np.ndarray) -> np.ndarray:
        """A 2-D plane at source size resized (nearest) to the image size; unchanged when equal."""
        h, w = request.image.shape[:2]
        if plane.shape == (h, w):
            return plane
        plane = np.ascontiguousarray(plane)
        if plane.dtype == np.bool_:
            return cv2.resize(plane.view(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST).view(np.bool_)
        return cv2.resize(plane, (w, h), interpolation=cv2.INTER_NEAREST)

    @staticmethod
    def _crop(request: SegmentRequest, i: int, full: np.ndarray | None) -> np.ndarray:
        x0, y0, x1, y1 = request.region_of(i)
        if full is None:
            return np.zeros((y1 - y0, x1 - x0), dtype=bool)
        return np.ascontiguousarray(full[y0:y1, x0:x1], dtype=bool)

    # ----------------------------------------------------------------------------------------
    def _segment_png(self, request: SegmentRequest, path: Path) -> MaskSet:
        ids = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if ids is None:
            raise DataError("cannot decode instance map PNG", path)
        if ids.ndim != 2 or ids.dtype not in (np.uint16, np.uint8):
            raise DataError(f"instance map must be single-channel 8/16-bit, got {ids.dtype} {ids.shape}", path)
        self._check_size(request, (ids.shape[1], ids.shape[0]), "instance map", path)
        ids = self._to_image(request, ids)
        masks = []
        for i in range(len(request)):
            x0, y0, x1, y1 = request.region_of(i)
            masks.append(ids[y0:y1, x0:x1] == int(request.track_ids[i]))
        return MaskSet.empty_flags(masks)

    # ----------------------------------------------------------------------------------------
    @staticmethod
    def read_npz(path: Path) -> tuple[np.ndarray, np.ndarray]:
        """``masks`` (K, H, W) bool and ``track_ids`` (K,) int64 of a per-box npz file, checked."""
        try:
            archive = np.load(path, allow_pickle=False)
        except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
            raise DataError(f"cannot read per-box masks npz: {exc}", path) from None
        if not isinstance(archive, np.lib.npyio.NpzFile):
            raise DataError(
                f"expected an npz archive (np.savez) with arrays 'masks' and 'track_ids', got a single {type(archive).__name__}",
                path,
            )
        with archive:
            keys = sorted(archive.files)
            if "masks" not in keys or "track_ids" not in keys:
                raise DataError(f"expected arrays 'masks' and 'track_ids', got {keys}", path)
            try:
                masks, track_ids = archive["masks"], archive["track_ids"]
            except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
                raise DataError(f"cannot read per-box masks npz: {exc}", path) from None
        if masks.ndim != 3 or masks.dtype not in (np.bool_, np.uint8):
            raise DataError(f"'masks': expected (K, H, W) bool or uint8, got {masks.dtype} {masks.shape}", path)
        if masks.dtype == np.uint8:
            if masks.size and masks.max() > 1:
                bad = np.unique(masks[masks > 1])[:5].tolist()
                raise DataError(f"'masks': expected only values 0 and 1, got also {bad}", path)
            masks = masks.view(np.bool_)
        if track_ids.ndim != 1 or not np.issubdtype(track_ids.dtype, np.integer):
            raise DataError(f"'track_ids': expected (K,) integers, got {track_ids.dtype} {track_ids.shape}", path)
        if track_ids.shape[0] != masks.shape[0]:
            raise DataError(
                f"expected as many track_ids as masks, got {track_ids.shape[0]} track_ids and {masks.shape[0]} masks", path
            )
        unique, counts = np.unique(track_ids, return_counts=True)
        if np.any(counts > 1):
            raise DataError(
                f"'track_ids': expected distinct ids (one mask per box), got duplicates {unique[counts > 1][:5].tolist()}",
                path,
            )
        return masks, track_ids.astype(np.int64)

    def _segment_npz(self, request: SegmentRequest, path: Path) -> MaskSet:
        masks, track_ids = self.read_npz(path)
        self._check_size(request, (masks.shape[2], masks.shape[1]), "masks", path)
        row = {int(t): k for k, t in enumerate(track_ids.tolist())}
        out = []
        for i in range(len(request)):
            k = row.get(int(request.track_ids[i]))
            out.append(self._crop(request, i, None if k is None else self._to_image(request, masks[k])))
        return MaskSet.empty_flags(out)

    # ----------------------------------------------------------------------------------------
    def mots_index(self, path: Path) -> MotsIndex:
        """The parsed MOTS file at ``path``, from the cache unless the file changed since."""
        path = Path(path)
        key = path.resolve()
        try:
            stat = path.stat()
            stamp = (stat.st_mtime_ns, stat.st_size)
        except FileNotFoundError:
            raise DataError("missing MOTS annotation file", path) from None
        cached = self._mots.get(key)
        if cached is not None and cached.stamp == stamp:
            self._mots.move_to_end(key)
            return cached
        index = parse_mots(path)
        self._mots[key] = index
        self._mots.move_to_end(key)
        while len(self._mots) > _MOTS_CACHE_SIZE:
            self._mots.popitem(last=False)
        return index

    def _segment_mots(self, request: SegmentRequest) -> MaskSet:
        path = Path(request.sequence_dir) / self.file
        index = self.mots_index(path)
        stem = Path(request.image_path).stem
        if not stem.isdigit():
            raise DataError(
                f"format=mots needs numbered image names (the MOTS frame is the image's number), got {Path(request.image_path).name}",
                path,
            )
        objects = index.frames.get(int(stem), [])
        by_track: dict[int, MotsObject] = {}
        for obj in objects:
            self._check_size(request, (obj.width, obj.height), "mask", path, obj.line)
            track = obj.object_id if self.mots_ids == "full" else obj.object_id % 1000
            if track in by_track:
                raise DataError(
                    f"mots_ids=instance: objects {by_track[track].object_id} (line {by_track[track].line}) and "
                    f"{obj.object_id} of frame {int(stem)} both match track id {track}",
                    path,
                    obj.line,
                )
            by_track[track] = obj
        out = []
        for i in range(len(request)):
            obj = by_track.get(int(request.track_ids[i]))
            full = None
            if obj is not None:
                try:
                    full = decode_rle(obj.rle, obj.height, obj.width)
                except RleError as exc:
                    raise DataError(f"bad rle for object {obj.object_id}: {exc}", path, obj.line) from None
                full = self._to_image(request, full)
            out.append(self._crop(request, i, full))
        return MaskSet.empty_flags(out)


def mots_line(frame: int, object_id: int, mask: np.ndarray) -> str:
    """One MOTS text line (without newline) for a 2-D mask: class_id is ``object_id // 1000``."""
    h, w = np.asarray(mask).shape
    return f"{int(frame)} {int(object_id)} {int(object_id) // 1000} {h} {w} {encode_rle(mask)}"


__all__ = ["FileSegmenter", "MotsIndex", "MotsObject", "mots_line", "parse_mots"]
