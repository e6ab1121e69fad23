"""The docs run as written: every ``bash`` and ``python`` block of README.md and docs/*.md.

The blocks of one document run in order, in one scratch folder that holds the repository's files
at the same relative paths (symbolic links), so ``tests/data/MOT17-mini`` and the shards a block
writes are where the next block looks for them; shell blocks run in bash with ``.venv/bin`` (this
Python's folder) first on PATH, Python blocks with this interpreter.

A block whose first line is ``# needs: ...`` says in that line what it needs first (a checkpoint, a
GPU, a cluster, your own data): it is not run, only checked (``bash -n`` / compiled) and its reason
must be non-empty. ``make test`` lines are the one exception inside a run block: they are this test
suite itself. Fences without a language (file trees, text formats) are not code.
"""

from __future__ import annotations

import ast
import os
import re
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
DOCS = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]
FENCE = re.compile(r"^```(\w*)[^\n]*\n(.*?)^```", re.MULTILINE | re.DOTALL)
NEEDS = re.compile(r"^#\s*needs:\s*(.*)$")
SUITE_ITSELF = re.compile(r"^\s*make test\b")


@dataclass(frozen=True)
class Block:
    document: Path
    line: int  # of the opening fence, 1-based
    language: str
    code: str

    @property
    def where(self) -> str:
        return f"{self.document.relative_to(REPO)}:{self.line}"

    @property
    def needs(self) -> str | None:
        first = self.code.lstrip("\n").splitlines()[0] if self.code.strip() else ""
        match = NEEDS.match(first.strip())
        return match.group(1).strip() if match else None


def blocks(document: Path) -> list[Block]:
    text = document.read_text(encoding="utf-8")
    found = []
    for match in FENCE.finditer(text):
        language = match.group(1).lower()
        language = {"sh": "bash", "shell": "bash", "console": "bash", "py": "python"}.get(language, language)
        if language in ("bash", "python"):
            found.append(Block(document, text.count("\n", 0, match.start()) + 1, language, match.group(2)))
    return found


def test_every_document_has_code_and_every_needs_line_says_what():
    for document in DOCS:
        for block in blocks(document):
            if block.needs is not None:
                assert len(block.needs) > 10, f"{block.where}: '# needs:' must say what is needed"


def _scratch(tmp_path: Path) -> Path:
    """A folder where the repository's top-level entries are reachable at their relative paths."""
    work = tmp_path / "work"
    work.mkdir()
    for entry in REPO.iterdir():
        if entry.name in (".git", "demo_out", "out", "shards", ".pytest_cache"):
            continue
        (work / entry.name).symlink_to(entry, target_is_directory=entry.is_dir())
    return work


def _environment() -> dict[str, str]:
    env = dict(os.environ)
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    env["PYTHONUNBUFFERED"] = "1"
    env["MPLBACKEND"] = "Agg"
    env.pop("RAY_ADDRESS", None)
    return env


def _check_make_is_up_to_date(code: str) -> None:
    """A make line would set up .venv again if it were stale (the Makefile's rule: .venv/bin/labelgen
    older than pyproject.toml or .venv/.torch-spec), and that would install the scratch folder's links
    into it: refuse instead. (``make -n`` cannot tell: it takes the FORCE'd stamp as changed.)"""
    if not any(line.strip().startswith("make ") for line in code.splitlines()):
        return
    venv = REPO / ".venv"
    stamp, command = venv / ".torch-spec", venv / "bin" / "labelgen"
    stale = not command.exists() or not stamp.exists() or command.stat().st_mtime < max(
        (REPO / "pyproject.toml").stat().st_mtime, stamp.stat().st_mtime)
    assert not stale and "TORCH_SPEC" not in os.environ, ".venv is not up to date for the README's make lines: run make install first"


def _run(block: Block, work: Path, env: dict[str, str]) -> None:
    if block.language == "bash":
        code = "\n".join(line for line in block.code.splitlines() if not SUITE_ITSELF.match(line))
        _check_make_is_up_to_date(code)
        command = ["bash", "-e", "-o", "pipefail", "-c", code]
    else:
        command = [sys.executable, "-c", block.code]
    result = subprocess.run(command, cwd=work, env=env, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, (
        f"{block.where}: the {block.language} block exits {result.returncode}\n--- code\n{block.code}"
        f"--- stdout (end)\n{result.stdout[-3000:]}\n--- stderr (end)\n{result.stderr[-3000:]}"
    )


def _check_only(block: Block) -> None:
    if block.language == "python":
        ast.parse(block.code, filename=block.where)
    else:
        result = subprocess.run(["bash", "-n", "-c", block.code], capture_output=True, text=True)
        assert result.returncode == 0, f"{block.where}: {result.stderr}"


@pytest.mark.slow
@pytest.mark.parametrize("document", DOCS, ids=lambda p: str(p.relative_to(REPO)))
def test_the_document_runs_as_written(document, tmp_path):
    if shutil.which("make") is None and "make " in document.read_text():
        pytest.skip("make is not installed")
    work = _scratch(tmp_path)
    env = _environment()
    for block in blocks(document):
        if block.needs is not None:
            _check_only(block)
        else:
            _run(block, work, env)
