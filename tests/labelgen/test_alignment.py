"""Loss-ready features and the two teacher losses (labelgen.alignment)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from labelgen.alignment import (
    DEPTR_ALIGNMENT,
    cosine_alignment_loss,
    depth_target_loss,
    detector_map_size,
    loss_ready_for_input,
    resample_channels,
)


def _loss_on_raw(detector: list[torch.Tensor], raw: list[torch.Tensor]) -> torch.Tensor:
    """The trainer's alignment loss written out step by step on raw teacher maps (SPEC.md (g))."""
    total = 0.0
    for det, teacher, channels in zip(detector, raw, (48, 96, 192)):
        def squeeze(x: torch.Tensor) -> torch.Tensor:
            n, c, h, w = x.shape
            out = F.interpolate(x.permute(0, 2, 3, 1).reshape(-1, 1, c), size=channels, mode="linear", align_corners=True)
            return out.reshape(n, h, w, channels).permute(0, 3, 1, 2)

        d = F.interpolate(squeeze(teacher), size=det.shape[-2:], mode="bilinear", align_corners=True)
        total = total + 1 - F.cosine_similarity(squeeze(det), d, dim=1).mean()
    return total / 3


@pytest.mark.parametrize("input_hw", [(480, 2048), (270, 480)])
def test_loss_on_loss_ready_maps_equals_loss_on_raw_maps(input_hw) -> None:
    torch.manual_seed(0)
    grid = (round(input_hw[0] / 14), round(input_hw[1] / 14))
    raw = [
        torch.randn(2, 96, grid[0] * 2, grid[1] * 2),
        torch.randn(2, 192, grid[0], grid[1]),
        torch.randn(2, 384, (grid[0] + 1) // 2, (grid[1] + 1) // 2),
    ]
    names = ("layer_2", "layer_3", "layer_4")
    detector = [torch.randn(2, 256, *detector_map_size(input_hw, DEPTR_ALIGNMENT[n][0])) for n in names]
    ready = [loss_ready_for_input(n, r, input_hw) for n, r in zip(names, raw)]
    assert [tuple(r.shape[1:]) for r in ready] == [(c, *detector_map_size(input_hw, s)) for s, c in (DEPTR_ALIGNMENT[n] for n in names)]
    assert torch.allclose(cosine_alignment_loss(detector, ready), _loss_on_raw(detector, raw), atol=1e-6)


def test_detector_map_sizes() -> None:
    assert [detector_map_size((480, 2048), s) for s in (8, 16, 32)] == [(60, 256), (30, 128), (15, 64)]
    assert [detector_map_size((1080, 1920), s) for s in (8, 16, 32)] == [(135, 240), (68, 120), (34, 60)]


def test_loss_ready_values_per_frame_at_480x2048() -> None:
    """VDA-S layer_2..4 at 480x2048: 3.34 M raw values per frame, 1.29 M loss-ready (2.59x fewer)."""
    raw = 96 * 68 * 292 + 192 * 34 * 146 + 384 * 17 * 73
    ready = sum(c * h * w for c, (h, w) in ((c, detector_map_size((480, 2048), s)) for s, c in DEPTR_ALIGNMENT.values()))
    assert (raw, ready) == (3_335_808, 1_290_240)


def test_channel_resampling_is_linear_with_fixed_ends() -> None:
    x = torch.arange(5, dtype=torch.float32).reshape(1, 5, 1, 1).repeat(1, 1, 2, 3)
    out = resample_channels(x, 9)
    assert torch.allclose(out[0, :, 0, 0], torch.linspace(0, 4, 9))


def test_depth_target_loss() -> None:
    pred = torch.tensor([0.1, 0.2, 0.3])
    target = torch.tensor([[2.0], [5.0], [7.0]])
    want = ((pred * 25 - target.reshape(-1)) ** 2).mean() / 3 / 25
    assert torch.isclose(depth_target_loss(pred, target), want)
    assert depth_target_loss(torch.zeros(0), torch.zeros(0, 1)).item() == 0.0
    with pytest.raises(ValueError, match="as many predictions"):
        depth_target_loss(pred, target[:2])
    np.testing.assert_allclose(depth_target_loss(target.reshape(-1) / 25, target).item(), 0.0, atol=1e-7)
