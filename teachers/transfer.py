"""Host <-> device copies for the teachers: pinned memory and non-blocking copies on CUDA.

On CUDA, :func:`to_device` stages a host array in pinned (page-locked) memory and copies it with
``non_blocking=True``, so the copy is one DMA transfer queued on the current stream;
:func:`to_host` queues every device -> host copy of a batch of tensors into pinned buffers at once
and waits only once, at the end, for all of them. Pinned buffers come from torch's caching host
allocator: a buffer goes back to the cache only when the returned array (which views it) is freed,
so repeated windows reuse the same pinned memory without ever overwriting an array still in use.

Elsewhere (CPU tensors) both are plain conversions: a CPU tensor's array shares its memory, with
no copy. Everything here runs the same way on CPU tensors, which is what the tests exercise.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Mapping, Sequence

import numpy as np

if TYPE_CHECKING:
    import torch


def is_cuda(device: "torch.device | str") -> bool:
    import torch

    return torch.device(device).type == "cuda"


def to_device(array: np.ndarray, device: "torch.device | str") -> "torch.Tensor":
    """A host array as a tensor on ``device`` (pinned staging and a non-blocking copy on CUDA).

    The copy is ordered on the current CUDA stream: kernels queued after it see the data; the
    staging buffer stays alive (torch records the stream) until the copy is done.
    """
    import torch

    array = np.ascontiguousarray(array)
    if is_cuda(device):
        staging = torch.empty(array.shape, dtype=_torch_dtype(array.dtype), pin_memory=True)
        np.copyto(staging.numpy(), array)  # one copy, into pinned memory (also of read-only views)
        return staging.to(device, non_blocking=True)
    if not array.flags.writeable:  # e.g. the engine's frames: a tensor may be written to
        array = array.copy()
    return torch.from_numpy(array).to(device)


def host_arrays(values: Sequence[Any]) -> list[np.ndarray]:
    """``values`` (tensors on any device, or host arrays) as host arrays: the tensors copied in one
    :func:`to_host` (one wait), the rest as they are (``np.asarray``)."""
    from teachers.checks import is_tensor

    tensors = [i for i, value in enumerate(values) if is_tensor(value)]
    out = [value if i in tensors else np.asarray(value) for i, value in enumerate(values)]
    if tensors:
        for i, array in zip(tensors, to_host([values[i] for i in tensors])):
            out[i] = array
    return out


def _torch_dtype(dtype: np.dtype) -> "torch.dtype":
    import torch

    return torch.from_numpy(np.empty(0, dtype)).dtype


def to_host(
    tensors: "Sequence[torch.Tensor] | Mapping[str, torch.Tensor]", dtype: "torch.dtype | None" = None
) -> Any:
    """Device tensors -> host numpy arrays (a list, or a dict with the same keys).

    ``dtype`` converts on the device first (e.g. float16 features: half the bytes to copy). On
    CUDA all copies go into pinned buffers with ``non_blocking=True`` and one synchronisation of
    the current stream follows, so the arrays are complete when this returns.
    """
    import torch

    keys = list(tensors) if isinstance(tensors, Mapping) else None
    values = [tensors[k] for k in keys] if keys is not None else list(tensors)
    if dtype is not None:
        values = [t.to(dtype) for t in values]
    cuda = [t for t in values if t.device.type == "cuda"]
    if cuda:
        out = []
        for t in values:
            if t.device.type != "cuda":
                out.append(t.detach().cpu())
                continue
            buffer = torch.empty(t.shape, dtype=t.dtype, pin_memory=True)
            buffer.copy_(t.detach(), non_blocking=True)
            out.append(buffer)
        for device in {t.device for t in cuda}:
            torch.cuda.current_stream(device).synchronize()
    else:
        out = [t.detach().cpu() for t in values]
    arrays = [t.numpy() for t in out]
    return dict(zip(keys, arrays)) if keys is not None else arrays
