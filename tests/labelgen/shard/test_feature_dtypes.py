"""Feature encodings (``--feature-dtype float16|float32|bfloat16|int8``, schemas/shard_v2.md
"Feature encodings"): the writer stores them, every reader decodes them to float32 through
``labelgen.shard.reader.decode_feature``, and validate checks the int8 scales.

The maps are the DepTR-MOT parity vectors' VDA-S layer_2..layer_4 (recipe weights,
tests/data/parity/deptr/expected.npz), the most realistic statistics the suite has.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch
from click.testing import CliRunner

import deptr_fixture

from labelgen.alignment import loss_ready_for_input
from labelgen.cli import main
from labelgen.dataset import ShardWindowDataset
from labelgen.errors import ShardError
from labelgen.integrations.deptr import DeptrClipDataset
from labelgen.labels import QUANTILES, InstanceLabels
from labelgen.mot.boxes import Boxes
from labelgen.shard.encoding import bfloat16_to_float32
from labelgen.shard.reader import decode_feature, open_shard
from labelgen.shard.validate import deep_errors, validate_shard
from labelgen.shard.encoding import FEATURE_DTYPES, TOKEN_STEP, bfloat16_bits, int8_quantise
from labelgen.shard.writer import ShardWriter
from teachers.base import DepthKind

LAYERS = deptr_fixture.FEATURES  # layer_2, layer_3, layer_4
STRIDES = {"layer_2": 7.0, "layer_3": 14.0, "layer_4": 28.0}
NATIVE_HW = (270, 480)
MIN_COSINE = 0.999  # the bound for int8 (the alignment loss is a cosine)


@pytest.fixture(scope="module")
def parity_maps() -> dict[str, np.ndarray]:
    """layer_2..layer_4 (4, C, h, w) float32 of the parity clip 1 (VDA-S, recipe weights)."""
    expected = deptr_fixture.expected()
    return {name: expected[f"clip1_{name}"].astype(np.float32) for name in LAYERS}


@pytest.fixture(scope="module")
def aligned_maps(parity_maps) -> dict[str, np.ndarray]:
    """The loss-ready maps of the parity maps at the native input."""
    return {name: loss_ready_for_input(name, torch.from_numpy(maps), NATIVE_HW).numpy() for name, maps in parity_maps.items()}


def token_cosine(decoded: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Cosine over channels at every spatial position of (..., C, h, w) maps."""
    a = decoded.astype(np.float64)
    b = reference.astype(np.float64)
    dot = (a * b).sum(-3)
    return dot / np.maximum(np.linalg.norm(a, axis=-3) * np.linalg.norm(b, axis=-3), 1e-30)


def assert_within_encoding(dtype: str, decoded: np.ndarray, reference: np.ndarray) -> None:
    """``decoded`` (float32) is ``reference`` within the documented error of ``dtype``."""
    assert decoded.dtype == np.float32 and decoded.shape == reference.shape
    if dtype == "float32":
        np.testing.assert_array_equal(decoded, reference)
    elif dtype == "float16":
        np.testing.assert_array_equal(decoded, reference.astype(np.float16).astype(np.float32))
    elif dtype == "bfloat16":
        assert np.all(np.abs(decoded - reference) <= 2.0**-8 * np.abs(reference))
    elif dtype == "int8-token":
        frames = reference.reshape(-1, *reference.shape[-3:])
        # the documented bound, from the documented scale (channel RMS) and step (float16), per frame
        bound = []
        for frame in frames:
            rms = np.sqrt(np.mean(frame.astype(np.float64) ** 2, axis=(1, 2)))
            scale = np.where(rms > 0, rms, 1)
            y = frame / scale[:, None, None]
            step = np.maximum(TOKEN_STEP * np.sqrt(np.mean(y**2, axis=0)), np.abs(y).max(axis=0) / 127)
            bound.append(scale[:, None, None] * step[None] / 2 * (1 + 2.0**-10) + 1e-7 * np.abs(frame))
        assert np.all(np.abs(decoded - reference) <= np.stack(bound).reshape(reference.shape))
        assert token_cosine(decoded, reference).min() >= MIN_COSINE
    else:
        frames = reference.reshape(-1, *reference.shape[-3:])
        scale = np.abs(frames).reshape(*frames.shape[:2], -1).max(-1) / 127  # (frames, C)
        bound = (scale / 2 * (1 + 2.0**-12)).reshape(*reference.shape[:-2], 1, 1)  # + float32 rounding
        assert np.all(np.abs(decoded - reference) <= bound)
        assert token_cosine(decoded, reference).min() >= MIN_COSINE


# ---------------------------------------------------------------------------- the encodings


def test_bfloat16_rounds_to_nearest_even_as_torch_does():
    one = np.float32(1)
    halfway_down = one + np.float32(2.0**-8)  # halfway between 1 and 1 + 2^-7: to the even one, 1
    halfway_up = one + np.float32(3 * 2.0**-8)  # halfway between 1 + 2^-7 and 1 + 2^-6: to 1 + 2^-6
    above_half = one + np.float32(2.0**-8 + 2.0**-20)  # past halfway: up, where truncation gives 1
    x = np.array([halfway_down, halfway_up, above_half, -above_half, 0.0, -0.0, np.inf, -np.inf,
                  np.finfo(np.float32).max, 1e-40, 3.14159], np.float32)
    got = bfloat16_to_float32(bfloat16_bits(x))
    assert got[:4].tolist() == [1.0, 1 + 2.0**-6, 1 + 2.0**-7, -(1 + 2.0**-7)]
    assert np.signbit(got[5]) and got[6] == np.inf and got[7] == -np.inf and got[8] == np.inf
    rng = np.random.default_rng(0)
    values = np.concatenate([x, rng.standard_normal(100_000).astype(np.float32) * 10.0 ** rng.uniform(-30, 30, 100_000)])
    values = values.astype(np.float32)
    want = torch.from_numpy(values).to(torch.bfloat16).view(torch.int16).numpy().view(np.uint16)
    np.testing.assert_array_equal(bfloat16_bits(values), want)
    nan = bfloat16_to_float32(bfloat16_bits(np.array([np.nan, -np.nan, np.float32(np.nan) * -1], np.float32)))
    assert np.all(np.isnan(nan))


def test_int8_is_symmetric_per_channel_with_scale_one_for_an_empty_channel():
    rng = np.random.default_rng(1)
    x = rng.standard_normal((3, 5, 7)).astype(np.float32) * np.array([1.0, 0.0, 1e-3], np.float32)[:, None, None]
    x[0, 0, 0] = -4.0  # the peak of channel 0 is negative: -4 -> -127
    q, scale = int8_quantise(x)
    assert q.dtype == np.int8 and q.shape == x.shape and scale.dtype == np.float32 and scale.shape == (3,)
    assert scale[0] == np.float32(4.0 / 127) and scale[1] == 1.0 and q[0, 0, 0] == -127
    assert np.all(q[1] == 0) and q.min() >= -127
    assert np.all(np.abs(q * scale[:, None, None] - x) <= scale[:, None, None] / 2 * (1 + 1e-6))
    with pytest.raises(ValueError, match="non-finite"):
        int8_quantise(np.where(np.arange(4) == 2, np.nan, 1.0).reshape(1, 2, 2).astype(np.float32))


def test_the_cli_offers_every_feature_dtype():
    run = main.commands["run"]
    option = next(p for p in run.params if p.name == "feature_dtype")
    assert tuple(option.type.choices) == FEATURE_DTYPES and option.default == "float16"


# ---------------------------------------------------------------------------- writer -> readers


def _boxes_labels() -> tuple[Boxes, InstanceLabels]:
    boxes = Boxes(np.array([1], np.int32), np.array([[10, 20, 30, 40]], np.float32), np.array([1], np.int32),
                  np.array([1.0], np.float32), np.array([False]))
    labels = InstanceLabels(np.array([2.0], np.float32), np.array([2.0], np.float32), np.array([50], np.int32),
                            np.full((1, QUANTILES), 2.0, np.float32), np.zeros(1, np.uint8))
    return boxes, labels


def write_shard(path: Path, dtype: str, maps: dict[str, np.ndarray], aligned: dict[str, np.ndarray]) -> Path:
    """A deptr-mot shard of 4 frames (one box each, clips of 2 frames 1 apart) written by
    ShardWriter in ``dtype``: ``maps`` as default-profile features/ and as trainer/native/features,
    ``aligned`` as trainer/native/aligned."""
    frames = next(iter(maps.values())).shape[0]
    rows = np.arange(frames - 1)[:, None] + np.arange(2)[None]
    with ShardWriter(path, num_frames=frames, feature_dtype=dtype) as writer:
        writer.set_clips(rows)
        trainer = writer.trainer_input("native", NATIVE_HW)
        for row in range(frames):
            boxes, labels = _boxes_labels()
            trainer.add_mask_area(row, np.array([50], np.int32))
            for name in LAYERS:
                trainer.add_feature(row, name, maps[name][row], STRIDES[name])
                trainer.add_aligned(row, name, aligned[name][row], int(STRIDES[name] * 8 / 7), maps[name].shape[1])
            writer.add_frame(row + 1, f"img1/{row + 1:06d}.png", boxes, labels,
                             features={name: (maps[name][row], STRIDES[name]) for name in LAYERS})
        for clip, (first, second) in enumerate(rows):
            trainer.add_targets(clip, 0, int(first), np.array([2.0], np.float32))
            trainer.add_targets(clip, 1, int(second), np.array([2.0], np.float32))
        attrs = {"sequence": "FEATURES", "image_size": np.array([NATIVE_HW[1], NATIVE_HW[0]], np.int64),
                 "profile": "deptr-mot", "clip_length": 2, "clip_interval": 1, "trainer_inputs": ["native"],
                 "feature_format": "both", "window": 2, "stride": 1}
        writer.finish(attrs, DepthKind.RELATIVE_DISPARITY, (0.0, 1.0))
    return path


@pytest.mark.parametrize("dtype", FEATURE_DTYPES)
def test_each_dtype_round_trips_through_the_writer_and_every_reader(dtype, parity_maps, aligned_maps, tmp_path):
    path = write_shard(tmp_path / f"{dtype}.h5", dtype, parity_maps, aligned_maps)
    frames = parity_maps["layer_2"].shape[0]
    with open_shard(path) as shard:
        trainer = shard.trainer("native")
        for name in LAYERS:
            decoded = np.stack([shard.features(name, row) for row in range(frames)])
            assert_within_encoding(dtype, decoded, parity_maps[name])
            raw = np.stack([trainer.feature(name, row, kind="features") for row in range(frames)])
            np.testing.assert_array_equal(raw, decoded)
            ready = np.stack([trainer.feature(name, row) for row in range(frames)])
            assert_within_encoding(dtype, ready, aligned_maps[name])
            # the frame selections decode_feature takes: rows, a slice, a sub-window
            np.testing.assert_array_equal(decode_feature(shard.h5, f"features/{name}", slice(1, 3)), decoded[1:3])
            np.testing.assert_array_equal(decode_feature(shard.h5, f"features/{name}", [0, 2]), decoded[[0, 2]])
            np.testing.assert_array_equal(decode_feature(shard.h5, f"features/{name}", (2, 0, slice(1, 4))), decoded[2, 0, 1:4])
            np.testing.assert_array_equal(decode_feature(shard.h5, f"features/{name}", (slice(0, 2), 3)), decoded[0:2, 3])
            np.testing.assert_array_equal(decode_feature(shard.h5, f"features/{name}"), decoded)
    windows = ShardWindowDataset(path, window=1, stride=1, features=LAYERS)
    assert len(windows) == frames
    for row in range(frames):
        sample = windows[row]["frames"][0]
        for name in LAYERS:
            tensor = sample["features"][name]
            assert tensor.dtype == torch.float32
            assert_within_encoding(dtype, tensor.numpy(), parity_maps[name][row])
    windows.close()
    for kind, reference in (("raw", parity_maps), ("aligned", aligned_maps)):
        clips = DeptrClipDataset(path, trainer_input="native", images=False, features=kind)
        for index in range(len(clips)):
            sample = clips[index]
            for name in LAYERS:
                tensor = sample["features"][name]
                assert tensor.dtype == torch.float32
                assert_within_encoding(dtype, tensor.numpy(), reference[name][sample["frame_rows"]])


@pytest.mark.parametrize("dtype", FEATURE_DTYPES)
def test_the_stored_layout_of_each_dtype(dtype, parity_maps, aligned_maps, tmp_path):
    path = write_shard(tmp_path / f"{dtype}.h5", dtype, parity_maps, aligned_maps)
    stored = {"float16": np.float16, "float32": np.float32, "bfloat16": np.uint16, "int8": np.int8, "int8-token": np.int8}[dtype]
    with h5py.File(path) as f:
        for group in ("features", "trainer/native/features", "trainer/native/aligned"):
            for name in LAYERS:
                ds = f[f"{group}/{name}"]
                assert ds.dtype == stored and ds.attrs["encoding"] == dtype and ds.fletcher32
                assert ds.chunks == (1, *ds.shape[1:])
                if dtype == "int8-token":
                    scale, step = f[ds.attrs["scale"]], f[ds.attrs["step"]]
                    assert ds.attrs["step"] == f"/{group}_step/{name}" and ds.attrs["scale"] == f"/{group}_scale/{name}"
                    assert step.dtype == np.float16 and step.shape == (ds.shape[0], *ds.shape[2:]) and step.fletcher32
                    assert step.chunks == (1, *ds.shape[2:]) and scale.shape == ds.shape[:2]
                    # what schemas/shard_v2.md tells a plain h5py user to do
                    plain = (ds[1].astype(np.float32) * scale[1][:, None, None]) * step[1].astype(np.float32)[None]
                    np.testing.assert_array_equal(plain, decode_feature(f, f"{group}/{name}", 1))
                elif dtype == "int8":
                    scale = f[ds.attrs["scale"]]
                    assert ds.attrs["scale"] == f"/{group}_scale/{name}"
                    assert scale.dtype == np.float32 and scale.shape == ds.shape[:2] and scale.fletcher32
                    assert scale.chunks == (1, ds.shape[1])
                    # what schemas/shard_v2.md tells a plain h5py user to do
                    plain = ds[1].astype(np.float32) * scale[1][:, None, None]
                    np.testing.assert_array_equal(plain, decode_feature(f, f"{group}/{name}", 1))
                else:
                    assert "scale" not in ds.attrs
        has_scales = {g for g in ("features_scale", "trainer/native/features_scale", "trainer/native/aligned_scale") if g in f}
        assert has_scales == (set() if not dtype.startswith("int8") else {"features_scale", "trainer/native/features_scale",
                                                                          "trainer/native/aligned_scale"})
        has_steps = {g for g in ("features_step", "trainer/native/features_step", "trainer/native/aligned_step") if g in f}
        assert has_steps == (set() if dtype != "int8-token" else {"features_step", "trainer/native/features_step",
                                                                  "trainer/native/aligned_step"})
    with open_shard(path) as shard:
        assert shard.feature_names == list(LAYERS)
        assert shard.trainer("native").feature_names("aligned") == list(LAYERS)


def test_plain_h5py_reads_the_default_float16_as_before(parity_maps, aligned_maps, tmp_path):
    path = write_shard(tmp_path / "default.h5", "float16", parity_maps, aligned_maps)
    with h5py.File(path) as f:
        ds = f["features/layer_2"]
        assert ds.dtype == np.float16 and "features_scale" not in f
        np.testing.assert_array_equal(ds[0], parity_maps["layer_2"][0].astype(np.float16))
        del ds
    with h5py.File(path, "r+") as f:  # a shard written before the encoding attribute existed
        for name in LAYERS:
            del f[f"features/{name}"].attrs["encoding"]
    with open_shard(path) as shard:
        out = shard.features("layer_2", 0)
    assert out.dtype == np.float32
    np.testing.assert_array_equal(out, parity_maps["layer_2"][0].astype(np.float16).astype(np.float32))


def test_int8_refuses_non_finite_teacher_output(parity_maps, aligned_maps, tmp_path):
    bad = dict(parity_maps, layer_3=parity_maps["layer_3"].copy())
    bad["layer_3"][2, 0, 0, 0] = np.nan
    with pytest.raises(ValueError, match=r"features/layer_3 of frame row 2: 1 non-finite values: int8 cannot store them"):
        write_shard(tmp_path / "nan.h5", "int8", bad, aligned_maps)
    assert list(tmp_path.iterdir()) == []


# ---------------------------------------------------------------------------- end to end


@pytest.fixture(scope="module")
def parity_root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("feature_dtypes")
    deptr_fixture.parity_sequence(root)
    return root


def _run(root: Path, out: Path, depth: str, *extra: str) -> None:
    args = ["run", str(root), "--out", str(out), "--depth", depth, "--segmenter", "file:format=npz", *extra]
    result = CliRunner().invoke(main, args, catch_exceptions=False)
    assert result.exit_code == 0, result.output


@pytest.fixture(scope="module")
def int8_deptr_shard(parity_root, vda_checkpoint, tmp_path_factory) -> Path:
    """The parity video labelled by ``labelgen run --profile deptr-mot --feature-dtype int8``."""
    out = tmp_path_factory.mktemp("int8_deptr")
    _run(parity_root, out, f"vda:checkpoint={vda_checkpoint}", "--profile", "deptr-mot", "--trainer-input", "native",
         "--feature-format", "both", "--feature-dtype", "int8")
    return out / f"{deptr_fixture.NAME}.h5"


def test_cli_int8_deptr_mot_matches_the_float32_shard(int8_deptr_shard, deptr_parity_shard, parity_maps):
    assert validate_shard(int8_deptr_shard, deep=True) == []
    with open_shard(int8_deptr_shard) as lean, open_shard(deptr_parity_shard) as full:
        assert lean.attrs["config_hash"] != full.attrs["config_hash"]
        assert lean.h5["trainer/native/aligned/layer_2"].dtype == np.int8
        for kind in ("features", "aligned"):
            for name in LAYERS:
                reference = np.stack([full.trainer("native").feature(name, r, kind) for r in range(full.num_frames)])
                decoded = np.stack([lean.trainer("native").feature(name, r, kind) for r in range(lean.num_frames)])
                assert_within_encoding("int8", decoded, reference)
    # through the trainer's Dataset, against the authors' own float32 maps (clip 1)
    sample = DeptrClipDataset(int8_deptr_shard, trainer_input="native", images=False, features="raw")[0]
    for name in LAYERS:
        assert token_cosine(sample["features"][name].numpy(), parity_maps[name]).min() >= MIN_COSINE


def test_cli_int8_token_deptr_mot_keeps_the_alignment_loss(parity_root, vda_checkpoint, deptr_parity_shard, tmp_path):
    """labelgen run --profile deptr-mot --feature-dtype int8-token --feature-compression gzip: a valid
    shard, about a third of the float32 shard's loss-ready bytes over 4 (float16 would be half), and the
    trainer's alignment loss against detector maps close to the teacher within 1e-3 relative."""
    from labelgen.alignment import cosine_alignment_loss, resample_channels

    _run(parity_root, tmp_path, f"vda:checkpoint={vda_checkpoint}", "--profile", "deptr-mot", "--trainer-input",
         "native", "--feature-format", "loss-ready", "--feature-dtype", "int8-token", "--feature-compression", "gzip")
    path = tmp_path / f"{deptr_fixture.NAME}.h5"
    assert validate_shard(path, deep=True) == []
    rng = np.random.default_rng(0)
    with open_shard(path) as lean, open_shard(deptr_parity_shard) as full:
        stored = sum(lean.h5[g][n].id.get_storage_size() for g in ("trainer/native/aligned", "trainer/native/aligned_scale",
                                                                  "trainer/native/aligned_step") for n in LAYERS)
        float16 = sum(full.h5[f"trainer/native/aligned/{n}"].size * 2 for n in LAYERS)
        assert stored < 0.45 * float16, stored / float16  # small maps here (270x480): the scales weigh more
        teacher = [torch.from_numpy(np.stack([full.trainer("native").feature(n, r) for r in range(full.num_frames)]))
                   for n in LAYERS]
        decoded = [torch.from_numpy(np.stack([lean.trainer("native").feature(n, r) for r in range(lean.num_frames)]))
                   for n in LAYERS]
    spread = [resample_channels(t, 256) for t in teacher]
    detector = [s + 0.5 * s.pow(2).mean(1, keepdim=True).sqrt() * torch.from_numpy(rng.standard_normal(s.shape).astype(np.float32))
                for s in spread]
    exact, lossy = float(cosine_alignment_loss(detector, teacher)), float(cosine_alignment_loss(detector, decoded))
    assert 0.02 < exact < 0.5 and abs(lossy - exact) / exact < 1e-3, (exact, lossy)


def test_cli_default_profile_features_in_every_dtype(parity_root, vda_checkpoint, tmp_path):
    outs = {}
    depth = f"vda:checkpoint={vda_checkpoint},input_size=126"  # a small network input: seconds on a CPU
    for dtype in ("float32", "bfloat16", "int8"):
        outs[dtype] = tmp_path / dtype
        _run(parity_root, outs[dtype], depth, "--features", ",".join(LAYERS), "--feature-dtype", dtype,
             "--window", "4", "--stride", "4")
    name = f"{deptr_fixture.NAME}.h5"
    with open_shard(outs["float32"] / name) as full:
        reference = {layer: np.stack([full.features(layer, r) for r in range(full.num_frames)]) for layer in LAYERS}
    for dtype in ("bfloat16", "int8"):
        path = outs[dtype] / name
        assert validate_shard(path, deep=True) == []
        with open_shard(path) as shard:
            for layer in LAYERS:
                assert_within_encoding(dtype, np.stack([shard.features(layer, r) for r in range(shard.num_frames)]),
                                       reference[layer])


# ---------------------------------------------------------------------------- validate


def _copy(src: Path, tmp_path: Path) -> Path:
    dst = tmp_path / src.name
    shutil.copy(src, dst)
    return dst


def test_int8_token_keeps_every_token_precise_where_int8_loses_some():
    """A high-norm token coarsens every other token of its frame under int8 (one scale per channel
    over the whole frame); int8-token's per-token step keeps each token's error near
    TOKEN_STEP / sqrt(12) of its RMS, and so does it, in channel-normalised units (each channel
    divided by its scale), with an outlier channel."""
    from labelgen.shard.encoding import int8_token_quantise

    rng = np.random.default_rng(3)
    x = rng.standard_normal((48, 20, 30)).astype(np.float32)
    high_norm = x.copy()
    high_norm[:, 4, 7] *= 30  # one token 30x the others
    outlier = x.copy()
    outlier[5] *= 50  # one channel 50x the others
    for case in (x, high_norm, outlier):
        q, scale, step = int8_token_quantise(case)
        assert q.dtype == np.int8 and scale.dtype == np.float32 and step.dtype == np.float16
        assert scale.shape == (48,) and step.shape == (20, 30) and np.abs(q).max() <= 127
        decoded = (q.astype(np.float32) * scale[:, None, None]) * step.astype(np.float32)[None]
        units = scale[:, None, None]
        rel = np.linalg.norm((decoded - case) / units, axis=0) / np.linalg.norm(case / units, axis=0)  # per token
        assert rel.max() < TOKEN_STEP / 2 and np.median(rel) < TOKEN_STEP / 3, (rel.max(), np.median(rel))
    q8, s8 = int8_quantise(high_norm)
    rel8 = np.linalg.norm(q8 * s8[:, None, None] - high_norm, axis=0) / np.linalg.norm(high_norm, axis=0)
    assert np.median(rel8) > TOKEN_STEP  # int8: the other tokens lost their precision to the peak


def test_int8_token_edge_cases():
    from labelgen.shard.encoding import int8_token_quantise

    x = np.zeros((3, 2, 2), np.float32)
    x[0, 0, 0] = 1e-30  # a token far below float16's range: its step stays a normal float16
    x[1, 1, 1] = 5.0
    q, scale, step = int8_token_quantise(x)
    assert np.all(np.isfinite(step.astype(np.float32))) and np.all(step.astype(np.float32) > 0)
    assert scale[2] == 1.0 and step[0, 1] == 1.0 and np.all(q[:, 0, 1] == 0)  # an all-zero channel and token
    decoded = (q.astype(np.float32) * scale[:, None, None]) * step.astype(np.float32)[None]
    assert decoded[1, 1, 1] == pytest.approx(5.0, rel=TOKEN_STEP)
    with pytest.raises(ValueError, match="non-finite"):
        int8_token_quantise(np.full((1, 2, 2), np.inf, np.float32))


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda f: f.__delitem__("features_step/layer_3"), "features/layer_3: its step dataset features_step/layer_3 is missing"),
        (lambda f: f["features/layer_3"].attrs.__delitem__("step"),
         "features/layer_3: an int8-token map needs a step attribute (/features_step/layer_3)"),
        (lambda f: _recreate(f, "features_step/layer_3", f["features_step/layer_3"][()].astype(np.float32)),
         "features_step/layer_3: expected dtype float16, got float32"),
        (lambda f: _recreate(f, "features_step/layer_3", f["features_step/layer_3"][:, :-1]),
         "features_step/layer_3: expected shape"),
        (lambda f: f["features/layer_3"].attrs.__setitem__("encoding", "int8"),
         "features_step/layer_3: a step dataset without a map features/layer_3 that needs it"),
    ],
)
def test_open_and_validate_reject_a_broken_step_layout(parity_maps, aligned_maps, tmp_path, edit, message):
    path = write_shard(tmp_path / "token.h5", "int8-token", parity_maps, aligned_maps)
    open_shard(path).close()  # (a hand-made shard: no provenance attributes, so no full validate)
    with h5py.File(path, "r+") as f:
        edit(f)
    with pytest.raises(ShardError, match="not a valid shard") as err:
        open_shard(path)
    assert message in str(err.value), str(err.value)


def test_steps_that_are_not_finite_and_positive_fail_validate_and_the_read(parity_maps, aligned_maps, tmp_path):
    path = write_shard(tmp_path / "token.h5", "int8-token", parity_maps, aligned_maps)
    from labelgen.shard.layout import check_feature_scales

    with h5py.File(path, "r+") as f:
        f["trainer/native/aligned_step/layer_2"][1, 2, 3] = 0
        assert check_feature_scales(f) == [
            "trainer/native/aligned_step/layer_2: 1 of its steps are not finite and > 0 (frame rows 1)"]
    with open_shard(path) as shard:
        shard.trainer("native").feature("layer_2", 0)
        with pytest.raises(ShardError, match=r"the steps of trainer/native/aligned/layer_2\) must be finite and > 0"):
            shard.trainer("native").feature("layer_2", 1)


def test_validate_accepts_a_valid_int8_shard(int8_deptr_shard):
    assert validate_shard(int8_deptr_shard) == []
    assert validate_shard(int8_deptr_shard, deep=True) == []


SCALE = "trainer/native/aligned_scale/layer_3"
DATA = "trainer/native/aligned/layer_3"


def _recreate(f: h5py.File, name: str, data: np.ndarray) -> None:
    del f[name]
    f.create_dataset(name, data=data, chunks=True, fletcher32=True)


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda f: f.__delitem__(SCALE), f"{DATA}: its scale dataset {SCALE} is missing"),
        (lambda f: _recreate(f, SCALE, f[SCALE][:, :-1]), f"{SCALE}: expected shape"),
        (lambda f: _recreate(f, SCALE, f[SCALE][:-1]), f"{SCALE}: dimension F="),
        (lambda f: _recreate(f, SCALE, f[SCALE][()].astype(np.float64)), f"{SCALE}: expected dtype float32, got float64"),
        (lambda f: f[DATA].attrs.__delitem__("scale"), f"{DATA}: an int8 map needs a scale attribute (/{SCALE})"),
        (lambda f: f[DATA].attrs.__setitem__("scale", "/features_scale/layer_3"), f"{DATA}: attribute scale must be /{SCALE}"),
        (lambda f: f[DATA].attrs.__delitem__("encoding"), f"{DATA}: dtype int8 needs an encoding attribute"),
        (lambda f: f[DATA].attrs.__setitem__("encoding", "bfloat16"), f"{DATA}: encoding bfloat16 is stored as uint16, got dtype int8"),
        (lambda f: f[DATA].attrs.__setitem__("encoding", "int4"), f"attribute {DATA}:encoding: 'int4' is not one of"),
        (lambda f: f.create_dataset("trainer/native/features_scale/layer_9", data=np.ones((8, 4), np.float32)),
         "trainer/native/features_scale/layer_9: a scale dataset without a map trainer/native/features/layer_9 that needs it"),
    ],
)
def test_open_and_validate_reject_a_broken_scale_layout(int8_deptr_shard, tmp_path, edit, message):
    path = _copy(int8_deptr_shard, tmp_path)
    with h5py.File(path, "r+") as f:
        edit(f)
    errors = validate_shard(path)
    assert any(message in e for e in errors), errors
    with pytest.raises(ShardError, match="not a valid shard"):
        open_shard(path)


@pytest.mark.parametrize("value", [0.0, np.nan, -1.0, np.inf])
def test_validate_rejects_scales_that_are_not_finite_and_positive(int8_deptr_shard, tmp_path, value):
    path = _copy(int8_deptr_shard, tmp_path)
    with h5py.File(path, "r+") as f:
        f[SCALE][3, 5] = value
    errors = validate_shard(path)
    assert errors == [f"{SCALE}: 1 of its scales are not finite and > 0 (frame rows 3)"], errors
    with open_shard(path) as shard:  # the layout is fine: the open passes, the read of that frame fails
        trainer = shard.trainer("native")
        trainer.feature("layer_3", 2)
        with pytest.raises(ShardError, match=f"{SCALE} \\(the scales of {DATA}\\) must be finite and > 0, got"):
            trainer.feature("layer_3", 3)


def test_deep_validate_finds_non_finite_bfloat16_maps(parity_maps, aligned_maps, tmp_path):
    bad = dict(parity_maps, layer_4=parity_maps["layer_4"].copy())
    bad["layer_4"][1, 2, 3, 4] = np.inf
    bad["layer_4"][2, 2, 3, 4] = np.nan
    path = write_shard(tmp_path / "bf16.h5", "bfloat16", bad, aligned_maps)
    with h5py.File(path) as f:  # the hand-made shard lacks provenance attributes: the deep checks alone
        errors = [e for e in deep_errors(f) if "layer_4" in e]
    assert errors == ["features/layer_4: 2 non-finite values", "trainer/native/features/layer_4: 2 non-finite values"]
    with open_shard(path) as shard:
        assert np.isinf(shard.features("layer_4", 1)[2, 3, 4]) and np.isnan(shard.features("layer_4", 2)[2, 3, 4])


def test_an_unknown_feature_dtype_is_refused_everywhere(tmp_path, demo_root):
    from labelgen.errors import ConfigError
    from labelgen.pipeline import RunConfig

    with pytest.raises(ValueError, match="unknown feature dtype 'int4'; choose from float16, float32, bfloat16, int8"):
        ShardWriter(tmp_path / "seq.h5", num_frames=1, feature_dtype="int4")
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(ConfigError, match="unknown feature dtype 'int4'"):
        RunConfig(feature_dtype="int4")
    result = CliRunner().invoke(main, ["run", str(demo_root), "--out", str(tmp_path / "out"), "--depth", "file",
                                       "--segmenter", "box", "--feature-dtype", "int4"])
    assert result.exit_code == 2 and "'int4' is not one of 'float16', 'float32', 'bfloat16', 'int8'" in result.output


def test_the_cli_option_without_features_is_refused_not_ignored(tmp_path, demo_root):
    """``--depth file`` has no features: a feature dtype would be stored nowhere, so it is an error
    naming the option before anything runs, not a silently ignored option."""
    out = tmp_path / "out"
    result = CliRunner().invoke(main, ["run", str(demo_root), "--out", str(out), "--depth", "file",
                                       "--segmenter", "box", "--feature-dtype", "int8"])
    assert result.exit_code == 2, result.output
    assert result.output.strip().splitlines()[-1] == (
        "error: feature_dtype (--feature-dtype) is not read: this run stores no feature maps (--features names them)"
    )
    assert not out.exists() or not list(out.glob("*.h5"))
