"""A synthetic MOT sequence with exact depth and instance masks: the embedded default sample.

People-like shapes (head, torso, legs) walk across a flat ground in front of a far wall, seen
by a level pinhole camera; nearer people occlude farther ones. Each frame writes the RGB image,
the exact metric depth (16-bit PNG, millimetres: the ``file`` depth teacher's default), the
instance map (16-bit PNG, value = track id: the ``file`` segmenter's default) and the MOT gt
row of every person with at least one visible pixel (the box covers the whole body, occluded
parts included, as in MOTChallenge; visibility = visible fraction).

:func:`truth_labels` gives the exact soft label of every instance (mean true depth over its
visible pixels), the reference the demo measures the stand-in segmenters against.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from labelgen.mot.sequence import Sequence

WALL_DEPTH = 30.0  # metres
CAMERA_HEIGHT = 1.6
PERSON_HEIGHT = 1.75
PERSON_WIDTH = 0.55


@dataclass
class _Person:
    track_id: int
    x: float  # lateral position, metres (0 = optical axis)
    z: float  # depth, metres
    vx: float  # metres per frame
    vz: float
    color: np.ndarray  # (3,) uint8 RGB


def _person_mask(
    region: tuple[int, int, int, int], cx: float, top: float, bottom: float, width_px: float
) -> np.ndarray:
    """Boolean silhouette (head disc, torso ellipse, two legs) on the pixels of ``region``
    = (x0, y0, x1, y1), as (y1 - y0, x1 - x0): pixel centres at integer + 0.5 frame coordinates."""
    x0, y0, x1, y1 = region
    height_px = bottom - top
    yy = (np.arange(y0, y1, dtype=np.float32) + 0.5)[:, None]
    xx = (np.arange(x0, x1, dtype=np.float32) + 0.5)[None, :]
    head_r = 0.085 * height_px
    head_cy = top + head_r
    head = (xx - cx) ** 2 + (yy - head_cy) ** 2 <= head_r**2
    torso_top, torso_bottom = top + 2 * head_r, top + 0.58 * height_px
    torso_cy, torso_ry = (torso_top + torso_bottom) / 2, (torso_bottom - torso_top) / 2
    torso = ((xx - cx) / (width_px / 2)) ** 2 + ((yy - torso_cy) / max(torso_ry, 1e-3)) ** 2 <= 1
    leg_w = width_px * 0.2
    legs_y = (yy >= torso_cy) & (yy < bottom)
    left = legs_y & (np.abs(xx - (cx - width_px * 0.17)) <= leg_w / 2)
    right = legs_y & (np.abs(xx - (cx + width_px * 0.17)) <= leg_w / 2)
    return head | torso | left | right


def _person_region(h: int, w: int, cx: float, top: float, bottom: float, width_px: float) -> tuple[int, int, int, int]:
    """(x0, y0, x1, y1) pixel bounds, clipped to the frame, holding every pixel the silhouette can
    cover (one pixel of margin: the shapes are tested at pixel centres)."""
    x0 = int(np.clip(np.floor(cx - width_px / 2) - 1, 0, w))
    x1 = int(np.clip(np.ceil(cx + width_px / 2) + 1, 0, w))
    y0 = int(np.clip(np.floor(top) - 1, 0, h))
    y1 = int(np.clip(np.ceil(bottom) + 1, 0, h))
    return x0, y0, x1, y1


def _background(w: int, h: int, focal: float, horizon: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(image (h, w, 3) uint8, depth (h, w) float32): far wall above, ground plane below."""
    rows = np.arange(h, dtype=np.float64) + 0.5
    below = rows - horizon
    with np.errstate(divide="ignore"):
        ground = np.where(below > 0, focal * CAMERA_HEIGHT / below, np.inf)
    depth_col = np.minimum(ground, WALL_DEPTH).astype(np.float32)
    depth = np.repeat(depth_col[:, None], w, axis=1)
    is_wall = depth >= WALL_DEPTH
    image = np.empty((h, w, 3), np.float32)
    image[is_wall] = (95, 120, 160)
    image[~is_wall] = (120, 105, 85)
    # Ground stripes that shrink with distance, and texture noise, give GrabCut something to see.
    stripes = (np.floor(depth / 1.5) % 2 == 0) & ~is_wall
    image[stripes] *= 0.85
    image += rng.normal(0, 9, image.shape)
    return np.clip(image, 0, 255).astype(np.uint8), depth


def make_demo_sequence(
    root: Path,
    num_frames: int = 24,
    width: int = 320,
    height: int = 240,
    num_people: int = 9,
    seed: int = 0,
    name: str = "DEMO-01",
    wrap: bool = False,
    distance: tuple[float, float] = (3.0, 10.0),
) -> Path:
    """Write a synthetic sequence to ``root/train/<name>`` and return that folder.

    ``wrap``: a person who walks out of the view comes back in from the other side (long
    sequences keep about ``num_people`` in view); off, they walk away for good (the demo).
    ``distance``: (near, far) metres the people start at (they drift within 2.5 m nearer and
    2 m farther); at 1920x1080, (8, 25) gives MOT17-like boxes of about 120-380 pixels high."""
    near, far = distance
    rng = np.random.default_rng(seed)
    seq_dir = Path(root) / "train" / name
    for sub in ("img1", "depth", "masks", "gt"):
        (seq_dir / sub).mkdir(parents=True, exist_ok=True)
    focal = 0.9 * width
    horizon = 0.38 * height
    background, bg_depth = _background(width, height, focal, horizon, rng)
    people = []
    for k in range(num_people):
        z = float(rng.uniform(near, far))
        half_view = 0.35 * width / focal * z
        people.append(
            _Person(
                track_id=k + 1,
                x=float(rng.uniform(-half_view, half_view)),
                z=z,
                vx=float(rng.choice([-1, 1]) * rng.uniform(0.03, 0.09)),
                vz=float(rng.uniform(-0.04, 0.04)),
                color=rng.integers(40, 255, 3).astype(np.uint8),
            )
        )
    gt_lines = []
    for f in range(1, num_frames + 1):
        image = background.astype(np.float32).copy()
        depth = bg_depth.copy()
        ids = np.zeros((height, width), np.uint16)
        drawn = {}
        boxes = {}
        for person in sorted(people, key=lambda p: -p.z):  # far to near: painter's order
            s = focal / person.z
            cx = width / 2 + person.x * s
            bottom = horizon + CAMERA_HEIGHT * s
            top = bottom - PERSON_HEIGHT * s
            wpx = PERSON_WIDTH * s
            region = _person_region(height, width, cx, top, bottom, wpx)
            x0, y0, x1, y1 = region
            crop = _person_mask(region, cx, top, bottom, wpx)
            if not crop.any():
                continue
            # A rounded body: the centre line is ~0.12 m nearer than the silhouette's edge.
            xx = np.arange(x0, x1, dtype=np.float32) + 0.5
            bulge = 0.12 * np.clip(1 - ((xx - cx) / (wpx / 2)) ** 2, 0, 1)
            body_depth = (person.z - np.broadcast_to(bulge[None, :], crop.shape)).astype(np.float32)
            shade = 0.75 + 0.25 * np.broadcast_to((bulge / 0.12)[None, :], crop.shape)
            image[y0:y1, x0:x1][crop] = (person.color[None, :] * shade[crop][:, None]) + rng.normal(
                0, 6, (int(crop.sum()), 3)
            )
            depth[y0:y1, x0:x1][crop] = body_depth[crop]
            ids[y0:y1, x0:x1][crop] = person.track_id
            drawn[person.track_id] = (region, int(crop.sum()))
            boxes[person.track_id] = (cx - wpx / 2, top, wpx, bottom - top)
        for track_id, ((x0, y0, x1, y1), area) in sorted(drawn.items()):
            visible = int(np.count_nonzero(ids[y0:y1, x0:x1] == track_id))
            if visible == 0:
                continue
            x, y, w, h = boxes[track_id]
            gt_lines.append(f"{f},{track_id},{x:.2f},{y:.2f},{w:.2f},{h:.2f},1,1,{visible / area:.5f}")
        stem = f"{f:06d}"
        rgb = np.clip(image, 0, 255).astype(np.uint8)
        cv2.imwrite(str(seq_dir / "img1" / f"{stem}.jpg"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 95])
        cv2.imwrite(str(seq_dir / "depth" / f"{stem}.png"), np.round(depth * 1000).astype(np.uint16))
        cv2.imwrite(str(seq_dir / "masks" / f"{stem}.png"), ids)
        for person in people:
            person.x += person.vx
            person.z = float(np.clip(person.z + person.vz, near - 0.5, far + 2.0))
            edge = (0.5 * width / focal) * person.z + PERSON_WIDTH  # just out of view, at its depth
            if wrap and abs(person.x) > edge:
                person.x = -np.sign(person.x) * edge
    (seq_dir / "gt" / "gt.txt").write_text("\n".join(gt_lines) + "\n")
    (seq_dir / "seqinfo.ini").write_text(
        "[Sequence]\n"
        f"name={name}\nimDir=img1\nframeRate=10\nseqLength={num_frames}\n"
        f"imWidth={width}\nimHeight={height}\nimExt=.jpg\n"
        # marks labelgen's own synthetic data: stand-in teachers are the point here (no warning)
        "\n[labelgen]\nsynthetic = true\n"
    )
    return seq_dir


def truth_labels(seq_dir: Path) -> dict[tuple[int, int], float]:
    """Exact soft label of every kept gt instance: mean true depth (m) over its visible pixels
    inside its box, keyed by (frame, track id)."""
    seq = Sequence.open(seq_dir)
    out: dict[tuple[int, int], float] = {}
    width, height = seq.size
    for frame in seq.frames():
        stem = frame.image_path.stem
        depth = cv2.imread(str(seq.path / "depth" / f"{stem}.png"), cv2.IMREAD_UNCHANGED).astype(np.float32) / 1000
        ids = cv2.imread(str(seq.path / "masks" / f"{stem}.png"), cv2.IMREAD_UNCHANGED)
        regions = frame.boxes.regions(width, height)
        for track_id, (x0, y0, x1, y1) in zip(frame.boxes.track_id.tolist(), regions.tolist()):
            visible = ids[y0:y1, x0:x1] == track_id
            if visible.any():
                out[(frame.frame, track_id)] = float(depth[y0:y1, x0:x1][visible].mean(dtype=np.float64))
    return out
