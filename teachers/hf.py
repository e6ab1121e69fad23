"""Loading transformers models offline: a local model directory, or a hub id already cached."""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any

from teachers.errors import ConfigError

_HUB_ID = re.compile(r"^[A-Za-z0-9][\w.-]*/[\w.-]+$")
_FALSE = ("0", "false", "no", "off")


def hub_offline() -> bool:
    """True unless ``HF_HUB_OFFLINE`` is explicitly set to a false value."""
    return os.environ.get("HF_HUB_OFFLINE", "1").strip().lower() not in _FALSE


def resolve_model_dir(model: str, owner: str) -> Path:
    """The local directory holding ``model``: the directory itself, or a hub id's cached snapshot.

    Raises ConfigError when ``model`` is neither an existing directory nor (offline) a hub id
    present in the local Hugging Face cache.
    """
    path = Path(model).expanduser()
    if path.is_dir():
        if not (path / "config.json").is_file():
            raise ConfigError(
                f"teacher '{owner}': model directory {path} has no config.json "
                "(expected a transformers model folder: config.json and *.safetensors)"
            )
        return path
    if path.exists():
        raise ConfigError(
            f"teacher '{owner}': model {path} is a file, expected a transformers model folder "
            "(config.json and *.safetensors); pass the folder that holds it"
        )
    if not _HUB_ID.match(model):
        raise ConfigError(f"teacher '{owner}': model directory {path} does not exist")
    from huggingface_hub import snapshot_download

    offline = hub_offline()
    try:
        return Path(snapshot_download(model, local_files_only=offline, allow_patterns=["*.json", "*.safetensors"]))
    except (OSError, ValueError):
        why = (
            "it is not in the local Hugging Face cache and HF_HUB_OFFLINE is on (the default); download it "
            f"first (e.g. `hf download {model}`) or pass model=/path/to/model_dir"
            if offline
            else "it could not be fetched from the hub"
        )
        raise ConfigError(f"teacher '{owner}': model {model!r} is not an existing directory, and {why}") from None


def _one_line(exc: BaseException) -> str:
    """An exception's message as one line; torch's advice to load with ``weights_only=False``
    (which would run code from the file) replaced by what it means."""
    text = " ".join(str(exc).split()) or type(exc).__name__
    if "weights_only" in text or "Weights only load failed" in text:
        return "a weights file is not a state dict of tensors; labelgen loads weights only"
    return text if len(text) <= 300 else text[:297] + "..."


def load_pretrained(loader: Any, model_dir: Path, owner: str, **kwargs: Any) -> Any:
    """``loader.from_pretrained(model_dir)`` offline, in float32 (autocast does half precision).

    A directory that cannot be loaded, or whose weights leave parameters of the model missing or
    of another shape, is a ConfigError: random weights must never pass for a teacher.
    """
    import torch

    try:
        model, info = loader.from_pretrained(
            str(model_dir), local_files_only=True, dtype=torch.float32, output_loading_info=True, **kwargs
        )
    except (OSError, ValueError, RuntimeError) as exc:
        raise ConfigError(f"teacher '{owner}': cannot load a model from {model_dir}: {_one_line(exc)}") from None
    missing = [key for key in info["missing_keys"] if not key.endswith("num_batches_tracked")]
    mismatched = list(info["mismatched_keys"])
    if missing or mismatched:
        raise ConfigError(
            f"teacher '{owner}': the weights in {model_dir} do not fit the model: "
            f"{len(missing)} missing (e.g. {missing[:3]}), {len(mismatched)} of another shape (e.g. {mismatched[:3]})"
        )
    return model
