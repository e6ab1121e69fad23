"""Image decoding that fails loudly: a truncated or corrupt file is an error naming it."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from labelgen.errors import DataError

JPEG_SOI = b"\xff\xd8"
JPEG_EOI = b"\xff\xd9"


def load_rgb(path: Path, expected_size: tuple[int, int] | None = None) -> np.ndarray:
    """Decode ``path`` to (H, W, 3) uint8 RGB.

    ``expected_size`` is (width, height) from ``seqinfo.ini``; a different size is an error,
    since every box and label would be on the wrong grid.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise DataError(f"cannot read image: {exc.strerror or exc}", path) from None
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
    if not data:  # OpenCV asserts on an empty buffer
        raise DataError("empty image file (0 bytes)", path)
    try:
        image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    except cv2.error as exc:  # OpenCV asserts on some malformed inputs instead of returning None
        raise DataError(f"cannot decode image: {str(exc).strip().splitlines()[-1]}", path) from None
    if image is None:
        raise DataError("cannot decode image (corrupt or unsupported format)", path)
    if expected_size is not None:
        width, height = expected_size
        if image.shape[1] != width or image.shape[0] != height:
            raise DataError(
                f"image is {image.shape[1]}x{image.shape[0]} but seqinfo.ini says {width}x{height}", path
            )
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def image_size(path: Path) -> tuple[int, int]:
    """(width, height) of an image, decoding it."""
    image = load_rgb(path)
    return image.shape[1], image.shape[0]
