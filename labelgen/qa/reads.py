"""What the QA reads of a shard beyond its instance and frame tables: the ``teachers`` attribute,
the per-clip targets (deptr-mot) and a bounded sample of feature maps."""

from __future__ import annotations

import json

import numpy as np

from labelgen.qa.stats import json_float
from labelgen.shard.reader import Shard, decode_feature


def teacher_roles(shard: Shard) -> dict[str, dict]:
    """role -> {name, stand_in, options} from the ``teachers`` attribute ({} when absent or malformed)."""
    raw = shard.attrs.get("teachers")
    if isinstance(raw, str):  # a JSON string that did not parse as a dict
        try:
            raw = json.loads(raw)
        except ValueError:
            raw = {}
    if not isinstance(raw, dict):
        return {}
    out = {}
    for role, t in raw.items():
        if isinstance(t, dict):
            out[str(role)] = {"name": str(t.get("name", "?")), "stand_in": bool(t.get("stand_in", False)),
                              "options": t.get("options", {}) if isinstance(t.get("options"), dict) else {}}
    return out


def clip_spread(shard: Shard, n: int, span: float) -> np.ndarray:
    """(N,) max - min of each instance's clip targets at the first trainer input, in units of
    the normalisation range; NaN for instances in fewer than 2 clips or with an empty mask."""
    out = np.full(n, np.nan)
    names = shard.trainer_inputs
    if not names or not np.isfinite(span):
        return out
    trainer = shard.trainer(names[0])
    targets = trainer.targets
    area = np.asarray(trainer.mask_area)
    instance = np.asarray(targets["instance"], np.int64)
    value = np.asarray(targets["depth"], np.float64)
    keep = (area[instance] > 0) & np.isfinite(value)
    instance, value = instance[keep], value[keep]
    if instance.size == 0:
        return out
    order = np.argsort(instance, kind="stable")
    instance, value = instance[order], value[order]
    starts = np.flatnonzero(np.concatenate([[True], instance[1:] != instance[:-1]]))
    counts = np.diff(np.concatenate([starts, [instance.size]]))
    spread = (np.maximum.reduceat(value, starts) - np.minimum.reduceat(value, starts)) / span
    ids = instance[starts]
    several = counts >= 2
    out[ids[several]] = spread[several]
    return out


def feature_stats(shard: Shard, num_frames: int, sample: int) -> list[dict]:
    """Per stored layer: mean per-cell L2 norm (over channels) and NaN/Inf counts over up to
    ``sample`` evenly spaced frames."""
    layers: list[tuple[str, str]] = [(f"features/{name}", name) for name in shard.feature_names]
    for inp in shard.trainer_inputs:
        group = f"trainer/{inp}"
        for kind in ("aligned", "features"):
            if f"{group}/{kind}" in shard.h5:
                layers += [(f"{group}/{kind}/{name}", f"{inp} {kind} {name}") for name in shard.h5[f"{group}/{kind}"].keys()]
    if not layers or num_frames == 0 or sample <= 0:
        return []
    rows = np.unique(np.linspace(0, num_frames - 1, min(sample, num_frames)).round().astype(int))
    out = []
    for dataset, label in layers:
        norms, nan, inf = [], 0, 0
        shape = tuple(shard.h5[dataset].shape)
        dtype = str(shard.h5[dataset].attrs.get("encoding", shard.h5[dataset].dtype))
        for row in rows:
            if row >= shape[0]:
                continue
            x = decode_feature(shard.h5, dataset, int(row))  # float32 whatever the stored encoding
            nan += int(np.count_nonzero(np.isnan(x)))
            inf += int(np.count_nonzero(np.isinf(x)))
            x = np.where(np.isfinite(x), x, 0.0).reshape(x.shape[0], -1) if x.ndim >= 2 else np.where(np.isfinite(x), x, 0.0)[None]
            norms.append(float(np.sqrt((x.astype(np.float64) ** 2).sum(axis=0)).mean()))
        out.append({
            "layer": label, "shape": list(shape), "dtype": dtype, "frames_read": len(norms),
            "norm_mean": json_float(np.mean(norms)) if norms else None, "norm_min": json_float(np.min(norms)) if norms else None,
            "norm_max": json_float(np.max(norms)) if norms else None, "nan": nan, "inf": inf,
        })
    return out
