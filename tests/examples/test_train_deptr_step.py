"""examples/train_deptr_step.py: label -> DeptrClipDataset -> training, both teacher losses decreasing."""

from __future__ import annotations

import importlib.util
from pathlib import Path

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "train_deptr_step.py"


def test_quick_run_decreases_both_losses(tmp_path: Path, capsys) -> None:
    spec = importlib.util.spec_from_file_location("train_deptr_step", EXAMPLE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    result = module.main(["--quick", "--out", str(tmp_path)])
    assert result["depth_end"] < result["depth_start"]
    assert result["align_end"] < result["align_start"]
    assert result["labelling_s"] > 0 and result["training_s"] > 0
    out = capsys.readouterr().out
    assert "RANDOM weights" in out and "step   39" in out
    assert (tmp_path / "shards" / "DEMO-01.h5").is_file()
