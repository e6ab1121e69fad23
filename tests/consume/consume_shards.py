"""Small schema-valid shards with features, written straight through ShardWriter, and the
sequence folders (tiny JPEGs) they point at. Shared by the tests in tests/consume."""

from __future__ import annotations

from pathlib import Path

import cv2
import h5py
import numpy as np

from labelgen.labels import FLAG_EMPTY_MASK, QUANTILES, InstanceLabels
from labelgen.mot.boxes import Boxes
from labelgen.shard.writer import ShardWriter
from teachers.base import DepthKind

FEATURES = {"layer_2": ((6, 5, 7), 7.0), "layer_3": ((4, 3, 4), 14.0)}  # name -> ((C, h, w), stride)


def image_name(frame: int) -> str:
    return f"img1/{frame:06d}.jpg"


def write_shard(
    path: Path,
    sequence: str,
    num_frames: int,
    *,
    size: tuple[int, int] = (64, 48),
    features: dict[str, tuple[tuple[int, int, int], float]] = FEATURES,
    depth: bool = True,
    kind: DepthKind = DepthKind.METRIC,
    source: Path | None = None,
    seed: int = 0,
) -> Path:
    """A shard of ``num_frames`` frames with 0..5 random instances each (classes 1, 2, 7; some
    NaN depths, flags and clipped boxes), ``features`` maps and (h, w) = (12, 16) depth maps.
    ``source`` defaults to a folder that does not exist (a sequence moved since labelling)."""
    rng = np.random.default_rng(seed)
    width, height = size
    with ShardWriter(path, num_frames) as writer:
        for frame in range(1, num_frames + 1):
            n = int(rng.integers(0, 6))
            xy = rng.uniform(0, [width * 0.8, height * 0.8], (n, 2))
            wh = rng.uniform(2, [width * 0.2, height * 0.2], (n, 2))
            boxes = Boxes(
                track_id=np.sort(rng.choice(100, n, replace=False)).astype(np.int32),
                xywh=np.concatenate([xy, wh], axis=1).astype(np.float32),
                cls=rng.choice([1, 2, 7], n).astype(np.int32),
                visibility=rng.uniform(0, 1, n).astype(np.float32),
                clipped=rng.uniform(size=n) < 0.2,
            )
            values = rng.uniform(2, 40, n).astype(np.float32)
            values[rng.uniform(size=n) < 0.15] = np.nan
            quantiles = np.sort(values[:, None] + rng.normal(0, 1, (n, QUANTILES)), axis=1).astype(np.float32)
            flags = (rng.integers(0, 8, n) * (rng.uniform(size=n) < 0.4)).astype(np.uint8)
            mask_pixels = np.where(flags & FLAG_EMPTY_MASK, 0, rng.integers(1, 500, n)).astype(np.int32)
            labels = InstanceLabels(
                depth=values,
                depth_median=(values + 0.5).astype(np.float32),
                mask_pixels=mask_pixels,
                quantiles=quantiles,
                flags=flags,
            )
            maps = {
                name: (rng.normal(0, 1, shape).astype(np.float32), stride) for name, (shape, stride) in features.items()
            }
            writer.add_frame(
                frame, image_name(frame), boxes, labels,
                depth=rng.uniform(2, 40, (12, 16)).astype(np.float32) if depth else None,
                features=maps,
            )
        attrs = {
            "sequence": sequence,
            "dataset": "TEST/train",
            "window": 2,
            "stride": 1,
            "window_scale": np.ones(num_frames, np.float64),
            "window_shift": np.zeros(num_frames, np.float64),
            "image_size": np.asarray([width, height], np.int64),
            "teachers": {"depth": {"name": "test", "stand_in": True, "options": {}}},
            "labelgen_version": "0.1.0",
            "config_hash": "test",
            "input_fingerprint": "{\"version\": 1}",
            "source": str(source if source is not None else path.parent / "moved" / sequence),
        }
        return writer.finish(attrs, kind, (5.0, 35.0))


def write_images(seq_dir: Path, num_frames: int, size: tuple[int, int] = (64, 48)) -> Path:
    """JPEGs ``img1/000001.jpg`` ... whose pixel (0, 0) encodes the frame (red = 10 * frame)."""
    width, height = size
    for frame in range(1, num_frames + 1):
        image = np.zeros((height, width, 3), np.uint8)
        image[..., 2] = 10 * frame  # BGR: red channel
        out = seq_dir / image_name(frame)
        out.parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(out), image)
    return seq_dir


def read_all(path: Path) -> dict:
    """Everything a dataset sample should hold, read plainly with h5py (file closed after)."""
    with h5py.File(path, "r") as f:
        out = {key: f[f"instances/{key}"][()] for key in f["instances"]}
        out["frames"] = {key: f[f"frames/{key}"][()] for key in f["frames"]}
        out["frames"]["image"] = f["frames/image"].asstr()[()]
        out["features"] = {name: f[f"features/{name}"][()] for name in f.get("features", {})}
        out["depth_maps"] = f["depth"][()] if "depth" in f else None
        out["attrs"] = dict(f.attrs)
    return out
