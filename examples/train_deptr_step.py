"""End to end on CPU: label a synthetic sequence with the deptr-mot profile, then train a tiny
detector-side model on the shard with the DepTR-MOT teacher losses.

1. ``labelgen.synthetic.make_demo_sequence`` writes a small MOT sequence with per-frame instance
   maps under ``masks/`` (read by the ``file`` segmenter, a stand-in for SAM 2).
2. The depth teacher is ``vda-random``: the ViT-S Video Depth Anything network with RANDOM
   weights, a stand-in that exercises the real model code and the shard layout, not a trained
   model (its depth and features mean nothing; use ``vda:checkpoint=video_depth_anything_vits.pth``
   for real labels).
3. ``run_dataset(..., RunConfig(profile="deptr-mot", ...))`` writes the shard.
4. ``DeptrClipDataset`` + ``collate`` feed a tiny model: a conv backbone with 256-channel maps at
   strides 8/16/32 (the detector maps the alignment loss reads) and a per-box depth head on the
   box's pooled features (one prediction per gt box, so no Hungarian matching). It is trained
   with ``depth_target_loss`` and the cosine alignment loss; both are printed and must decrease.

    .venv/bin/python examples/train_deptr_step.py            # 300 steps, about 15 s
    .venv/bin/python examples/train_deptr_step.py --quick    # 40 steps (the test runs this)
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch
import torch.nn as nn
from torch.utils.data import DataLoader

from labelgen.alignment import depth_target_loss
from labelgen.integrations.deptr import DeptrBatch, DeptrClipDataset, alignment_loss_from_ready, collate
from labelgen.pipeline import DeptrMotProfile, RunConfig, run_dataset
from labelgen.synthetic import make_demo_sequence

DETECTOR_CHANNELS = 256  # D-FINE's decoder memory maps, strides 8 / 16 / 32


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("out/train_deptr_step"), help="work folder (data, shards)")
    parser.add_argument("--frames", type=int, default=16, help="frames of the synthetic sequence (> 6 for one clip of 4 frames 2 apart)")
    parser.add_argument("--width", type=int, default=160)
    parser.add_argument("--height", type=int, default=120)
    parser.add_argument("--steps", type=int, default=300, help="training steps")
    parser.add_argument("--batch", type=int, default=2, help="clips per step (B; the model sees B*4 frames)")
    parser.add_argument("--lr", type=float, default=1e-3)
    parser.add_argument("--seed", type=int, default=1, help="seed of the random VDA weights, the model and the shuffling")
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads (1: robust on a busy machine; this model is small)")
    parser.add_argument("--quick", action="store_true", help="40 steps on 12 frames (the test)")
    args = parser.parse_args(argv)
    if args.quick:
        args.steps, args.frames = 40, 12
    return args


def prepare(args: argparse.Namespace) -> None:
    """Write the synthetic sequence under ``out/data``."""
    make_demo_sequence(args.out / "data", num_frames=args.frames, width=args.width, height=args.height, num_people=6, seed=args.seed)
    print(
        f"NOTE: the depth teacher is vda-random:seed={args.seed}, the Video Depth Anything network with RANDOM weights:\n"
        "      a stand-in that exercises the labelling and training path, not a trained depth model (its depths and\n"
        "      features are meaningless; the shard's provenance says stand_in: true)."
    )


def label(args: argparse.Namespace) -> Path:
    """The deptr-mot shard of the synthetic sequence (random-weight VDA, the ``file`` segmenter); returns its path."""
    config = RunConfig(depth=f"vda-random:seed={args.seed}", segmenter="file", profile=DeptrMotProfile(trainer_inputs=("native",)))
    summary = run_dataset(args.out / "data", args.out / "shards", config, progress=False, keep_going=False, force=True)
    result = summary.results[0]
    print(f"labelled {result.name}: {result.frames} frames, {result.instances} boxes -> {result.path}")
    return result.path


def conv(cin: int, cout: int) -> nn.Module:
    """3x3 stride-2 conv + ReLU: (h, w) -> (ceil(h / 2), ceil(w / 2)), as D-FINE's backbone strides."""
    return nn.Sequential(nn.Conv2d(cin, cout, 3, stride=2, padding=1), nn.ReLU())


class TinyDetector(nn.Module):
    """Images (N, 3, H, W) -> 256-channel maps at strides 8/16/32, and one depth per gt box."""

    def __init__(self) -> None:
        super().__init__()
        self.stem = nn.Sequential(conv(3, 16), conv(16, 32), conv(32, 64))  # stride 8
        self.down = nn.ModuleList([conv(64, 96), conv(96, 128)])  # strides 16, 32
        self.proj = nn.ModuleList(nn.Conv2d(c, DETECTOR_CHANNELS, 1) for c in (64, 96, 128))
        self.depth_head = nn.Sequential(nn.Linear(3 * DETECTOR_CHANNELS, 64), nn.ReLU(), nn.Linear(64, 1))

    def forward(self, images: torch.Tensor, boxes: list[torch.Tensor]) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
        """-> (3 maps (N, 256, ceil(H/s), ceil(W/s)), per frame (N_i, 1) depths); ``boxes``: (N_i, 4) cxcywh."""
        x = self.stem(images)
        levels = [x]
        for down in self.down:
            x = down(x)
            levels.append(x)
        maps = [proj(level) for proj, level in zip(self.proj, levels)]
        pooled = torch.cat([pool_boxes(m, boxes) for m in maps], dim=1)
        return maps, list(self.depth_head(pooled).split([len(b) for b in boxes]))


def pool_boxes(maps: torch.Tensor, boxes: list[torch.Tensor]) -> torch.Tensor:
    """Mean of ``maps`` (N, C, h, w) over the cells whose centre lies in each box of each frame
    (``boxes[i]``: (N_i, 4) normalised cxcywh of frame i), plus the cell holding the box centre
    (so tiny boxes get one) -> (sum N_i, C), frame by frame."""
    n, c, h, w = maps.shape
    flat = torch.cat(boxes)
    frame = torch.repeat_interleave(torch.arange(n), torch.tensor([len(b) for b in boxes]))
    ys = (torch.arange(h, dtype=maps.dtype) + 0.5) / h
    xs = (torch.arange(w, dtype=maps.dtype) + 0.5) / w
    cx, cy, bw, bh = flat.unbind(1)
    inside_x = (xs[None] >= (cx - bw / 2)[:, None]) & (xs[None] <= (cx + bw / 2)[:, None])  # (M, w)
    inside_y = (ys[None] >= (cy - bh / 2)[:, None]) & (ys[None] <= (cy + bh / 2)[:, None])  # (M, h)
    cells = (inside_y[:, :, None] & inside_x[:, None, :]).to(maps.dtype)  # (M, h, w)
    cells[torch.arange(len(flat)), (cy * h).long().clamp(0, h - 1), (cx * w).long().clamp(0, w - 1)] = 1.0
    weights = torch.zeros(len(flat), n, h * w, dtype=maps.dtype)
    weights[torch.arange(len(flat)), frame] = cells.flatten(1) / cells.sum(dim=(1, 2))[:, None]
    return weights.flatten(1) @ maps.permute(0, 2, 3, 1).reshape(n * h * w, c)


def step_losses(model: TinyDetector, batch: DeptrBatch) -> tuple[torch.Tensor, torch.Tensor]:
    """(depth target loss over every gt box of the batch, cosine alignment loss) of one batch."""
    maps, predicted = model(batch.images, [t["boxes"] for t in batch.targets])
    depth = depth_target_loss(torch.cat(predicted), torch.cat(batch.depths))
    return depth, alignment_loss_from_ready(maps, batch.depth_fea)


def train(shard: Path, args: argparse.Namespace) -> tuple[list[float], list[float]]:
    """Train for ``args.steps`` steps; returns the (depth, alignment) loss of every step."""
    dataset = DeptrClipDataset(shard, trainer_input="native", features="aligned")
    targets = torch.cat([t["depth"] for i in range(len(dataset)) for t in dataset[i]["targets"]])
    print(f"{len(dataset)} clips; depth targets min {targets.min():.4f} max {targets.max():.4f} std {targets.std():.4f}")
    if not targets.std() > 0:
        raise SystemExit(f"the random VDA of seed {args.seed} gives constant depth targets: try another --seed")
    if len(dataset) < args.batch:
        raise SystemExit(f"{len(dataset)} clips hold no batch of {args.batch}: use more --frames or a smaller --batch")
    generator = torch.Generator().manual_seed(args.seed)
    loader = DataLoader(dataset, batch_size=args.batch, shuffle=True, drop_last=True, collate_fn=collate, generator=generator)
    torch.manual_seed(args.seed)
    model = TinyDetector()
    optimizer = torch.optim.Adam(model.parameters(), lr=args.lr)
    report = {0, args.steps - 1} | {args.steps * k // 5 for k in range(1, 5)}
    depth_log: list[float] = []
    align_log: list[float] = []
    while len(depth_log) < args.steps:
        for batch in loader:
            depth, align = step_losses(model, batch)
            optimizer.zero_grad(set_to_none=True)
            (depth + align).backward()
            optimizer.step()
            step = len(depth_log)
            depth_log.append(depth.item())
            align_log.append(align.item())
            if step in report:
                print(f"step {step:4d}  depth_loss {depth.item():.6f}  align_loss {align.item():.4f}")
            if len(depth_log) == args.steps:
                break
    return depth_log, align_log


def window_mean(values: list[float], last: bool) -> float:
    """Mean of the first (or last) tenth of ``values``, at least one."""
    k = max(1, len(values) // 10)
    part = values[-k:] if last else values[:k]
    return sum(part) / len(part)


def main(argv: list[str] | None = None) -> dict[str, float]:
    """Run the example; returns the timings (s: set-up, labelling, training) and the losses at start and end (means over a tenth of the steps)."""
    args = parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    threads = torch.get_num_threads()
    torch.set_num_threads(args.threads)
    try:
        start = time.perf_counter()
        prepare(args)
        setup = time.perf_counter() - start
        start = time.perf_counter()
        shard = label(args)
        labelling = time.perf_counter() - start
        start = time.perf_counter()
        depth_log, align_log = train(shard, args)
        training = time.perf_counter() - start
    finally:
        torch.set_num_threads(threads)
    result = {
        "setup_s": setup,
        "labelling_s": labelling,
        "training_s": training,
        "depth_start": window_mean(depth_log, last=False),
        "depth_end": window_mean(depth_log, last=True),
        "align_start": window_mean(align_log, last=False),
        "align_end": window_mean(align_log, last=True),
    }
    print(
        f"set-up {setup:.1f} s (sequence), labelling {labelling:.1f} s, training {training:.1f} s ({args.steps} steps)\n"
        f"depth_loss {result['depth_start']:.6f} -> {result['depth_end']:.6f}; "
        f"align_loss {result['align_start']:.4f} -> {result['align_end']:.4f} (means of the first / last tenth of the steps)"
    )
    if not (result["depth_end"] < result["depth_start"] and result["align_end"] < result["align_start"]):
        raise SystemExit("a loss did not decrease")
    return result


if __name__ == "__main__":
    main()
