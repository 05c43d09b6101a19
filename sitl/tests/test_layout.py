"""sitl/ is laid out by kind and its modules import each other without a circle.

The kinds: ``fxsitl/`` (the stub package), ``bench/`` (benchmarks and their baseline),
``clients/`` (MAVLink clients run against fxtrack), ``tools/`` (helpers those share),
``tests/`` and, for real-autopilot scripts, ``autopilots/``. Nothing but requirements and the
README sits at the top of ``sitl/``. The import graph is read from the sources (``import x``,
``from x import y``, ``from . import y``, function-level imports included), resolved against
the files of ``sitl/``, and must have no cycle.
"""

from __future__ import annotations

import ast
from pathlib import Path

SITL = Path(__file__).resolve().parents[1]
KINDS = {"fxsitl", "bench", "clients", "tools", "tests", "autopilots"}


def modules() -> dict[str, Path]:
    """Dotted module name (relative to sitl/) -> file, tests included."""
    out = {}
    for p in SITL.rglob("*.py"):
        rel = p.relative_to(SITL).with_suffix("")
        if any(part.startswith(".") or part == "__pycache__" for part in rel.parts):
            continue
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = p
    return out


def imports(name: str, path: Path, known: dict[str, Path]) -> set[str]:
    """The sitl/ modules ``name`` imports (the longest known prefix of each import)."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: set[str] = set()

    def add(dotted: str) -> None:
        parts = dotted.split(".")
        for k in range(len(parts), 0, -1):
            cand = ".".join(parts[:k])
            if cand in known:
                if cand != name:
                    found.add(cand)
                return

    tree = ast.parse(path.read_text(), str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                # Test helpers sit on sys.path under their bare names (conftest adds tests/).
                add(a.name)
                add(f"tests.{a.name}")
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".") if package else []
                base = base[: len(base) - (node.level - 1)] if node.level > 1 else base
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            for a in node.names:
                add(f"{mod}.{a.name}" if mod else a.name)
            add(mod)
            if not node.level:
                add(f"tests.{mod}")
    return found


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module, or a self-import."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_sitl_holds_only_folders_of_a_known_kind() -> None:
    loose = sorted(p.name for p in SITL.glob("*.py"))
    assert loose == [], f"scripts at the top of sitl/ (put them under one of {sorted(KINDS)})"
    folders = {p.name for p in SITL.iterdir()
               if p.is_dir() and not p.name.startswith(".") and p.name != "__pycache__"}
    assert folders <= KINDS, f"unknown folders in sitl/: {sorted(folders - KINDS)}"
    assert {"fxsitl", "bench", "clients", "tools", "tests"} <= folders


def test_the_import_graph_of_sitl_has_no_cycle() -> None:
    known = modules()
    graph = {n: imports(n, p, known) for n, p in known.items()}
    # The scanner sees the imports that are known to exist, so it cannot pass vacuously.
    assert "bench.common" in graph["bench.bench_robust"]
    assert "bench.bench_robust" in graph["bench.bench_all"]
    assert "fxsitl.cli" in graph["tests.test_cli"]
    found = cycles(graph)
    assert found == [], f"import circles in sitl/ (factor the shared code out): {found}"


def test_a_circle_is_found() -> None:
    assert cycles({"a": {"b"}, "b": {"a", "c"}, "c": set()}) == [["a", "b"]]
    assert cycles({"a": {"b"}, "b": {"c"}, "c": set()}) == []
