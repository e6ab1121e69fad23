"""Reference shards of the bundled samples, for tests that must not change what is written.

``label_samples(folder)`` labels the bundled samples with both profiles (stand-in teachers, so
that they run anywhere in seconds); ``contents(path)`` is what a shard holds, as arrays: every
dataset, and the root attributes that do not depend on where or when it was written (``source``
and ``input_fingerprint`` name this machine's paths and file times). tests/data/golden/ holds the
contents of the shards this labelgen writes today; regenerate them only for an intended change:

    .venv/bin/python tests/labelgen/golden.py    # rewrites tests/data/golden/*.npz and their SHA256SUMS lines
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

import h5py
import numpy as np

REPO = Path(__file__).resolve().parents[2]
GOLDEN = REPO / "tests" / "data" / "golden"
MOT17_MINI = REPO / "tests" / "data" / "MOT17-mini"
#: Root attributes that name this machine (paths, file times) or this build.
MACHINE_ATTRS = ("source", "input_fingerprint", "labelgen_version")


def label_samples(folder: Path) -> dict[str, Path]:
    """name -> shard: MOT17-mini with the default profile's default stand-ins; the synthetic demo with
    the default profile (exact depth, ellipse masks, depth maps) and the deptr-mot profile (vda-random,
    the exact masks, loss-ready and raw features at the native input)."""
    import torch

    from labelgen.pipeline import DefaultProfile, DeptrMotProfile, RunConfig, run_dataset
    from labelgen.synthetic import make_demo_sequence

    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # one summation order for the network's float sums
    try:
        demo = make_demo_sequence(folder / "demo", num_frames=10, width=160, height=120, num_people=6, seed=3).parent
        runs = {
            "mot17-default": (MOT17_MINI, RunConfig()),
            "demo-default": (demo, RunConfig(depth="file", segmenter="ellipse", save_depth=True, profile=DefaultProfile(window=4, stride=2))),
            "demo-deptr": (demo, RunConfig(depth="vda-random:input_size=112", segmenter="file", profile=DeptrMotProfile(trainer_inputs=("native",), feature_format="both"))),
        }
        out = {}
        for name, (root, config) in runs.items():
            summary = run_dataset(root, folder / name, config, progress=False, keep_going=False, force=True)
            (result,) = summary.results
            out[name] = result.path
        return out
    finally:
        torch.set_num_threads(threads)


def contents(path: Path) -> dict[str, np.ndarray]:
    """Every dataset (``data/<path>``, its attributes as ``attr/<path>/<key>``) and the root
    attributes but :data:`MACHINE_ATTRS` (``root/<key>``), as arrays."""
    out: dict[str, np.ndarray] = {}

    def value(raw: object) -> np.ndarray:
        if isinstance(raw, bytes):
            raw = raw.decode()
        if isinstance(raw, str):
            return np.frombuffer(raw.encode(), np.uint8)
        return np.asarray(raw)

    def visit(name: str, obj: object) -> None:
        if isinstance(obj, h5py.Dataset):
            data = obj[()]
            out[f"data/{name}"] = np.frombuffer(b"".join(data), np.uint8) if data.dtype.kind in "SO" else data
        for key in obj.attrs:  # type: ignore[attr-defined]
            out[f"attr/{name}/{key}"] = value(obj.attrs[key])  # type: ignore[attr-defined]

    with h5py.File(path, "r") as f:
        f.visititems(visit)
        for key in f.attrs:
            if key not in MACHINE_ATTRS:
                out[f"root/{key}"] = value(f.attrs[key])
    return out


def write(folder: Path) -> None:
    GOLDEN.mkdir(parents=True, exist_ok=True)
    sums = REPO / "tests" / "data" / "SHA256SUMS"
    lines = [line for line in sums.read_text().splitlines() if not line.split("  ")[-1].startswith("golden/")]
    for name, path in label_samples(folder).items():
        target = GOLDEN / f"{name}.npz"
        np.savez_compressed(target, **contents(path))
        lines.append(f"{hashlib.sha256(target.read_bytes()).hexdigest()}  golden/{target.name}")
        print(f"wrote {target.relative_to(REPO)}: {len(contents(path))} arrays")
    sums.write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    import tempfile

    sys.path.insert(0, str(REPO))
    with tempfile.TemporaryDirectory() as tmp:
        write(Path(tmp))
    print(json.dumps({"golden": str(GOLDEN.relative_to(REPO))}))
