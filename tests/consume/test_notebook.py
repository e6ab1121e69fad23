"""examples/inspect_shard.ipynb runs top to bottom (so it cannot rot) and draws its figures."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOK = Path(__file__).resolve().parents[2] / "examples" / "inspect_shard.ipynb"
KERNEL = "labelgen-test"


@pytest.fixture
def kernel_dir(tmp_path, monkeypatch) -> Path:
    """A kernelspec running this interpreter (the venv), found through JUPYTER_PATH."""
    spec = tmp_path / "jupyter" / "kernels" / KERNEL
    spec.mkdir(parents=True)
    argv = [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"]
    (spec / "kernel.json").write_text(json.dumps({"argv": argv, "display_name": KERNEL, "language": "python"}))
    monkeypatch.setenv("JUPYTER_PATH", str(tmp_path / "jupyter"))
    return spec


@pytest.mark.slow
def test_notebook_runs(kernel_dir, tmp_path, monkeypatch):
    monkeypatch.setenv("LABELGEN_DEMO_OUT", str(tmp_path / "demo_out"))  # makes its own shard there
    nb = nbformat.read(NOTEBOOK, as_version=4)
    client = NotebookClient(
        nb, kernel_name=KERNEL, timeout=120, resources={"metadata": {"path": str(NOTEBOOK.parent)}}
    )
    client.execute()
    outputs = [out for cell in nb.cells if cell.cell_type == "code" for out in cell.outputs]
    assert not [out for out in outputs if out.output_type == "error"]
    pngs = [out for out in outputs if "image/png" in out.get("data", {})]
    assert len(pngs) == 3  # plot_frame, plot_track, plot_distributions
    assert list((tmp_path / "demo_out" / "shards").glob("*/*.h5"))
    assert "windows; batch images (4, 3, " in "".join(out.get("text", "") for out in outputs)
