"""The layout of the code: which module may import which, and how long a stage's run is.

Reads the source with ``ast`` (nothing is imported), so a violation is found whether or not
the import would run.
"""

from __future__ import annotations

import ast
from collections import defaultdict
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
LIBRARY = ("pipeline", "stages")
#: the library's parts, in the order their arrows may run: a part imports only parts before it
#: (``evaluate``, ``run`` and ``cli`` may import any part before them)
PARTS = ("core", "geometry", "io", "catalogue", "science", "correct", "detect", "resect",
         "identify", "block", "simulate", "evaluate", "run", "cli")
MAX_RUN_LINES = 80


def modules(roots=LIBRARY) -> dict[str, Path]:
    out = {}
    for root in roots:
        for p in sorted((REPO / root).rglob("*.py")):
            parts = p.relative_to(REPO).with_suffix("").parts
            name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            out[name] = p
    return out


def _imports(name: str, path: Path, known: set[str]) -> list[tuple[str, str, int]]:
    """(imported module, imported name or '', line) of every import of ``pipeline``/``stages``
    in the file, at any depth (a function's lazy import is an arrow too)."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name.split(".")[0] in LIBRARY:
                    found.append((a.name, "", node.lineno))
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            if mod.split(".")[0] not in LIBRARY:
                continue
            for a in node.names:
                sub = f"{mod}.{a.name}"
                found.append((sub, "", node.lineno) if sub in known else (mod, a.name,
                                                                          node.lineno))
    return found


def import_graph(roots=LIBRARY):
    """Modules under ``roots``, their import edges (module -> set of library modules) and
    where each edge is written (``file:line``); ``scripts/make_architecture_figure.py`` draws
    it."""
    mods = modules(roots)
    known = set(mods) | set(modules(LIBRARY))
    edges = defaultdict(set)
    where = {}
    for name, path in mods.items():
        for mod, _, line in _imports(name, path, known):
            target = mod
            while target not in known and "." in target:
                target = target.rpartition(".")[0]
            if target != name:
                edges[name].add(target)
                where[(name, target)] = f"{path.relative_to(REPO)}:{line}"
    return mods, edges, where


def _part(module: str) -> str | None:
    bits = module.split(".")
    if bits[0] == "stages":
        return "stages"
    return bits[1] if len(bits) > 1 and bits[1] in PARTS else None


def _find_cycle(edges) -> list[str] | None:
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(n):
        state[n] = 1
        stack.append(n)
        for m in sorted(edges.get(n, ())):
            if state.get(m) == 1:
                return stack[stack.index(m):] + [m]
            if m not in state and (c := visit(m)):
                return c
        stack.pop()
        state[n] = 2
        return None

    for n in sorted(edges):
        if n not in state and (c := visit(n)):
            return c
    return None


def test_no_import_circle_between_modules():
    _, edges, where = import_graph()
    cycle = _find_cycle(edges)
    assert cycle is None, "import circle: " + " -> ".join(
        f"{a} ({where[(a, b)]})" for a, b in zip(cycle, cycle[1:], strict=False))


def test_parts_import_only_parts_before_them():
    _, edges, where = import_graph()
    bad = []
    for a, targets in edges.items():
        pa = _part(a)
        for b in targets:
            pb = _part(b)
            if pa in (None, "stages") or pb is None or pb == "stages" or pa == pb:
                continue
            if PARTS.index(pb) > PARTS.index(pa):
                bad.append(f"{where[(a, b)]}: {pa} imports {pb} ({b})")
    assert not bad, "an arrow against the order of the parts:\n" + "\n".join(sorted(bad))


def test_library_does_not_import_stages():
    _, edges, where = import_graph()
    bad = [f"{where[(a, b)]}: {a} imports {b}" for a, targets in edges.items()
           if a.startswith("pipeline") for b in targets if b.startswith("stages")]
    assert not bad, ("the library imports a stage (only pipeline.run.registry finds them, "
                     "by name):\n" + "\n".join(sorted(bad)))


def test_stages_import_only_the_library_and_their_own_helpers():
    _, edges, where = import_graph()
    bad = [f"{where[(a, b)]}: {a} imports {b}" for a, targets in edges.items()
           if a.startswith("stages.") for b in targets
           if b.startswith("stages.") and b != "stages._fix_inputs"]
    assert not bad, "a stage imports another stage:\n" + "\n".join(sorted(bad))


def _package_of(module: str, path: Path) -> str:
    return module if path.name == "__init__.py" else module.rpartition(".")[0]


@pytest.mark.parametrize("roots", [LIBRARY, ("bench", "scripts", "tests")],
                         ids=["library", "bench-scripts-tests"])
def test_no_private_import_across_packages(roots):
    lib = modules(LIBRARY)
    known = set(lib)
    bad = []
    for name, path in modules(roots).items():
        pkg = _package_of(name, path)
        for mod, attr, line in _imports(name, path, known):
            owner = mod.rpartition(".")[0] if mod in known else mod
            private_module = any(b.startswith("_") and not b.startswith("__")
                                 for b in mod.split("."))
            private_name = attr.startswith("_") and not attr.startswith("__")
            if (private_module or private_name) and owner != pkg and mod != pkg:
                bad.append(f"{path.relative_to(REPO)}:{line}: {mod}"
                           + (f".{attr}" if attr else ""))
    assert not bad, "a private module or name imported from another package:\n" + "\n".join(
        sorted(bad))


def test_each_part_says_what_it_owns_and_may_import():
    for part in PARTS:
        init = REPO / "pipeline" / part / "__init__.py"
        doc = ast.get_docstring(ast.parse(init.read_text(encoding="utf-8"))) or ""
        assert "Owns:" in doc and "May import:" in doc, f"{init}: docstring lacks Owns/May import"


def test_stage_run_is_thin():
    long = []
    for path in sorted((REPO / "stages").glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ClassDef):
                for fn in node.body:
                    if isinstance(fn, ast.FunctionDef) and fn.name == "run":
                        n = fn.end_lineno - fn.lineno + 1
                        if n > MAX_RUN_LINES:
                            long.append(f"{path.name}: {node.name}.run is {n} lines")
    assert not long, f"Stage.run over {MAX_RUN_LINES} lines:\n" + "\n".join(long)


def test_the_moon_radius_is_written_once():
    hits = [f"{p.relative_to(REPO)}:{i}" for p in modules().values()
            for i, line in enumerate(p.read_text(encoding="utf-8").splitlines(), 1)
            if "1737.4" in line]
    assert len(hits) == 1, f"the literal 1737.4 should appear once in the library: {hits}"
