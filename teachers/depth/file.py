"""Stand-in depth teacher ``file``: precomputed per-frame depth maps read from disk."""

from __future__ import annotations

import dataclasses
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any, Mapping

import cv2
import numpy as np

from teachers.errors import DataError
from teachers.base import DepthContract, DepthKind, DepthPrediction, DepthTeacher, Option, TrainerClip, WindowInput

# The multiplier a map's data type implies when ``scale`` is not given: 16-bit integer maps
# (the PNG convention, e.g. Kinect/RealSense, KITTI-style exports) hold millimetres, float maps
# (``.npy``) hold the unit of ``kind`` already (metres for metric depth).
SCALE_BY_TYPE = {"uint16": 0.001, "float": 1.0}
# How far (relative) a map's aspect ratio may differ from the image's: a map at another
# resolution is resized to the image, but one of another shape cannot belong to it. 2% covers
# sides rounded to a network's patch multiple (e.g. 924x518 for 1920x1080).
ASPECT_TOLERANCE = 0.02


def _seqinfo_size(sequence_dir: Path) -> tuple[int, int] | None:
    """(height, width) of a sequence's frames from its seqinfo.ini, or None if it does not say."""
    import configparser

    parser = configparser.ConfigParser(interpolation=None)
    parser.optionxform = str
    try:
        parser.read_string((sequence_dir / "seqinfo.ini").read_text(encoding="utf-8-sig"))
        height, width = int(parser["Sequence"]["imHeight"]), int(parser["Sequence"]["imWidth"])
    except (OSError, UnicodeDecodeError, KeyError, ValueError, configparser.Error):
        return None
    return (height, width) if height > 0 and width > 0 else None


def _data_type(depth: np.ndarray) -> str | None:
    if depth.dtype == np.uint16:
        return "uint16"
    if np.issubdtype(depth.dtype, np.floating):
        return "float"
    return None


class FileDepth(DepthTeacher):
    """Depth maps at ``<sequence>/<dir>/<image stem>.npy`` (float, or uint16) or ``.png`` (16-bit).

    Stored values are multiplied by ``scale``. Not given (the default), it follows the data type:
    16-bit maps (PNG, or a uint16 ``.npy``) are millimetres (x 0.001), float ``.npy`` maps are
    used as they are (x 1); an ``.npy`` of any other dtype needs an explicit ``scale``. The
    provenance records the multiplier applied to each data type read (``scale_applied``).

    A map may have another resolution than the image (it is resized to the image), but not
    another aspect ratio (beyond :data:`ASPECT_TOLERANCE`): that is a DataError naming the file.
    """

    name = "file"
    description = "STAND-IN: precomputed depth maps (sensor depth or cached teacher output) from <sequence>/<dir>/"
    stand_in = True
    frames_are_independent = True
    options = {
        "dir": Option(
            str, "depth", "folder inside each sequence holding <image stem>.npy or .png",
            check=bool, check_text="a non-empty folder name",
        ),
        "scale": Option(
            float, None, "multiplier applied to stored values (default by data type: 16-bit mm -> 0.001, float -> 1)",
            min=0.0, min_exclusive=True,
        ),
        "kind": Option(str, "metric", "what the values mean", choices=tuple(k.value for k in DepthKind)),
        "threads": Option(int, 2, "maps read side by side", min=1, affects_labels=False),
    }

    @classmethod
    def resolve(cls, options: Mapping[str, Any]) -> DepthContract:
        """The declarations, with the kind the ``kind`` option names."""
        kind = options.get("kind") or cls.options["kind"].default
        return dataclasses.replace(super().resolve(options), kind=DepthKind(kind))

    def __init__(self, device: str = "cpu", **options) -> None:
        super().__init__(device, **options)
        self.dir = self.config["dir"]
        self.scale: float | None = self.config["scale"]
        self._applied: dict[str, float] = {}  # data type -> multiplier, for the current sequence
        # (h, w) the maps' aspect is checked against: None = the window's frames; () = no check
        self._frame_size: tuple[int, ...] | None = None

    def start_sequence(self) -> None:
        self._applied = {}

    def scale_for(self, depth: np.ndarray, path: Path) -> float:
        """The multiplier for a map read from ``path``: ``scale`` if given, else by data type."""
        data_type = _data_type(depth)
        if self.scale is not None:
            self._applied[data_type or str(depth.dtype)] = self.scale
            return self.scale
        if data_type is None:
            raise DataError(
                f"depth map has dtype {depth.dtype}, whose unit labelgen cannot guess (16-bit maps are read as "
                "millimetres, float maps as they are); give the multiplier, e.g. --depth file:scale=0.001",
                path,
            )
        self._applied[data_type] = SCALE_BY_TYPE[data_type]
        return SCALE_BY_TYPE[data_type]

    def provenance(self) -> dict[str, Any]:
        record = super().provenance()
        # What was applied to the maps read since the sequence started; before any is read (the
        # deptr-mot profile records provenance first), what would be applied to each data type.
        applied = dict(self._applied) or (
            {"uint16": self.scale, "float": self.scale} if self.scale is not None else dict(SCALE_BY_TYPE)
        )
        record["scale_applied"] = applied
        return record

    def _read(
        self, sequence_dir: Path, image_path: Path, image_size: tuple[int, ...], out: np.ndarray | None = None
    ) -> np.ndarray:
        """The map for ``image_path`` as float32 in the unit of ``kind``, written into ``out``
        when it is given and of the map's shape (saves a copy)."""
        folder = Path(sequence_dir) / self.dir
        npy, png = folder / f"{image_path.stem}.npy", folder / f"{image_path.stem}.png"
        if npy.is_file():
            path = npy
            try:
                depth = np.load(npy, allow_pickle=False)
            except (OSError, ValueError) as exc:
                raise DataError(f"cannot read depth map: {exc}", npy) from None
        elif png.is_file():
            path = png
            depth = cv2.imread(str(png), cv2.IMREAD_UNCHANGED)
            if depth is None:
                raise DataError("cannot decode depth PNG", png)
            if depth.dtype != np.uint16 or depth.ndim != 2:
                raise DataError(f"depth PNG must be single-channel 16-bit, got {depth.dtype} {depth.shape}", png)
        else:
            raise DataError(f"missing depth map for {image_path.name} (looked for .npy and .png)", npy.with_suffix(""))
        if not isinstance(depth, np.ndarray) or depth.ndim != 2:
            raise DataError(f"depth map must be 2-D (h, w), got shape {getattr(depth, 'shape', None)}", path)
        if image_size:
            self._check_aspect(depth.shape, image_size, path)
        scale = np.float32(self.scale_for(depth, path))
        if out is None or out.shape != depth.shape:
            return depth.astype(np.float32) * scale
        return np.multiply(depth, scale, out=out, dtype=np.float32, casting="unsafe")

    @staticmethod
    def _check_aspect(shape: tuple[int, ...], image_size: tuple[int, ...], path: Path) -> None:
        height, width = shape
        image_h, image_w = image_size
        if min(height, width) < 1:
            raise DataError(f"depth map is empty ({width}x{height})", path)
        if (height, width) == (image_h, image_w):
            return
        ratio, image_ratio = width / height, image_w / image_h
        # one pixel of rounding on the map's shorter side, on top of the tolerance
        slack = ASPECT_TOLERANCE + 1.0 / min(height, width)
        if abs(ratio - image_ratio) > slack * image_ratio:
            raise DataError(
                f"depth map is {width}x{height} (aspect {ratio:.3f}) but its image is {image_w}x{image_h} "
                f"(aspect {image_ratio:.3f}): a map of another resolution is resized to the image, "
                "but it must have the image's aspect ratio",
                path,
            )

    def _predict_trainer_clip(self, clip: TrainerClip, features: tuple[str, ...]) -> DepthPrediction:
        # The clip's frames are resized to the trainer's input (possibly stretched, e.g. to
        # 480x2048): the maps' aspect is checked against the frames on disk (seqinfo.ini's size).
        self._frame_size = _seqinfo_size(Path(clip.sequence_dir)) or ()  # unknown: not checked
        try:
            return super()._predict_trainer_clip(clip, features)
        finally:
            self._frame_size = None

    def _predict(self, window: WindowInput, features: tuple[str, ...]) -> DepthPrediction:
        size = tuple(window.images.shape[1:3]) if self._frame_size is None else self._frame_size
        paths = [Path(p) for p in window.image_paths]
        # Maps are written in place into one array of the frames' size (no stack); a map of
        # another size (resized later, with the others) comes back as its own array.
        out = np.empty((len(paths), *window.images.shape[1:3]), np.float32)
        # PNG decoding releases the GIL: the maps of a window are read side by side.
        # (a pool per window: starting threads costs microseconds, and none outlives the call)
        with ThreadPoolExecutor(min(self.config["threads"], len(paths)), thread_name_prefix="depth-file") as pool:
            futures = [pool.submit(self._read, window.sequence_dir, p, size, out[i]) for i, p in enumerate(paths)]
            maps = [future.result() for future in futures]  # the first error is raised here
        shapes = [m.shape for m in maps]
        if any(shape != shapes[0] for shape in shapes):
            odd = next(i for i, shape in enumerate(shapes) if shape != shapes[0])
            raise DataError(
                f"depth maps of one sequence differ in size: {shapes[0]} ({paths[0].stem}) and {shapes[odd]}",
                Path(window.sequence_dir) / self.dir / paths[odd].stem,
            )
        if maps[0].shape != out.shape[1:]:
            out = np.stack(maps)
        return DepthPrediction(out, self.kind)
