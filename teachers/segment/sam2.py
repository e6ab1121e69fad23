"""SAM 2.1 and EdgeTAM box-prompted segmenters through transformers (image mode).

Per frame: one image-encoder pass, then all the frame's boxes as one batched box prompt
(chunked by ``box_batch`` only to bound memory), ``multimask_output=False``. The decoder's
low-resolution logits are upsampled to the frame size (bilinear, half-pixel centres, as the
SAM 2 post-processing does) one box at a time and only inside the box's region, then
thresholded at logit 0, so no full-frame float mask is ever held for all boxes at once.

:meth:`Segmenter.segment_many` (here :meth:`_PromptSegmenter._segment_many`) takes several frames
(e.g. a window's) and runs the image encoder on up to ``batch`` of them at once, then each frame's
prompts as :meth:`segment` does; its masks are those of one :meth:`segment` call per frame. Masks
are thresholded on the device and come back to the host as one bool copy per frame (pinned,
non-blocking on CUDA);
``segment_many(..., keep_on_device=True)`` leaves them on the device as bool tensors (for
:func:`labelgen.labels_torch.compute_labels_torch`).

Preprocessing mirrors the SAM 2 transforms: RGB in [0, 1], resized (bilinear, antialiased) to
the model's square input (1024 for the released models), ImageNet mean/std; boxes (x0, y0, x0 + w, y0 + h) are rescaled
to that square.

EdgeTAM's RepViT-M1 encoder is built without timm: see :mod:`teachers.segment.repvit` (the config
glue) and :mod:`teachers.segment.repvit_model` (the network, imported when an EdgeTAM model loads).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, ClassVar, Mapping, Sequence

import numpy as np

from teachers.errors import ConfigError
from teachers.base import MaskSet, Option, Segmenter, SegmentRequest
from teachers.hf import load_pretrained, resolve_model_dir
from teachers.imaging import IMAGENET_MEAN, IMAGENET_STD


def prompt_boxes(boxes: np.ndarray, height: int, width: int, input_size: int) -> np.ndarray:
    """(N, 4) x, y, w, h image pixels -> (N, 4) float32 x0, y0, x1, y1 in the square network input."""
    x0, y0, w, h = (boxes[:, i].astype(np.float64) for i in range(4))
    sx, sy = input_size / width, input_size / height
    return np.stack([x0 * sx, y0 * sy, (x0 + w) * sx, (y0 + h) * sy], axis=1).astype(np.float32)


def preprocess(image: np.ndarray, input_size: int, device: str) -> Any:
    """(H, W, 3) uint8 RGB -> (1, 3, S, S) float32 tensor on ``device`` (S = input_size)."""
    import torch

    from teachers.transfer import to_device

    pixels = to_device(image, device).permute(2, 0, 1)[None].float() / 255.0  # uint8 upload
    pixels = torch.nn.functional.interpolate(
        pixels, (input_size, input_size), mode="bilinear", align_corners=False, antialias=True
    )
    mean = torch.tensor(IMAGENET_MEAN, dtype=torch.float32, device=device).view(1, 3, 1, 1)
    std = torch.tensor(IMAGENET_STD, dtype=torch.float32, device=device).view(1, 3, 1, 1)
    return (pixels - mean) / std


def _axis_taps(out_len: int, in_len: int, start: int, stop: int, device: Any) -> tuple[Any, Any, Any]:
    """Source indices (i0, i1) and weight of i1 for output cells start..stop-1 (half-pixel bilinear)."""
    import torch

    scale = float(np.float32(in_len) / np.float32(out_len))  # in float32, as torch computes it
    src = ((torch.arange(start, stop, device=device, dtype=torch.float32) + 0.5) * scale - 0.5).clamp(min=0)
    i0 = src.long().clamp(max=in_len - 1)
    i1 = (i0 + 1).clamp(max=in_len - 1)
    return i0, i1, (src - i0).clamp(0, 1)


def upsample_crop(low: Any, out_hw: tuple[int, int], region: tuple[int, int, int, int]) -> Any:
    """The ``region`` crop of ``low`` (h, w) bilinearly upsampled to ``out_hw``, computed for the region only.

    Equals ``F.interpolate(low[None, None], out_hw, mode="bilinear", align_corners=False)[0, 0,
    y0:y1, x0:x1]``; returns a (y1 - y0, x1 - x0) float tensor.
    """
    x0, y0, x1, y1 = region
    ry0, ry1, wy = _axis_taps(out_hw[0], low.shape[0], y0, y1, low.device)
    rx0, rx1, wx = _axis_taps(out_hw[1], low.shape[1], x0, x1, low.device)
    rows = low[ry0] * (1 - wy)[:, None] + low[ry1] * wy[:, None]
    return rows[:, rx0] * (1 - wx) + rows[:, rx1] * wx


def _prompt_options(default_model: str) -> Mapping[str, Option]:
    return {
        "model": Option(str, default_model, "local model dir or cached hub id", check=bool, check_text="a non-empty path or hub id"),
        "box_batch": Option(int, 64, "boxes per decoder call (bounds memory)", min=1, affects_labels=False),
        "batch": Option(
            int, 1, "frames per image-encoder call in segment_many (a window's frames at once; bounds memory)", min=1,
            affects_labels=False,
        ),
    }


class _PromptSegmenter(Segmenter):
    """Shared SAM 2 / EdgeTAM implementation; subclasses name the transformers model class."""

    model_class: ClassVar[str] = ""

    def __init__(self, device: str = "cpu", **options: Any) -> None:
        super().__init__(device, **options)
        self.box_batch = int(self.config["box_batch"])
        self.batch = int(self.config["batch"])
        self.model_dir = resolve_model_dir(str(self.config["model"]), self.name)
        self.model = self._load(self.model_dir).to(device).eval()
        self.input_size = int(self.model.config.prompt_encoder_config.image_size)

    def _load(self, model_dir: Path) -> Any:
        import transformers

        return load_pretrained(getattr(transformers, self.model_class), model_dir, self.name)

    def _context(self) -> Any:
        """inference mode, with float16 autocast on CUDA."""
        import contextlib

        import torch

        stack = contextlib.ExitStack()
        stack.enter_context(torch.inference_mode())
        on_cuda = torch.device(self.device).type == "cuda"
        stack.enter_context(torch.autocast("cuda", dtype=torch.float16, enabled=on_cuda))
        return stack

    def _embeddings(self, images: Sequence[np.ndarray]) -> list[list[Any]]:
        """One image-encoder pass over ``images``: per image, its per-level embeddings (1, C, h, w)."""
        import torch

        pixels = torch.cat([preprocess(image, self.input_size, self.device) for image in images])
        levels = self.model.get_image_embeddings(pixels)
        return [[level[j : j + 1] for level in levels] for j in range(len(images))]

    def _logit_crops(self, request: SegmentRequest, embeddings: list[Any]) -> list[Any]:
        """Per box, the full-resolution mask logits cut to its region: (y1-y0, x1-x0) float32 device tensors."""
        import torch

        height, width = request.image.shape[:2]
        boxes = torch.from_numpy(prompt_boxes(request.boxes, height, width, self.input_size)).to(self.device)
        crops: list[Any] = []
        for start in range(0, len(request), self.box_batch):
            chunk = boxes[start : start + self.box_batch]
            out = self.model(image_embeddings=embeddings, input_boxes=chunk[None], multimask_output=False)
            low = out.pred_masks[0, :, 0].float()  # (n, s/4, s/4)
            for j in range(low.shape[0]):
                crops.append(upsample_crop(low[j], (height, width), request.region_of(start + j)))
        return crops

    def segment_logits(self, request: SegmentRequest) -> list[np.ndarray]:
        """Per box, the mask logits at full image resolution cropped to its region: (y1-y0, x1-x0) float32."""
        from teachers.transfer import to_host

        if len(request) == 0:
            return []
        with self._context():
            crops = self._logit_crops(request, self._embeddings([request.image])[0])
        return to_host(crops)

    def _device_masks(self, requests: Sequence[SegmentRequest]) -> list[list[Any]]:
        """Per request, per box, its mask over its region as a bool tensor on the segmenter's device.

        The image encoder runs on up to ``batch`` frames at once (frames without boxes are
        skipped), then each frame's boxes are prompted as in :meth:`segment`.
        """
        out: list[list[Any]] = [[] for _ in requests]
        todo = [i for i, request in enumerate(requests) if len(request)]
        for start in range(0, len(todo), self.batch):
            chunk = todo[start : start + self.batch]
            with self._context():
                embeddings = self._embeddings([requests[i].image for i in chunk])
                for i, frame_embeddings in zip(chunk, embeddings):
                    out[i] = [logits > 0 for logits in self._logit_crops(requests[i], frame_embeddings)]
        return out

    def _segment_many(self, requests: list[SegmentRequest]) -> list[MaskSet]:
        """:meth:`segment` of each request, with the image encoder batched over up to ``batch`` frames."""
        return [MaskSet.empty_flags(_masks_to_host(masks)) for masks in self._device_masks(requests)]

    def _segment_many_on_device(self, requests: list[SegmentRequest]) -> list[MaskSet]:
        """:meth:`_segment_many` with the masks left on the device (bool tensors)."""
        return [MaskSet.empty_flags(masks) for masks in self._device_masks(requests)]

    def _segment(self, request: SegmentRequest) -> MaskSet:
        return self._segment_many([request])[0]


def _masks_to_host(masks: list[Any]) -> list[np.ndarray]:
    """Bool device tensors -> host arrays, in one copy: flattened, concatenated, copied, split."""
    if not masks:
        return []
    import torch

    from teachers.transfer import to_host

    (flat,) = to_host([torch.cat([m.reshape(-1) for m in masks])])
    sizes = np.cumsum([m.numel() for m in masks])[:-1]
    return [part.reshape(tuple(m.shape)) for part, m in zip(np.split(flat, sizes), masks)]


class Sam2Segmenter(_PromptSegmenter):
    name = "sam2"
    description = "SAM 2.1 (transformers Sam2Model), one batched box prompt per frame"
    model_class = "Sam2Model"
    options = _prompt_options("facebook/sam2.1-hiera-tiny")


class EdgeTamSegmenter(_PromptSegmenter):
    name = "edgetam"
    description = "EdgeTAM (transformers EdgeTamModel, RepViT-M1 encoder), one batched box prompt per frame"
    model_class = "EdgeTamModel"
    options = _prompt_options("yonigozlan/EdgeTAM-hf")

    def _load(self, model_dir: Path) -> Any:
        from transformers import EdgeTamModel

        from teachers.segment.repvit_model import edgetam_config

        try:
            raw = json.loads((model_dir / "config.json").read_text())
        except (OSError, ValueError) as exc:
            raise ConfigError(f"teacher '{self.name}': cannot read {model_dir / 'config.json'}: {exc}") from None
        return load_pretrained(EdgeTamModel, model_dir, self.name, config=edgetam_config(raw))
