"""The house's one-way rule: ``teachers`` is the lower layer and never imports ``labelgen``;
``labelgen`` builds on it. Checked on the source (every import statement, inside functions
too) and on what importing a module actually loads.

``python tests/test_layers.py [ROOT]`` prints the import graph between the two packages'
modules (ROOT: a checkout, default this one).
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from collections import Counter
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("labelgen", "teachers")


def _module_name(root: Path, path: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def imports(root: Path = REPO) -> list[tuple[str, str, int]]:
    """(importing module, imported module, line) for every import of either package in either package."""
    found = []
    for package in PACKAGES:
        for path in sorted((root / package).rglob("*.py")):
            module = _module_name(root, path)
            tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
            for node in ast.walk(tree):
                if isinstance(node, ast.Import):
                    names = [alias.name for alias in node.names]
                elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                    # ``from teachers import registry`` imports teachers.registry
                    names = [f"{node.module}.{a.name}" for a in node.names] if node.module in PACKAGES else [node.module]
                else:
                    continue
                for name in names:
                    if name.split(".")[0] in PACKAGES:
                        found.append((module, name, node.lineno))
    return found


def _type_checking_lines(tree: ast.AST) -> set[int]:
    """Lines of imports under ``if TYPE_CHECKING:`` (for annotations only: they never run)."""
    lines: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and getattr(node.test, "id", getattr(node.test, "attr", None)) == "TYPE_CHECKING":
            for child in node.body:
                lines.update(range(child.lineno, (child.end_lineno or child.lineno) + 1))
    return lines


def module_graph(root: Path = REPO) -> dict[str, set[str]]:
    """Module -> the modules of either package it imports when it runs (module level or inside a
    function; not under ``if TYPE_CHECKING``), each import resolved to the module it names."""
    modules = {_module_name(root, path) for package in PACKAGES for path in (root / package).rglob("*.py")}
    skipped: dict[str, set[int]] = {}
    for package in PACKAGES:
        for path in (root / package).rglob("*.py"):
            skipped[_module_name(root, path)] = _type_checking_lines(ast.parse(path.read_text(encoding="utf-8")))
    out: dict[str, set[str]] = {m: set() for m in modules}
    for module, name, line in imports(root):
        if line in skipped.get(module, set()):
            continue
        target = name
        while target not in modules and "." in target:  # ``from pkg.mod import name``: the module
            target = target.rsplit(".", 1)[0]
        if target in modules and target != module:
            out[module].add(target)
    return out


def import_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected groups of more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []
    counter = [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                group.append(w)
                if w == v:
                    break
            if len(group) > 1:
                found.append(sorted(group))

    sys.setrecursionlimit(max(sys.getrecursionlimit(), 10_000))
    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_no_import_cycle_anywhere() -> None:
    """No two modules import each other, directly or around a circle, at module level or inside a
    function (a package importing its own submodules in ``__init__`` counts like any module)."""
    assert import_cycles(module_graph()) == []


def test_the_cycle_finder_finds_a_planted_cycle(tmp_path) -> None:
    for package, body in (("labelgen", {"a.py": "from labelgen import b\n", "b.py": "def f():\n    import labelgen.c\n",
                                        "c.py": "from labelgen.a import x\n", "d.py": "from typing import TYPE_CHECKING\n"
                                        "if TYPE_CHECKING:\n    import labelgen.a\n"}), ("teachers", {})):
        (tmp_path / package).mkdir()
        (tmp_path / package / "__init__.py").write_text("")
        for name, text in body.items():
            (tmp_path / package / name).write_text(text)
    assert import_cycles(module_graph(tmp_path)) == [["labelgen.a", "labelgen.b", "labelgen.c"]]


def test_teachers_never_import_labelgen() -> None:
    upward = [f"{m}:{line} imports {name}" for m, name, line in imports() if m.startswith("teachers") and name.startswith("labelgen")]
    assert upward == []


def test_labelgen_has_no_lazy_module_getattr() -> None:
    """No package hides an import circle behind a module-level ``__getattr__``."""
    offenders = []
    for package in PACKAGES:
        for path in (REPO / package).rglob("*.py"):
            tree = ast.parse(path.read_text(encoding="utf-8"))
            if any(isinstance(n, ast.FunctionDef) and n.name == "__getattr__" for n in tree.body):
                offenders.append(str(path.relative_to(REPO)))
    assert offenders == []


def _loaded_after(statement: str) -> set[str]:
    code = f"import json, sys; {statement}; print(json.dumps(sorted(sys.modules)))"
    done = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, check=True)
    return set(json.loads(done.stdout.strip().splitlines()[-1]))


ADAPTER_PACKAGES = ("teachers.depth", "teachers.segment")


def test_the_training_dataset_loads_no_teacher_adapter_and_no_transformers() -> None:
    loaded = _loaded_after("import labelgen.dataset")
    adapters = sorted(m for m in loaded if m.startswith(ADAPTER_PACKAGES))
    assert adapters == [] and "transformers" not in loaded


def test_reading_shards_loads_no_torch() -> None:
    loaded = _loaded_after("import labelgen; labelgen.open_shard")
    assert "torch" not in loaded and not any(m.startswith(ADAPTER_PACKAGES) for m in loaded)


def graph(root: Path = REPO) -> str:
    """The module-level import graph across the two packages, as text (edges with counts)."""
    def unit(name: str) -> str:  # a module, or the subpackage it belongs to
        parts = name.split(".")
        return ".".join(parts[:2])

    edges = Counter((unit(m), unit(name)) for m, name, _ in imports(root) if unit(m) != unit(name))
    cross = Counter((m.split(".")[0], n.split(".")[0]) for (m, n) in edges.elements())
    lines = [f"{a} -> {b}: {count} import statement(s)" for (a, b), count in sorted(cross.items()) if a != b]
    lines.append("")
    lines += [f"  {a} -> {b}" + (f"  (x{c})" if c > 1 else "") for (a, b), c in sorted(edges.items())
              if a.split(".")[0] != b.split(".")[0]]
    return "\n".join(lines)


if __name__ == "__main__":
    print(graph(Path(sys.argv[1]).resolve() if len(sys.argv) > 1 else REPO))
