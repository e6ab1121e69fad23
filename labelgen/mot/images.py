"""Image decoding that fails loudly (a truncated or corrupt file is an error naming it), and a
bounded cache of decoded frames."""

from __future__ import annotations

from collections import OrderedDict
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Callable, Hashable, Iterable

import cv2
import numpy as np

from labelgen.errors import DataError

JPEG_SOI = b"\xff\xd8"
JPEG_EOI = b"\xff\xd9"


try:  # libjpeg-turbo through a small wheel: the same pixels as OpenCV's decoder, about 2x faster
    import simplejpeg
except ImportError:  # pragma: no cover - a dependency; OpenCV decodes JPEGs without it
    simplejpeg = None

#: JPEG colour spaces simplejpeg converts to RGB exactly as OpenCV does (CMYK/YCCK go to OpenCV).
_SIMPLEJPEG_SPACES = ("YCbCr", "Gray", "RGB")


def load_rgb(path: Path, expected_size: tuple[int, int] | None = None, out: np.ndarray | None = None) -> np.ndarray:
    """Decode ``path`` to (H, W, 3) uint8 RGB.

    ``expected_size`` is (width, height) from ``seqinfo.ini``; a different size is an error,
    since every box and label would be on the wrong grid. ``out``, an (H, W, 3) uint8 C-contiguous
    array of the image's size, receives the pixels (saves a copy; the result is then ``out``).
    JPEGs are decoded by simplejpeg (libjpeg-turbo, pixels identical to OpenCV's, a corrupt
    entropy stream is an error rather than grey), other formats by OpenCV.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise DataError(f"cannot read image: {exc.strerror or exc}", path) from None
    image = None
    if path.suffix.lower() in (".jpg", ".jpeg"):
        if not data:
            raise DataError("corrupt JPEG: empty file (0 bytes)", path)
        if not data.startswith(JPEG_SOI):
            raise DataError("corrupt JPEG: no start-of-image marker", path)
        # OpenCV decodes a truncated JPEG into a grey-filled image with only a warning on stderr.
        # Entropy-coded data byte-stuffs 0xFF, so FFD9 near the end is the real end marker;
        # some writers pad after it, hence the 4 KiB look-back.
        if JPEG_EOI not in data[-4096:]:
            raise DataError("truncated JPEG: no end-of-image marker", path)
        if simplejpeg is not None:
            image = _decode_jpeg(data, path, expected_size, out)
    if image is None:
        image = _decode_cv2(data, path, expected_size, out)
    return image


def _check_size(width: int, height: int, path: Path, expected_size: tuple[int, int] | None) -> None:
    if expected_size is not None and (width, height) != tuple(expected_size):
        raise DataError(
            f"image is {width}x{height} but seqinfo.ini says {expected_size[0]}x{expected_size[1]}", path
        )


def _fits(out: np.ndarray | None, height: int, width: int) -> bool:
    return (
        out is not None and out.shape == (height, width, 3) and out.dtype == np.uint8 and out.flags.c_contiguous
    )


def _decode_jpeg(
    data: bytes, path: Path, expected_size: tuple[int, int] | None, out: np.ndarray | None
) -> np.ndarray | None:
    """simplejpeg's decode, or None for a colour space it does not convert as OpenCV does."""
    try:
        height, width, space, _ = simplejpeg.decode_jpeg_header(data)
    except ValueError as exc:
        raise DataError(f"corrupt JPEG: cannot read its header ({exc})", path) from None
    if space not in _SIMPLEJPEG_SPACES:
        return None
    _check_size(width, height, path, expected_size)
    try:
        return simplejpeg.decode_jpeg(data, colorspace="RGB", buffer=out if _fits(out, height, width) else None)
    except ValueError as exc:  # e.g. "Corrupt JPEG data: premature end of data segment"
        raise DataError(f"corrupt JPEG: {exc}", path) from None


def _decode_cv2(
    data: bytes, path: Path, expected_size: tuple[int, int] | None, out: np.ndarray | None
) -> np.ndarray:
    if not data:  # OpenCV asserts on an empty buffer
        raise DataError("empty image file (0 bytes)", path)
    try:
        image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    except cv2.error as exc:  # OpenCV asserts on some malformed inputs instead of returning None
        raise DataError(f"cannot decode image: {str(exc).strip().splitlines()[-1]}", path) from None
    if image is None:
        raise DataError("cannot decode image (corrupt or unsupported format)", path)
    _check_size(image.shape[1], image.shape[0], path, expected_size)
    if _fits(out, image.shape[0], image.shape[1]):
        return cv2.cvtColor(image, cv2.COLOR_BGR2RGB, dst=out)
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def image_file_size(path: Path) -> tuple[int, int]:
    """(width, height) of an image, decoding it."""
    image = load_rgb(path)
    return image.shape[1], image.shape[0]


class FrameCache:
    """Decoded frames by key (a frame's index, an image's path), least recently used dropped first;
    ``capacity`` bounds memory. ``load(key)`` decodes one (it may return None: an image that
    cannot be read, remembered as such).

    With ``workers`` > 0, :meth:`prefetch` decodes frames in background threads (OpenCV releases
    the GIL while decoding), so the next window's images are ready when the teacher is done
    with the current one.
    """

    def __init__(self, load: Callable[[Hashable], np.ndarray | None], capacity: int, workers: int = 0) -> None:
        self._load = load
        self.capacity = max(1, capacity)
        self._items: OrderedDict[Hashable, np.ndarray | Future | None] = OrderedDict()
        self._pool = ThreadPoolExecutor(workers, thread_name_prefix="decode") if workers > 0 else None
        self.decoded = 0  # how many times an image was actually decoded

    def _insert(self, index: Hashable, item: np.ndarray | Future | None) -> None:
        self._items[index] = item
        while len(self._items) > self.capacity:
            self._items.popitem(last=False)

    def prefetch(self, indices: Iterable[Hashable]) -> None:
        """Start decoding the frames among ``indices`` that are not cached (no-op without workers)."""
        if self._pool is None:
            return
        for index in indices:
            if index not in self._items:
                self.decoded += 1
                self._insert(index, self._pool.submit(self._load, index))

    def get(self, index: Hashable) -> np.ndarray | None:
        if index not in self._items:
            self.decoded += 1
            image = self._load(index)
            self._insert(index, image)
            return image
        self._items.move_to_end(index)
        item = self._items[index]
        if isinstance(item, Future):
            item = item.result()  # re-raises a decoding error here, in the caller
            self._items[index] = item
        return item

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
