"""labelgen.augment on synthetic arrays: flips, crops, resizes of images, boxes and maps in step."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from labelgen.augment import Compose, Crop, HorizontalFlip, RandomCrop, Resize
from labelgen.errors import ConfigError

SIZE = (70, 50)  # (width, height) image pixels
MAP = (9, 13)  # (h, w) cells: not a divisor of the image size


def coordinate_map(size=SIZE, cells=MAP) -> torch.Tensor:
    """(2, h, w) float32: channel 0 / 1 = image x / y of each cell's centre, in source pixels."""
    (width, height), (h, w) = size, cells
    xs = (np.arange(w) + 0.5) * width / w
    ys = (np.arange(h) + 0.5) * height / h
    return torch.from_numpy(np.stack(np.meshgrid(xs, ys, indexing="xy")).astype(np.float32))


def coordinate_image(size=SIZE) -> torch.Tensor:
    """(3, H, W) uint8: red = x, green = y of each pixel, blue = 7."""
    width, height = size
    y, x = np.mgrid[0:height, 0:width]
    return torch.from_numpy(np.stack([x, y, np.full_like(x, 7)]).astype(np.uint8))


def some_boxes(rng, n=12, size=SIZE) -> np.ndarray:
    width, height = size
    xy = rng.uniform(0, [width - 3, height - 3], (n, 2))
    wh = rng.uniform(1, [width, height], (n, 2))
    wh = np.minimum(wh, [width, height] - xy)  # clipped to the image, as in a shard
    return np.concatenate([xy, wh], 1).astype(np.float32)


def apply(plan, image, boxes, depth, features):
    out_boxes, keep = plan.boxes(boxes)
    assert keep.all()
    return plan.image(image), out_boxes, plan.resample(depth), plan.resample(features)


def test_flip_mirrors_and_twice_is_the_identity():
    rng = np.random.default_rng(0)
    image = torch.from_numpy(rng.integers(0, 256, (3, *SIZE[::-1]), dtype=np.uint8))
    boxes = some_boxes(rng)
    depth = torch.from_numpy(rng.uniform(1, 30, MAP).astype(np.float32))
    depth[2, 3] = float("nan")  # an invalid reading stays where it is, and spreads nowhere
    features = torch.from_numpy(rng.normal(0, 1, (5, *MAP)).astype(np.float16))
    plan = HorizontalFlip(p=1.0).plan(SIZE, 0)
    assert plan.out_size == SIZE and not plan.identity
    once = apply(plan, image, boxes, depth, features)
    torch.testing.assert_close(once[0], image.flip(-1), rtol=0, atol=0)
    mirrored = boxes.copy()
    mirrored[:, 0] = SIZE[0] - boxes[:, 0] - boxes[:, 2]
    np.testing.assert_allclose(once[1], mirrored, atol=1e-4)
    assert once[3].dtype == torch.float16 and once[3].shape == features.shape
    np.testing.assert_array_equal(once[3].numpy(), features.flip(-1).numpy())
    np.testing.assert_allclose(once[2].numpy(), depth.flip(-1).numpy(), rtol=1e-6)  # NaN at the mirrored cell only
    twice = apply(plan, *once)
    torch.testing.assert_close(twice[0], image, rtol=0, atol=0)
    np.testing.assert_allclose(twice[1], boxes, atol=1e-4)
    np.testing.assert_allclose(twice[2].numpy(), depth.numpy(), rtol=1e-6)
    np.testing.assert_array_equal(twice[3].numpy(), features.numpy())
    assert Compose([HorizontalFlip(1.0), HorizontalFlip(1.0)]).plan(SIZE).identity
    assert HorizontalFlip(p=0.0).plan(SIZE).identity


def test_resize_scales_boxes_and_resamples_maps_to_the_output_grid():
    rng = np.random.default_rng(1)
    boxes = some_boxes(rng)
    plan = Resize((140, 25)).plan(SIZE)
    out, keep = plan.boxes(boxes)
    assert keep.all()
    np.testing.assert_allclose(out, boxes * np.array([2.0, 0.5, 2.0, 0.5], np.float32), rtol=1e-6)
    image = plan.image(coordinate_image())
    assert tuple(image.shape) == (3, 25, 140)
    # cells per output pixel kept: 13 cells over 70 px -> 26 over 140; 9 over 50 -> 4.5 -> 5 (half up)
    grid = plan.resample(coordinate_map())
    assert tuple(grid.shape) == (2, 5, 26) and plan.grid_size(MAP) == (5, 26)
    # every output cell holds the source coordinates of its own centre (the map is linear; the
    # rows beyond the outermost source cell centres are clamped to them)
    xs = (np.arange(26) + 0.5) * 140 / 26 / 2.0
    ys = (np.arange(5) + 0.5) * 25 / 5 / 0.5
    np.testing.assert_allclose(grid[0, 2].numpy(), np.clip(xs, 70 / 26, 70 - 70 / 26), atol=1e-4)
    np.testing.assert_allclose(grid[1, :, 0].numpy(), np.clip(ys, 50 / 18, 50 - 50 / 18), atol=1e-4)


CASES = {  # plan -> where output pixel (u, v) comes from, in source pixels (worked out by hand)
    "crop": (Crop(11, 7, 40, 30), lambda u, v: (11 + u, 7 + v)),
    "crop-flip": (Compose([Crop(11, 7, 40, 30), HorizontalFlip(1.0)]), lambda u, v: (11 + 40 - u, 7 + v)),
    "crop-resize": (Compose([Crop(20, 10, 35, 25), Resize((70, 100))]), lambda u, v: (20 + u / 2, 10 + v / 4)),
    "flip-crop": (Compose([HorizontalFlip(1.0), Crop(5, 0, 30, 50)]), lambda u, v: (70 - 5 - u, v)),
    "resize-crop-flip": (
        Compose([Resize((140, 100)), Crop(30, 20, 80, 60), HorizontalFlip(1.0)]),
        lambda u, v: ((30 + 80 - u) / 2, (20 + v) / 2),
    ),
}


@pytest.mark.parametrize("name", CASES)
def test_crop_keeps_boxes_image_and_feature_cells_aligned(name):
    transform, to_source = CASES[name]
    plan = transform.plan(SIZE)
    rng = np.random.default_rng(2)
    boxes = some_boxes(rng, 40)
    out, keep = plan.boxes(boxes)
    assert 0 < keep.sum() < len(boxes)  # some boxes left the crop
    # Kept boxes: their corners map back onto the original corners clipped to the crop window.
    (ax, ay), (bx, by) = to_source(0, 0), to_source(*plan.out_size)
    lo, hi = np.minimum([ax, ay], [bx, by]), np.maximum([ax, ay], [bx, by])
    corners = np.stack(to_source(out[:, 0], out[:, 1]) + to_source(out[:, 0] + out[:, 2], out[:, 1] + out[:, 3]), 1)
    back = np.stack([corners[:, [0, 2]].min(1), corners[:, [1, 3]].min(1), corners[:, [0, 2]].max(1), corners[:, [1, 3]].max(1)], 1)
    want = np.concatenate([np.clip(boxes[:, :2], lo, hi), np.clip(boxes[:, :2] + boxes[:, 2:], lo, hi)], 1)
    np.testing.assert_allclose(back, want[keep], atol=1e-3)
    dropped = want[~keep]
    assert np.all((dropped[:, 2] <= dropped[:, 0]) | (dropped[:, 3] <= dropped[:, 1]))  # no area left
    # The feature cell under each box centre encodes that centre's source coordinates, within a cell.
    grid = plan.resample(coordinate_map()).numpy()
    out_h, out_w = grid.shape[1:]
    out_width, out_height = plan.out_size
    centre_u, centre_v = out[:, 0] + out[:, 2] / 2, out[:, 1] + out[:, 3] / 2
    j = np.minimum((centre_u * out_w / out_width).astype(int), out_w - 1)
    i = np.minimum((centre_v * out_h / out_height).astype(int), out_h - 1)
    sx, sy = to_source(centre_u, centre_v)
    source_cell = (SIZE[0] / MAP[1], SIZE[1] / MAP[0])
    output_cell = (abs(bx - ax) / out_w, abs(by - ay) / out_h)  # an output cell, in source pixels
    assert np.all(np.abs(grid[0, i, j] - sx) <= max(source_cell[0], output_cell[0]))
    assert np.all(np.abs(grid[1, i, j] - sy) <= max(source_cell[1], output_cell[1]))
    # The image moved with them: the pixel under each box centre is that centre's source pixel.
    image = plan.image(coordinate_image()).numpy().astype(float)
    assert image.shape == (3, out_height, out_width)
    pu, pv = centre_u.astype(int).clip(0, out_width - 1), centre_v.astype(int).clip(0, out_height - 1)
    px, py = to_source(pu + 0.5, pv + 0.5)  # source position of the output pixel's centre
    scale = max(abs(bx - ax) / out_width, abs(by - ay) / out_height)
    assert np.all(np.abs(image[0, pv, pu] - (px - 0.5)) <= scale)
    assert np.all(np.abs(image[1, pv, pu] - (py - 0.5)) <= scale)


def test_output_grid_rule():
    assert Compose([]).plan(SIZE).grid_size(MAP) == MAP  # nothing drawn: the grid is kept
    assert Crop(0, 0, 35, 25).plan(SIZE).grid_size(MAP) == (5, 7)  # 4.5 -> 5, 6.5 -> 7 cells (half up)
    assert Crop(0, 0, 1, 1).plan(SIZE).grid_size(MAP) == (1, 1)  # at least one cell
    final = [Compose([RandomCrop((0.5, 1.0)), Resize((64, 32))]).plan(SIZE, seed) for seed in range(5)]
    assert {p.grid_size(MAP) for p in final} == {(6, 12)}  # a final Resize fixes the grid: batches stack
    assert len({p.steps for p in final}) > 1


def test_missing_values_do_not_spread():
    depth = torch.full(MAP, 10.0)
    depth[4, 6] = float("nan")
    out = Crop(1, 0, 69, 50).plan(SIZE).resample(depth)  # shifts the grid by a fraction of a cell
    assert out.shape == (9, 13)
    nan = torch.isnan(out)
    assert 1 <= int(nan.sum()) <= 2 and bool(nan[4, 5:7].any())
    torch.testing.assert_close(out[~nan], torch.full((int((~nan).sum()),), 10.0))


def test_a_seed_fixes_the_draw():
    transform = Compose([RandomCrop(scale=(0.5, 0.9)), HorizontalFlip(0.5), Resize((32, 24))])
    assert transform.plan(SIZE, 3) == transform.plan(SIZE, 3)
    assert transform.plan(SIZE, np.random.default_rng(3)) == transform.plan(SIZE, 3)
    plans = [transform.plan(SIZE, seed) for seed in range(40)]
    assert len({p.steps[0] for p in plans}) > 10
    flips = sum(p.view.flip for p in plans)
    assert 5 < flips < 35
    for plan in plans:
        crop = plan.steps[0]
        assert isinstance(crop, Crop) and crop.x0 + crop.width <= SIZE[0] and crop.y0 + crop.height <= SIZE[1]
        assert 0.5 * SIZE[0] - 1 <= crop.width <= 0.9 * SIZE[0] + 1
        assert abs(crop.width / crop.height - SIZE[0] / SIZE[1]) < 0.1  # one fraction for both sides
        assert plan.out_size == (32, 24)


def test_bad_transforms_are_clear_errors():
    with pytest.raises(ConfigError, match=r"HorizontalFlip p must be in \[0, 1\], got 1.5"):
        HorizontalFlip(1.5)
    with pytest.raises(ConfigError, match="Resize size must be"):
        Resize((0, 10))
    with pytest.raises(ConfigError, match="Crop needs integers"):
        Crop(-1, 0, 10, 10)
    with pytest.raises(ConfigError, match=r"does not fit in a 70 x 50 image"):
        Crop(0, 0, 71, 10).plan(SIZE)
    with pytest.raises(ConfigError, match=r"does not fit in a 35 x 25 image"):
        Compose([Resize((35, 25)), Crop(0, 0, 36, 10)]).plan(SIZE)
    with pytest.raises(ConfigError, match="RandomCrop scale"):
        RandomCrop((0.0, 1.0))
    with pytest.raises(ConfigError, match="Compose takes labelgen.augment transforms"):
        Compose(["flip"])
    with pytest.raises(ValueError, match="plan drawn for 70 x 50 images got a 64 x 48 image"):
        Crop(0, 0, 10, 10).plan(SIZE).image(torch.zeros(3, 48, 64, dtype=torch.uint8))
