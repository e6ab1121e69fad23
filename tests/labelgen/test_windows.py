"""Window planning, the frame cache, and cross-window depth stitching."""

import numpy as np
import pytest

from labelgen.errors import ConfigError
from labelgen.mot.images import FrameCache
from labelgen.windows import Stitcher, fit_overlap_scale_shift, plan_label_windows
from teachers.base import DepthKind, DepthPrediction


@pytest.mark.parametrize("n", [1, 2, 3, 7, 10, 31, 40])
@pytest.mark.parametrize("b", [1, 2, 4, 5, 8, 32])
def test_cover_windows_cover_every_frame(n, b):
    for s in range(1, b + 1):
        windows = plan_label_windows(n, b, s)
        covered = sorted({i for w in windows for i in w.indices})
        assert covered == list(range(n))
        assert windows[-1].indices[-1] == n - 1  # the last window ends at the last frame
        assert all(len(w.indices) == min(b, n) for w in windows)
        assert all(np.all(np.diff(w.indices) == 1) for w in windows)
        starts = [w.start for w in windows]
        assert starts == sorted(set(starts))
        assert all(b2 - a2 <= s for a2, b2 in zip(starts, starts[1:]))
        # finalisation points increase and end at n
        finals = [w.finalizes_before for w in windows]
        assert finals == sorted(finals) and finals[-1] == n


def test_pad_windows_follow_the_official_stepping():
    windows = plan_label_windows(40, 32, 22, policy="pad")
    assert [w.start for w in windows] == [0, 22]
    assert windows[1].indices[-1] == 39 and len(windows[1].indices) == 32
    assert windows[1].indices[17:] == (39,) * 15  # frames 22..39 then the last frame repeated


def test_bad_window_settings_are_clear_errors():
    with pytest.raises(ConfigError, match="stride 5 > window 4"):
        plan_label_windows(10, 4, 5)
    with pytest.raises(ConfigError, match=">= 1"):
        plan_label_windows(10, 0, 1)


def test_frame_cache_decodes_each_frame_once_over_overlapping_windows():
    calls = []
    cache = FrameCache(lambda i: calls.append(i) or np.full((2, 2, 3), i, np.uint8), capacity=5)
    for w in plan_label_windows(23, 4, 2):
        for i in w.indices:
            assert cache.get(i)[0, 0, 0] == i
    assert sorted(calls) == list(range(23))
    assert cache.decoded == 23


def test_fit_overlap_scale_shift_is_exact_for_an_affine_map():
    rng = np.random.default_rng(0)
    x = rng.uniform(0, 5, (3, 8, 8)).astype(np.float32)
    s, t = fit_overlap_scale_shift(x, 2.5 * x - 1.25)
    assert s == pytest.approx(2.5, rel=1e-6) and t == pytest.approx(-1.25, abs=1e-5)


def _run(stitcher, windows, outputs):
    final = {}
    for w, out in zip(windows, outputs):
        for f in stitcher.add(w, DepthPrediction(out, stitcher.kind)):
            assert f.index not in final, "a frame was finalised twice"
            final[f.index] = f.depth
    return final


def test_alignment_recovers_known_scale_and_shift():
    rng = np.random.default_rng(2)
    n, b, s = 20, 6, 3
    truth = rng.uniform(0.5, 4.0, (n, 5, 7)).astype(np.float32)
    windows = plan_label_windows(n, b, s)
    scales = rng.uniform(0.5, 2.0, len(windows))
    shifts = rng.uniform(-1.0, 1.0, len(windows))
    # window k sees (truth - t_k) / s_k: the same scene on its own affine scale
    outputs = [((truth[list(w.indices)] - shifts[k]) / scales[k]).astype(np.float32) for k, w in enumerate(windows)]
    stitcher = Stitcher(DepthKind.RELATIVE_DISPARITY)
    final = _run(stitcher, windows, outputs)
    assert sorted(final) == list(range(n))
    expected = (truth - shifts[0]) / scales[0]  # everything on window 0's scale
    for i in range(n):
        np.testing.assert_allclose(final[i], expected[i], rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(stitcher.scales, scales / scales[0], rtol=1e-4)
    np.testing.assert_allclose(stitcher.shifts, (shifts - shifts[0]) / scales[0], atol=1e-4)


def test_overlap_is_cross_faded():
    windows = plan_label_windows(4, 3, 1)  # [0,1,2], [1,2,3]
    a = np.zeros((3, 1, 1), np.float32)
    b = np.ones((3, 1, 1), np.float32)
    final = _run(Stitcher(DepthKind.METRIC), windows, [a, b])  # metric: no rescale, only blend
    assert final[0][0, 0] == 0.0 and final[3][0, 0] == 1.0
    assert final[1][0, 0] == pytest.approx(1 / 3) and final[2][0, 0] == pytest.approx(2 / 3)


def test_metric_depth_is_never_rescaled():
    windows = plan_label_windows(6, 4, 2)
    outputs = [np.full((4, 2, 2), 10.0 * (k + 1), np.float32) for k in range(len(windows))]
    stitcher = Stitcher(DepthKind.METRIC)
    _run(stitcher, windows, outputs)
    assert stitcher.scales == [1.0] * len(windows) and stitcher.shifts == [0.0] * len(windows)


def test_teacher_that_aligns_itself_latest_window_wins():
    windows = plan_label_windows(5, 4, 2, policy="pad")  # [0..3], [2,3,4,4], [4,4,4,4]
    outputs = [np.full((4, 1, 1), float(k), np.float32) for k in range(len(windows))]
    final = _run(Stitcher(DepthKind.RELATIVE_DISPARITY, teacher_aligns=True), windows, outputs)
    assert [float(final[i][0, 0]) for i in range(5)] == [0, 0, 1, 1, 2]


def test_stitcher_rejects_wrong_number_of_maps():
    w = plan_label_windows(4, 4, 2)[0]
    with pytest.raises(ValueError, match="returned 3 maps for a window of 4"):
        list(Stitcher(DepthKind.METRIC).add(w, DepthPrediction(np.zeros((3, 1, 1), np.float32), DepthKind.METRIC)))


def test_prefetching_cache_decodes_each_frame_once_in_background_threads():
    import threading

    threads = set()

    def load(i):
        threads.add(threading.current_thread().name)
        return np.full((2, 2, 3), i, np.uint8)

    cache = FrameCache(load, capacity=4 + 2 + 1, workers=2)
    windows = plan_label_windows(23, 4, 2)
    for number, w in enumerate(windows):
        got = [cache.get(i)[0, 0, 0] for i in w.indices]
        if number + 1 < len(windows):
            cache.prefetch(windows[number + 1].indices)
        assert got == list(w.indices)
    cache.close()
    assert cache.decoded == 23
    assert any(name.startswith("decode") for name in threads)


def test_prefetch_errors_surface_in_get():
    from labelgen.errors import DataError

    def load(i):
        if i == 3:
            raise DataError("corrupt JPEG", f"{i:06d}.jpg")
        return np.zeros((1, 1, 3), np.uint8)

    cache = FrameCache(load, capacity=8, workers=1)
    cache.prefetch(range(5))
    assert cache.get(2).shape == (1, 1, 3)
    with pytest.raises(DataError, match="000003.jpg: corrupt JPEG"):
        cache.get(3)
    cache.close()


def test_the_stitch_fits_on_a_fixed_grid_of_the_overlap():
    from labelgen.windows import FIT_GRID, grid_indices

    rows, cols = grid_indices((518, 924), FIT_GRID)
    assert len(rows) == len(cols) == FIT_GRID
    assert (rows[0], rows[-1], cols[0], cols[-1]) == (0, 517, 0, 923)  # corners included, deterministic
    rows_small, cols_small = grid_indices((5, 7), FIT_GRID)
    assert list(rows_small) == list(range(5)) and list(cols_small) == list(range(7))  # small maps: every pixel

    # Window 1 is window 0's scene at scale 2, shift 0.5, except off the grid, where it is noise:
    # the grid fit sees the exact map, a fit on every pixel would not.
    rng = np.random.default_rng(5)
    windows = plan_label_windows(6, 4, 2)
    truth = rng.uniform(1.0, 3.0, (6, 100, 150)).astype(np.float32)
    second = (truth[2:6] - 0.5) / 2.0
    on_grid = np.zeros((100, 150), bool)
    on_grid[np.ix_(*grid_indices((100, 150), FIT_GRID))] = True
    second = np.where(on_grid, second, rng.uniform(0, 10, second.shape)).astype(np.float32)
    outputs = [truth[0:4], second]
    grid = Stitcher(DepthKind.RELATIVE_DISPARITY)
    _run(grid, windows, outputs)
    assert grid.scales[1] == pytest.approx(2.0, rel=1e-5) and grid.shifts[1] == pytest.approx(0.5, abs=1e-5)
    every = Stitcher(DepthKind.RELATIVE_DISPARITY, fit_grid=None)
    _run(every, windows, outputs)
    assert abs(every.scales[1] - 2.0) > 0.1


@pytest.mark.parametrize("kind, aligns, fit_grid", [
    (DepthKind.RELATIVE_DISPARITY, False, 64), (DepthKind.RELATIVE_DISPARITY, False, None),
    (DepthKind.METRIC, False, 64), (DepthKind.RELATIVE_DISPARITY, True, 64),
])
def test_tensor_predictions_stitch_to_the_same_values_as_arrays(kind, aligns, fit_grid):
    torch = pytest.importorskip("torch")
    rng = np.random.default_rng(9)
    windows = plan_label_windows(17, 6, 3)
    outputs = [rng.uniform(0.5, 4.0, (len(w.indices), 90, 130)).astype(np.float32) for w in windows]
    host, device = Stitcher(kind, aligns, fit_grid), Stitcher(kind, aligns, fit_grid)
    want = _run(host, windows, outputs)
    got = _run(device, windows, [torch.from_numpy(o) for o in outputs])
    assert sorted(got) == sorted(want) == list(range(17))
    for index in want:
        assert isinstance(got[index], torch.Tensor) and got[index].dtype == torch.float32
        np.testing.assert_array_equal(got[index].numpy(), want[index])
    assert device.scales == host.scales and device.shifts == host.shifts
