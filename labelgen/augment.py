"""Geometric augmentation of frame windows: images, boxes, depth maps and feature maps in step.

A transform (:class:`HorizontalFlip`, :class:`Resize`, :class:`Crop`, :class:`RandomCrop`,
:class:`Compose`) draws a :class:`Plan` for one image size with ``transform.plan((width,
height), rng)``; the same ``rng`` (a ``numpy`` Generator or an int seed) gives the same plan.
A plan is deterministic: :class:`~labelgen.dataset.ShardWindowDataset` draws one per window and
applies it to every frame, so the frames of a clip stay consistent.

Each step works in the pixel coordinates of its own input (a ``Crop`` after a ``Resize`` is in
resized pixels). Images go through the steps one by one, on whole pixels (slicing, mirroring,
``cv2.resize``). Everything else uses the plan's :class:`View`, the steps folded into one map:
the output image shows source pixels [x0, x1) x [y0, y1), mirrored left-right if ``flip``,
scaled to ``size``. So boxes are transformed exactly, and maps are resampled once:

* boxes (x, y, w, h pixels) are clipped to the view, mapped to output pixels, and dropped when
  no area is left (``Plan.boxes`` returns which rows it kept, for the caller's other columns);
* a map (depth or features, (C, h, w) or (h, w)) covers the whole source image at its own
  resolution: cell (i, j) spans source pixels [j W/w, (j + 1) W/w) x [i H/h, (i + 1) H/h). The
  view's source pixels [x0, x1) are cells [x0 w/W, x1 w/W). The **output grid** keeps the cells
  per output pixel of the source: (round(H' h / H), round(W' w / W)) cells (half up, at least
  1) for an output of W' x H' pixels. An un-augmented frame keeps its grid, a crop keeps the
  native cell size, and a final ``Resize`` gives every frame of a shard the same grid;
* each output cell takes the bilinear value at its centre's source position with
  ``torch.nn.functional.grid_sample(..., align_corners=False, padding_mode="border")``.
  ``align_corners=False`` is the convention in which a cell is an area whose value sits at its
  centre and the grid's outer edges are the image edges (grid coordinate -1 is the left edge of
  the first cell), which is what a map covering the whole image means; ``align_corners=True``
  would pin the first and last cell centres to the image edges, misplacing content by up to
  half a cell. Within half a cell of an edge the edge value is used. Non-finite values count
  as missing: a cell is the weighted mean of its finite neighbours, NaN when they carry less
  than half of the weight. (Zeros meaning "no reading" in metric sensor depth blend like any
  other value.)

A flip mirrors feature maps: the features of a mirrored image are approximated by the mirrored
features of the image, which a ViT's are not exactly (its positional embeddings and learned
filters are not mirror-symmetric). Augmentation never changes per-instance labels such as the
soft depth: a depth label is a property of the instance, not of where it sits in the image.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from functools import cached_property
from typing import Sequence

import cv2
import numpy as np
import torch
import torch.nn.functional as F

from labelgen.errors import ConfigError

Size = tuple[int, int]  # (width, height) pixels
Rng = np.random.Generator | int | None


def resize_image(image: np.ndarray, size: Size) -> np.ndarray:
    """(H, W, 3) -> (height, width, 3) for ``size`` = (width, height): area averaging when the
    width shrinks, else bilinear; unchanged if already that size."""
    if (image.shape[1], image.shape[0]) == tuple(size):
        return image
    shrink = size[0] < image.shape[1]
    return cv2.resize(np.ascontiguousarray(image), tuple(size), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)


@dataclass(frozen=True)
class View:
    """Where an output image comes from: source pixels [x0, x1) x [y0, y1), mirrored left-right
    when ``flip``, scaled to ``size`` = (width, height) output pixels."""

    x0: float
    y0: float
    x1: float
    y1: float
    flip: bool
    size: Size


class Transform:
    """Base class: :meth:`steps` draws the deterministic steps for an image of ``size``."""

    def steps(self, size: Size, rng: np.random.Generator) -> tuple["Step", ...]:
        raise NotImplementedError

    def plan(self, size: Size, rng: Rng = None) -> "Plan":
        """The plan for images of ``size`` = (width, height); ``rng``: a Generator, a seed, or
        None for fresh OS entropy."""
        size = (int(size[0]), int(size[1]))
        return Plan(size, self.steps(size, np.random.default_rng(rng)))


class Step(Transform):
    """A deterministic transform: what a plan is made of."""

    def steps(self, size: Size, rng: np.random.Generator) -> tuple["Step", ...]:
        self.out_size(size)  # raises if the step does not apply to this size
        return (self,)

    def out_size(self, size: Size) -> Size:
        raise NotImplementedError

    def image(self, image: np.ndarray) -> np.ndarray:
        """(H, W, 3) -> (H', W', 3)."""
        raise NotImplementedError

    def view(self, view: View) -> View:
        """``view`` followed by this step."""
        raise NotImplementedError


@dataclass(frozen=True)
class _Mirror(Step):
    """Left-right mirror (what ``HorizontalFlip`` draws)."""

    def out_size(self, size: Size) -> Size:
        return size

    def image(self, image: np.ndarray) -> np.ndarray:
        return image[:, ::-1]

    def view(self, view: View) -> View:
        return replace(view, flip=not view.flip)


@dataclass(frozen=True)
class HorizontalFlip(Transform):
    """Mirror left-right with probability ``p``."""

    p: float = 0.5

    def __post_init__(self) -> None:
        if not 0.0 <= self.p <= 1.0:
            raise ConfigError(f"HorizontalFlip p must be in [0, 1], got {self.p!r}")

    def steps(self, size: Size, rng: np.random.Generator) -> tuple[Step, ...]:
        return (_Mirror(),) if rng.random() < self.p else ()


@dataclass(frozen=True)
class Resize(Step):
    """Scale to ``size`` = (width, height) pixels (boxes and maps follow; the aspect may change)."""

    size: Size

    def __post_init__(self) -> None:
        if not isinstance(self.size, (tuple, list)) or len(self.size) != 2 or not all(isinstance(v, (int, np.integer)) and v >= 1 for v in self.size):
            raise ConfigError(f"Resize size must be (width, height), integers >= 1, got {self.size!r}")
        object.__setattr__(self, "size", (int(self.size[0]), int(self.size[1])))

    def out_size(self, size: Size) -> Size:
        return self.size

    def image(self, image: np.ndarray) -> np.ndarray:
        return resize_image(image, self.size)

    def view(self, view: View) -> View:
        return replace(view, size=self.size)


@dataclass(frozen=True)
class Crop(Step):
    """Keep pixels [x0, x0 + width) x [y0, y0 + height) of the input."""

    x0: int
    y0: int
    width: int
    height: int

    def __post_init__(self) -> None:
        values = (self.x0, self.y0, self.width, self.height)
        if not all(isinstance(v, (int, np.integer)) for v in values) or min(self.x0, self.y0) < 0 or min(self.width, self.height) < 1:
            raise ConfigError(f"Crop needs integers x0, y0 >= 0 and width, height >= 1, got {self}")

    def out_size(self, size: Size) -> Size:
        if self.x0 + self.width > size[0] or self.y0 + self.height > size[1]:
            raise ConfigError(f"{self} does not fit in a {size[0]} x {size[1]} image")
        return (int(self.width), int(self.height))

    def image(self, image: np.ndarray) -> np.ndarray:
        return image[self.y0:self.y0 + self.height, self.x0:self.x0 + self.width]

    def view(self, view: View) -> View:
        sx = (view.x1 - view.x0) / view.size[0]  # source pixels per input pixel
        sy = (view.y1 - view.y0) / view.size[1]
        if view.flip:  # input x = u maps to source x1 - u * sx
            x0, x1 = view.x1 - (self.x0 + self.width) * sx, view.x1 - self.x0 * sx
        else:
            x0, x1 = view.x0 + self.x0 * sx, view.x0 + (self.x0 + self.width) * sx
        y0, y1 = view.y0 + self.y0 * sy, view.y0 + (self.y0 + self.height) * sy
        return View(x0, y0, x1, y1, view.flip, (int(self.width), int(self.height)))


@dataclass(frozen=True)
class RandomCrop(Transform):
    """A crop whose sides are a fraction f ~ U(``scale``) of the image's (one f for both, so the
    aspect ratio is kept, rounded to whole pixels), at a uniformly drawn position."""

    scale: tuple[float, float] = (0.6, 1.0)

    def __post_init__(self) -> None:
        if len(self.scale) != 2 or not 0.0 < self.scale[0] <= self.scale[1] <= 1.0:
            raise ConfigError(f"RandomCrop scale must be (low, high) with 0 < low <= high <= 1, got {self.scale!r}")

    def steps(self, size: Size, rng: np.random.Generator) -> tuple[Step, ...]:
        f = rng.uniform(*self.scale)
        width, height = (max(1, min(s, math.floor(f * s + 0.5))) for s in size)
        x0 = int(rng.integers(0, size[0] - width + 1))
        y0 = int(rng.integers(0, size[1] - height + 1))
        return (Crop(x0, y0, width, height),)


@dataclass(frozen=True)
class Compose(Transform):
    """``transforms`` one after the other, each drawn at the size the previous ones give."""

    transforms: Sequence[Transform] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        object.__setattr__(self, "transforms", tuple(self.transforms))
        bad = [t for t in self.transforms if not isinstance(t, Transform)]
        if bad:
            raise ConfigError(f"Compose takes labelgen.augment transforms, got {bad[0]!r}")

    def steps(self, size: Size, rng: np.random.Generator) -> tuple[Step, ...]:
        out: list[Step] = []
        for transform in self.transforms:
            for step in transform.steps(size, rng):
                size = step.out_size(size)
                out.append(step)
        return tuple(out)


@dataclass(frozen=True)
class Plan:
    """Drawn steps for source images of ``size`` = (width, height); apply to every frame of a window."""

    size: Size
    steps: tuple[Step, ...]

    @cached_property
    def view(self) -> View:
        view = View(0.0, 0.0, float(self.size[0]), float(self.size[1]), False, self.size)
        for step in self.steps:
            view = step.view(view)
        return view

    @property
    def out_size(self) -> Size:
        """(width, height) of the output image."""
        return self.view.size

    @property
    def identity(self) -> bool:
        return self.view == View(0.0, 0.0, float(self.size[0]), float(self.size[1]), False, self.size)

    def image(self, image: torch.Tensor) -> torch.Tensor:
        """(3, H, W) image of the source size -> (3, H', W') output image, same dtype."""
        if (image.shape[-1], image.shape[-2]) != self.size:
            raise ValueError(
                f"plan drawn for {self.size[0]} x {self.size[1]} images got a {image.shape[-1]} x {image.shape[-2]} image"
            )
        hwc = image.permute(1, 2, 0).numpy()
        for step in self.steps:
            hwc = step.image(hwc)
        return torch.from_numpy(np.ascontiguousarray(hwc.transpose(2, 0, 1)))

    def boxes(self, boxes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, 4) x, y, w, h source pixels -> ((M, 4) float32 x, y, w, h output pixels, (N,) bool
        rows kept): boxes are clipped to the view; those with no area left are dropped."""
        v = self.view
        b = np.asarray(boxes, np.float64).reshape(-1, 4)
        kx, ky = v.size[0] / (v.x1 - v.x0), v.size[1] / (v.y1 - v.y0)
        xa = (np.clip(b[:, 0], v.x0, v.x1) - v.x0) * kx
        xb = (np.clip(b[:, 0] + b[:, 2], v.x0, v.x1) - v.x0) * kx
        ya = (np.clip(b[:, 1], v.y0, v.y1) - v.y0) * ky
        yb = (np.clip(b[:, 1] + b[:, 3], v.y0, v.y1) - v.y0) * ky
        if v.flip:
            xa, xb = v.size[0] - xb, v.size[0] - xa
        keep = (xb > xa) & (yb > ya)
        out = np.stack([xa, ya, xb - xa, yb - ya], axis=1)[keep]
        return out.astype(np.float32), keep

    def grid_size(self, map_size: tuple[int, int]) -> tuple[int, int]:
        """(h', w') output grid of a map of (h, w) cells covering the source image (module docstring)."""
        (h, w), (out_w, out_h) = map_size, self.view.size
        return (
            max(1, math.floor(out_h * h / self.size[1] + 0.5)),
            max(1, math.floor(out_w * w / self.size[0] + 0.5)),
        )

    def resample(self, values: torch.Tensor) -> torch.Tensor:
        """A (C, h, w) or (h, w) map covering the source image -> the same on the output grid
        (:meth:`grid_size`), bilinear, same dtype; returned as is for an identity plan."""
        if self.identity:
            return values
        v = self.view
        h, w = values.shape[-2:]
        out_h, out_w = self.grid_size((h, w))
        # Source cell coordinates (cell i spans [i, i + 1)) of the output cell centres.
        cx0, cx1 = v.x0 * w / self.size[0], v.x1 * w / self.size[0]
        cy0, cy1 = v.y0 * h / self.size[1], v.y1 * h / self.size[1]
        u = (torch.arange(out_w, dtype=torch.float64) + 0.5) * ((cx1 - cx0) / out_w)
        gx = cx1 - u if v.flip else cx0 + u
        gy = cy0 + (torch.arange(out_h, dtype=torch.float64) + 0.5) * ((cy1 - cy0) / out_h)
        # align_corners=False: normalised -1 and 1 are the outer edges of the first and last cell.
        ny, nx = torch.meshgrid(2 * gy / h - 1, 2 * gx / w - 1, indexing="ij")
        grid = torch.stack([nx, ny], dim=-1)[None]  # (1, h', w', 2) as (x, y)
        # float64: a sample at a cell centre (a flip, an aligned crop) then returns the cell's value exactly.
        x = values.reshape(1, -1, h, w).to(torch.float64)

        def sample(t: torch.Tensor) -> torch.Tensor:
            return F.grid_sample(t, grid, mode="bilinear", padding_mode="border", align_corners=False)

        finite = torch.isfinite(x)
        if bool(finite.all()):
            out = sample(x)
        else:
            weight = sample(finite.to(torch.float64))
            mean = sample(torch.where(finite, x, torch.zeros_like(x))) / weight.clamp_min(0.5)
            out = torch.where(weight >= 0.5, mean, torch.full_like(mean, float("nan")))
        return out.reshape(*values.shape[:-2], out_h, out_w).to(values.dtype)
