"""The official long-video inference of Video Depth Anything, one 32-frame window at a time.

The official ``infer_video_depth`` (re-implemented here from its description, not copied):

* windows of ``WINDOW`` = 32 frames start every ``STRIDE`` = 22 frames (``range(0, n, 22)``), so
  consecutive windows overlap by 10; indices past the end repeat the last frame;
* from the second window on, the first 10 input slots are replaced by the previous window's
  (already substituted) inputs at ``KEYFRAMES`` = 0, 12, 24..31: slot 0 is always frame 0, slot 1
  the frame at slot 12 of the previous window, slots 2..9 the same frames as without substitution;
* every window is one forward; its depth is resized to the frame size;
* from the second window on, a least-squares scale and shift (``fit_keyframe_scale_shift``, float32) maps
  the predictions at slots 0 and 1 onto the stored references (the first window's raw prediction
  of frame 0, and the aligned prediction of the previous slot-12 frame); the metric models skip
  the fit (scale 1, shift 0). Aligned values are clamped at 0;
* slots 2..9 are cross-faded linearly (weights 0, 1/7, .., 1 on the new window) with the previous
  window's aligned values of the same frames; slots 10..31 are new; slots 0 and 1 keep the
  previous window's values (their inputs were keyframes, not these frames).

:class:`LongVideoAligner` keeps that state between windows; :meth:`LongVideoAligner.align` returns
each window's 32 final depths, so writing windows in order with "the later window wins" on
overlapping frames gives the official result (what :func:`infer_video_depth` does).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from teachers.depth.vda.model import VideoDepthAnything
from teachers.depth.vda.preprocess import effective_input_size, network_size, prepare_frames, resize_depth_align_corners

WINDOW = 32
OVERLAP = 10
STRIDE = WINDOW - OVERLAP
KEYFRAMES = (0, 12, 24, 25, 26, 27, 28, 29, 30, 31)  # slots of the previous input reused in slots 0..9
BLEND = 8  # cross-faded slots, 2..9
FIT = OVERLAP - BLEND  # slots 0 and 1: the keyframes that fix scale and shift


def fit_keyframe_scale_shift(prediction: np.ndarray, target: np.ndarray) -> tuple[float, float]:
    """Least-squares (scale, shift) with scale * prediction + shift ~ target, in float32; (1, 0) if degenerate.

    The official fit of a window's keyframe slots onto their references: float32 normal
    equations over every value, as the official code computes them (no finite-pixel filtering,
    unlike the label engine's :func:`labelgen.windows.fit_overlap_scale_shift`)."""
    p = prediction.astype(np.float32).ravel()
    t = target.astype(np.float32).ravel()
    a00, a01, a11 = np.sum(p * p), np.sum(p), np.float32(p.size)
    b0, b1 = np.sum(p * t), np.sum(t)
    det = a00 * a11 - a01 * a01
    if det == 0:
        return 1.0, 0.0
    return (a11 * b0 - a01 * b1) / det, (a00 * b1 - a01 * b0) / det


def vda_window_starts(num_frames: int) -> range:
    """First frame of every official VDA long-video window of a num_frames-long video: 0, 22, 44, ... < num_frames."""
    return range(0, num_frames, STRIDE)


@dataclass
class LongVideoAligner:
    """The official algorithm's cross-window state, for one sequence.

    Call :meth:`prepare` on each window's network input, run the model on what it returns, then
    :meth:`align` on the depth resized to the frame size.
    """

    metric: bool = False  # metric models are not rescaled
    previous_input: torch.Tensor | None = None  # (32, 3, h, w) last window's input, keyframes substituted
    references: list[np.ndarray] = field(default_factory=list)  # (H, W) targets for slots 0 and 1
    tail: np.ndarray | None = None  # (10, H, W) final depth of the last window's slots 22..31

    def reset(self) -> None:
        """Forget the previous windows (a new sequence starts)."""
        self.previous_input, self.references, self.tail = None, [], None

    def prepare(self, inputs: torch.Tensor) -> torch.Tensor:
        """Window input (32, 3, h, w) -> the input to run: the first 10 slots replaced by keyframes."""
        if inputs.shape[0] != WINDOW:
            raise ValueError(f"the official long-video mode runs windows of {WINDOW} frames, got {inputs.shape[0]}")
        if self.previous_input is not None:
            if self.previous_input.shape != inputs.shape:
                raise ValueError(
                    f"window input {tuple(inputs.shape)} differs from the previous {tuple(self.previous_input.shape)}; "
                    "call reset() (the teacher's start_sequence()) when a new sequence starts"
                )
            inputs = inputs.clone()
            inputs[:OVERLAP] = self.previous_input[list(KEYFRAMES)]
        self.previous_input = inputs
        return inputs

    def align(self, raw: np.ndarray) -> np.ndarray:
        """Raw depth (32, H, W) of the prepared window -> its final depth (32, H, W) float32."""
        if self.tail is None:
            final = raw.astype(np.float32)
            self.references = [final[0].copy(), final[KEYFRAMES[1]].copy()]
        else:
            if self.metric:
                scale, shift = 1.0, 0.0
            else:
                scale, shift = fit_keyframe_scale_shift(raw[:FIT], np.stack(self.references))
            final = np.maximum(raw * scale + shift, 0).astype(np.float32, copy=False)
            self.references = [self.references[0], final[KEYFRAMES[1]].copy()]
            for i in range(BLEND):
                weight = i / (BLEND - 1)
                final[FIT + i] = self.tail[FIT + i] * (1 - weight) + final[FIT + i] * weight
            final[:FIT] = self.tail[:FIT]
        self.tail = final[STRIDE:].copy()
        return final


def inference_autocast(device: torch.device, fp32: bool = False) -> torch.autocast:
    """float16 autocast on CUDA unless fp32; plain float32 elsewhere."""
    return torch.autocast(device_type=device.type, dtype=torch.float16, enabled=device.type == "cuda" and not fp32)


def run_window(
    model: VideoDepthAnything,
    inputs: torch.Tensor,
    frame_size: tuple[int, int],
    fp32: bool = False,
    host: bool = True,
) -> tuple[np.ndarray | torch.Tensor, dict[str, torch.Tensor]]:
    """One forward of a window (T, 3, h, w) -> depth (T, H, W) float32 at frame_size, and the reassemble maps.

    The depth is resized to frame_size on the inputs' device. ``host=True``: returned as a host
    array (a pinned, non-blocking copy on CUDA); ``host=False``: as a float32 tensor left on the
    device, for callers that copy it back later together with the features (or never).
    """
    with torch.inference_mode():
        with inference_autocast(inputs.device, fp32):
            depth, maps = model(inputs[None], return_features=True)
        depth = resize_depth_align_corners(depth[0], frame_size)  # float32, outside autocast
    if not host:
        return depth, maps
    from teachers.transfer import to_host

    return to_host([depth])[0], maps


def infer_video_depth(
    model: VideoDepthAnything,
    frames: np.ndarray,
    input_size: int = 518,
    device: str | torch.device = "cpu",
    fp32: bool = False,
    metric: bool = False,
) -> np.ndarray:
    """The official long-video inference over a whole video: RGB uint8 (N, H, W, 3) -> depth (N, H, W) float32."""
    count, height, width = frames.shape[:3]
    size = network_size(height, width, effective_input_size(height, width, input_size))
    aligner = LongVideoAligner(metric=metric)
    depths: list[np.ndarray] = []
    for start in vda_window_starts(count):
        indices = np.minimum(np.arange(start, start + WINDOW), count - 1)
        inputs = aligner.prepare(prepare_frames(frames[indices], size).to(device))
        raw, _ = run_window(model, inputs, (height, width), fp32)
        depths[start:] = list(aligner.align(raw))
    return np.stack(depths[:count])
