"""Stand-in throughput: the whole label job against decoding alone, and peak memory.

On a generated 1920x1080 sequence (:func:`labelgen.synthetic.make_demo_sequence`: JPEGs, 16-bit
depth PNGs, instance-map PNGs, ``--people`` walkers, >= 300 frames), in one run it prints:

* **decode only**: reading and decoding the same JPEGs and depth PNGs (the images with
  :func:`labelgen.mot.images.load_rgb`, the maps as the ``file`` depth teacher reads them, to
  float32), in as many threads as the engine decodes with, nothing else;
* **the pipeline**: ``labelgen``'s label job (``run_dataset``, window 8 stride 4) with
  ``--depth file`` and each stand-in segmenter, frames per second and its ratio to decode only;
* **as whole processes**: ``labelgen run --depth file --segmenter box`` from its start to its
  exit (imports, discovery, fingerprints, the job, the shard) against a process that imports
  only the decoder and decodes the same files; whether the run imported torch (a run whose
  teachers need none must not), and how long importing ``labelgen.cli`` takes; ``--pairs`` runs
  of each in turn, the median ratio of the pairs printed with its range;
* **peak RSS** of the job in a fresh child process (it inherits the environment: glibc's
  ``MALLOC_*`` settings apply) at ``--frames`` and at ``--rss-lengths``
  times as many frames (the same files repeated; default 1, 4, 16: 300, 1200, 4800 frames):
  labels only, ``--save-depth``, and with features layer_2..layer_4 stored too (the simulated
  VDA-S-shaped teacher of ``bench_overlap.py``, at 0 ms per frame, with ``--save-depth``). It
  must not grow with the sequence's length.

Run: ``python benchmarks/bench_standins.py [--frames 300] [--data DIR] [--no-rss]``
(``--data`` keeps the generated sequence between runs).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import cv2

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from labelgen.mot import Sequence  # noqa: E402
from labelgen.mot import images  # noqa: E402
from labelgen.mot.images import load_rgb  # noqa: E402
from labelgen.pipeline import RunConfig, run_dataset  # noqa: E402
from labelgen.synthetic import make_demo_sequence  # noqa: E402
from teachers.depth.file import FileDepth  # noqa: E402

SEGMENTERS = ("box", "ellipse", "file", "occluder", "grabcut")
SLOW = ("grabcut",)  # minutes per run at 1080p: measured once
NAME = "BIG-01"
DECODE_WORKERS = 2  # the engine's default (run_dataset's decode_workers)


def ensure_sequence(data: Path, frames: int, people: int, distance: tuple[float, float]) -> Path:
    """The generated sequence under ``data`` (made once; kept when it was made with the same settings)."""
    seq_dir = data / "train" / NAME
    made_with = json.dumps({"frames": frames, "people": people, "distance": distance})
    stamp = data / f"{NAME}.settings"
    if (seq_dir / "seqinfo.ini").is_file() and stamp.is_file() and stamp.read_text() == made_with:
        return seq_dir
    shutil.rmtree(seq_dir, ignore_errors=True)
    start = time.perf_counter()
    make_demo_sequence(
        data, num_frames=frames, width=1920, height=1080, num_people=people, name=NAME, wrap=True, distance=distance
    )
    stamp.write_text(made_with)
    print(f"generated {frames} frames in {time.perf_counter() - start:.0f} s", flush=True)
    return seq_dir


def repeated(seq_dir: Path, times: int, dest: Path) -> Path:
    """A copy of the sequence ``times`` as long: its files hard-linked (or copied) under new
    frame numbers, its gt rows repeated with shifted frame numbers."""
    seq = Sequence.open(seq_dir)
    n = seq.num_frames
    out = dest / "train" / f"{NAME}x{times}"
    for sub in ("img1", "depth", "masks", "gt"):
        (out / sub).mkdir(parents=True, exist_ok=True)
    for k in range(times):
        for f in range(1, n + 1):
            for sub, ext in (("img1", ".jpg"), ("depth", ".png"), ("masks", ".png")):
                src, dst = seq_dir / sub / f"{f:06d}{ext}", out / sub / f"{k * n + f:06d}{ext}"
                try:
                    os.link(src, dst)
                except OSError:
                    shutil.copyfile(src, dst)
    rows = (seq_dir / "gt" / "gt.txt").read_text().split()
    lines = []
    for k in range(times):
        for row in rows:
            frame, rest = row.split(",", 1)
            lines.append(f"{int(frame) + k * n},{rest}")
    (out / "gt" / "gt.txt").write_text("\n".join(lines) + "\n")
    info = (seq_dir / "seqinfo.ini").read_text()
    (out / "seqinfo.ini").write_text(
        info.replace(f"seqLength={n}", f"seqLength={n * times}").replace(f"name={NAME}", f"name={out.name}")
    )
    return out


def decode_only(seq_dir: Path, masks: bool = False) -> float:
    """Frames per second of decoding every image and depth map (and with ``masks`` every
    instance-map PNG, the ``file`` segmenter's input), in DECODE_WORKERS threads."""
    seq = Sequence.open(seq_dir)
    depth = FileDepth()
    paths = [seq.frame_at(i).image_path for i in range(seq.num_frames)]
    size = (seq.size[1], seq.size[0])

    def one(path: Path) -> None:
        load_rgb(path, seq.size)
        depth._read(seq_dir, path, size)
        if masks:
            cv2.imread(str(seq_dir / "masks" / f"{path.stem}.png"), cv2.IMREAD_UNCHANGED)

    start = time.perf_counter()
    with ThreadPoolExecutor(DECODE_WORKERS) as pool:
        list(pool.map(one, paths))
    return len(paths) / (time.perf_counter() - start)


def pipeline(data: Path, out: Path, segmenter: str) -> float:
    start = time.perf_counter()
    summary = run_dataset(
        data, out, RunConfig(depth="file", segmenter=segmenter), progress=False, force=True, keep_going=False,
        sequences=[NAME], decode_workers=DECODE_WORKERS,
    )
    return summary.frames / (time.perf_counter() - start)


# -- whole processes ------------------------------------------------------------------------------

_DECODE_PROCESS = """
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
import cv2
from labelgen.mot.images import load_rgb
seq, workers = Path(sys.argv[1]), int(sys.argv[2])
paths = sorted((seq / "img1").glob("*.jpg"))
def one(path):
    load_rgb(path)
    cv2.imread(str(seq / "depth" / (path.stem + ".png")), cv2.IMREAD_UNCHANGED).astype("float32")
with ThreadPoolExecutor(workers) as pool:
    list(pool.map(one, paths))
"""

_RUN_PROCESS = """
import sys
from labelgen.cli import main
try:
    main(sys.argv[1:], standalone_mode=False)
finally:
    print("torch imported:", "torch" in sys.modules, file=sys.stderr)
"""


def whole_process(cmd: list[str]) -> tuple[float, str]:
    start = time.perf_counter()
    done = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    seconds = time.perf_counter() - start
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(cmd[:4])} ... exited {done.returncode}:\n{done.stderr[-2000:]}")
    return seconds, done.stderr


def whole_processes(data: Path, seq_dir: Path, out: Path, pairs: int) -> None:
    frames = Sequence.open(seq_dir).num_frames
    run = [sys.executable, "-c", _RUN_PROCESS, "run", str(data), "--out", str(out), "--depth", "file", "--segmenter",
           "box", "--sequences", NAME, "--force", "--decode-workers", str(DECODE_WORKERS)]
    decode = [sys.executable, "-c", _DECODE_PROCESS, str(seq_dir), str(DECODE_WORKERS)]
    runs, decodes, ratios = [], [], []
    torch_line = ""
    for _ in range(pairs):  # in turn, pair by pair, so that a drift of the machine's speed cancels out
        decodes.append(whole_process(decode)[0])
        seconds, stderr = whole_process(run)
        runs.append(seconds)
        ratios.append(decodes[-1] / seconds)
        torch_line = next((line for line in stderr.splitlines() if line.startswith("torch imported:")), "torch imported: ?")
    imports = min(whole_process([sys.executable, "-c", "import labelgen.cli"])[0] for _ in range(pairs))
    bare = min(whole_process([sys.executable, "-c", "pass"])[0] for _ in range(pairs))
    run_s, decode_s = statistics.median(runs), statistics.median(decodes)
    print(f"as whole processes (median of {pairs} pairs): labelgen run --depth file --segmenter box {run_s:.2f} s "
          f"({frames / run_s:.1f} frames/s), decoding the same files {decode_s:.2f} s "
          f"({frames / decode_s:.1f} frames/s): ratio {statistics.median(ratios):.2f} "
          f"({min(ratios):.2f}-{max(ratios):.2f}); {torch_line}; importing labelgen.cli {imports - bare:.2f} s", flush=True)


# -- peak RSS, in a child process per measurement ------------------------------------------------


def _child(spec: dict) -> None:
    """Run one label job and print its peak RSS (MB) as JSON."""
    seq_dir, out = Path(spec["seq"]), Path(spec["out"])
    if spec["features"]:
        sys.path.insert(0, str(ROOT / "benchmarks"))
        from bench_overlap import FEATURES, SimulatedAccelerator, SimulatedDepth, SimulatedSegmenter

        from labelgen.pipeline import label_sequence

        accelerator = SimulatedAccelerator()
        try:
            label_sequence(
                Sequence.open(seq_dir), SimulatedDepth(accelerator, 0.0, 8), SimulatedSegmenter(accelerator, 0.0),
                RunConfig(features=tuple(FEATURES), save_depth=True), out / "out.h5", input_fingerprint="{}",
            )
        finally:
            accelerator.close()
    else:
        run_dataset(
            seq_dir.parent.parent, out, RunConfig(depth="file", segmenter="box", save_depth=spec["save_depth"]),
            progress=False, force=True, keep_going=False, sequences=[seq_dir.name],
        )
    print(json.dumps({"rss_mb": peak_rss_mb()}))


def peak_rss_mb() -> float:
    """This process's peak resident memory (MB). Linux's VmHWM belongs to the process image, so
    it starts afresh at exec; ``getrusage``'s ru_maxrss does not (a child started from a large
    parent would report the parent's size)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # other systems: an upper bound


def peak_rss(seq_dir: Path, out: Path, save_depth: bool, features: bool) -> float:
    spec = {"seq": str(seq_dir), "out": str(out), "save_depth": save_depth, "features": features}
    done = subprocess.run(
        [sys.executable, __file__, "--child", json.dumps(spec)], capture_output=True, text=True, check=True
    )
    shutil.rmtree(out, ignore_errors=True)
    return json.loads(done.stdout.strip().splitlines()[-1])["rss_mb"]


def _lengths(text: str) -> list[int]:
    try:
        lengths = [int(v) for v in text.split(",")]
    except ValueError:
        lengths = []
    if not lengths or min(lengths) < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: expected comma-separated whole numbers >= 1, e.g. 1,4,16")
    return lengths


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--people", type=int, default=22, help="walkers (about 21 boxes per frame at 1080p)")
    parser.add_argument("--crowd", action="store_true",
                        help="people 3-10 m away (boxes 300-1000 px high, ~80%% of the frame in boxes) instead of "
                             "8-25 m (MOT17-like: 120-380 px, ~14%% of the frame, as MOT17-02's 22 boxes)")
    parser.add_argument("--data", type=Path, help="keep the generated sequence here (default: a temp dir)")
    parser.add_argument("--segmenters", default=",".join(SEGMENTERS))
    parser.add_argument("--repeats", type=int, default=3, help="runs per figure (the best is printed)")
    parser.add_argument("--no-rss", action="store_true", help="skip the peak-memory runs")
    parser.add_argument("--pairs", type=int, default=5, help="whole-process runs of each command, in turn (the median is printed)")
    parser.add_argument("--rss-lengths", default="1,4,16", type=_lengths,
                        help="sequence lengths of the peak-memory runs, in --frames (comma-separated whole numbers)")
    parser.add_argument("--child", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        _child(json.loads(args.child))
        return
    with tempfile.TemporaryDirectory() as tmp:
        data = args.data or Path(tmp) / "data"
        distance = (3.0, 10.0) if args.crowd else (8.0, 25.0)
        seq_dir = ensure_sequence(data, args.frames, args.people, distance)
        seq = Sequence.open(seq_dir)
        regions = [seq.frame_at(i).boxes.regions(*seq.size) for i in range(seq.num_frames)]
        boxes = sum(len(r) for r in regions) / seq.num_frames
        pixels = sum(int(((r[:, 2] - r[:, 0]) * (r[:, 3] - r[:, 1])).sum()) for r in regions) / seq.num_frames
        print(f"sequence: {seq.num_frames} frames 1920x1080, {boxes:.1f} boxes per frame covering "
              f"{pixels / (1920 * 1080):.0%} of it (people {distance[0]:g}-{distance[1]:g} m away); window 8, "
              f"per-frame depth so stride 8; {DECODE_WORKERS} decode threads; CPU count {os.cpu_count()}; "
              f"JPEG decoder {'simplejpeg' if images.simplejpeg is not None else 'OpenCV'}")
        pipeline(data, Path(tmp) / "warm", "box")  # page cache and imports warm for both sides
        # Decode only is measured right before each run (the machine's load drifts); each
        # figure is the best of --repeats, the ratio that of the two best.
        print(f"{'--segmenter':<12} {'frames/s':>9} {'decode only':>12} {'ratio':>6}   (best of {args.repeats})")
        for name in args.segmenters.split(","):
            reference = fps = 0.0
            for _ in range(1 if name in SLOW else args.repeats):
                reference = max(reference, decode_only(seq_dir))
                fps = max(fps, pipeline(data, Path(tmp) / name, name))
            note = "  (one run)" if name in SLOW else ""
            print(f"{name:<12} {fps:>9.1f} {reference:>12.1f} {fps / reference:>6.2f}{note}", flush=True)
            if name == "file":  # it decodes one more PNG per frame: its instance map
                with_masks = max(decode_only(seq_dir, masks=True) for _ in range(args.repeats))
                print(f"{'  (+ masks)':<12} {'':>9} {with_masks:>12.1f} {fps / with_masks:>6.2f}  "
                      "decode only including the instance-map PNGs the file segmenter reads", flush=True)
        whole_processes(data, seq_dir, Path(tmp) / "whole", args.pairs)
        if args.no_rss:
            return
        lengths = args.rss_lengths
        sequences = [seq_dir if k == 1 else repeated(seq_dir, k, Path(tmp) / f"long{k}") for k in lengths]
        print()
        print(f"{'peak RSS (MB)':<40} " + " ".join(f"{k * seq.num_frames:>7}" for k in lengths)
              + f" {'growth':>7}  (first to last length)")
        for label, save_depth, features in (
            ("labels only (file + box)", False, False),
            ("--save-depth (file + box)", True, False),
            ("features layer_2..4 + --save-depth", True, True),
        ):
            peaks = [peak_rss(s, Path(tmp) / "rss", save_depth, features) for s in sequences]
            print(f"{label:<40} " + " ".join(f"{p:>7.0f}" for p in peaks) + f" {100 * (peaks[-1] / peaks[0] - 1):>6.1f}%",
                  flush=True)


if __name__ == "__main__":
    main()
