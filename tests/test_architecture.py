"""The house rules, checked on the source (docs/architecture.md): every module says what it holds, no module imports
another module's private name, and the packages have no import cycle (imports inside functions count too: a lazy
import hides a cycle from Python, not from a reader)."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("occlu", "solver", "cli", "camera_layouts")


def _modules() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for p in sorted((REPO / pkg).rglob("*.py")):
            rel = p.relative_to(REPO).with_suffix("")
            parts = list(rel.parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = p
    return out


MODULES = _modules()


def _resolve(name: str, importer: str, level: int, is_pkg: bool) -> str:
    if level == 0:
        return name
    base = importer.split(".")
    base = base if is_pkg else base[:-1]
    base = base[: len(base) - (level - 1)]
    return ".".join(base + ([name] if name else []))


def _imports(mod: str, path: Path):
    """(target module, imported names) for every import statement of ``mod`` that names one of our modules."""
    tree = ast.parse(path.read_text(), filename=str(path))
    is_pkg = path.name == "__init__.py"
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name in MODULES:
                    yield a.name, []
        elif isinstance(node, ast.ImportFrom):
            target = _resolve(node.module or "", mod, node.level, is_pkg)
            for a in node.names:
                sub = f"{target}.{a.name}"
                if sub in MODULES:  # `from pkg import submodule`
                    yield sub, []
                elif target in MODULES:
                    yield target, [a.name]


def test_every_module_opens_with_a_docstring():
    missing = [m for m, p in MODULES.items() if not ast.get_docstring(ast.parse(p.read_text()))]
    assert not missing, f"modules without a docstring: {missing}"


def test_no_module_imports_another_modules_private_name():
    bad = []
    for mod, path in MODULES.items():
        for target, names in _imports(mod, path):
            if target == mod:
                continue
            if any(part.startswith("_") and part != "__init__" for part in target.split(".")):
                bad.append(f"{mod} imports private module {target}")
            bad += [f"{mod} imports {target}.{n}" for n in names if n.startswith("_") and not n.startswith("__")]
    assert not bad, "\n".join(bad)


def _graph() -> dict[str, set[str]]:
    g = {m: set() for m in MODULES}
    for mod, path in MODULES.items():
        for target, _ in _imports(mod, path):
            if target != mod:
                g[mod].add(target)
    return g


def _cycles(g: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on, out, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in g[v]:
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

    for v in sorted(g):
        if v not in index:
            visit(v)
    return out


def test_no_import_cycle():
    cycles = _cycles(_graph())
    assert not cycles, f"import cycles: {cycles}"


def test_the_cycle_finder_finds_a_cycle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


@pytest.mark.parametrize("layer, forbidden", [
    ("occlu.core", ("occlu.formats", "occlu.pipeline", "occlu.visibility", "solver", "cli")),
    ("occlu", ("solver", "cli")),
    ("solver", ("cli", "occlu.pipeline", "occlu.visibility", "occlu.body")),
])
def test_layers_import_only_downwards(layer, forbidden):
    bad = []
    for mod, path in MODULES.items():
        if mod != layer and not mod.startswith(layer + "."):
            continue
        for target, _ in _imports(mod, path):
            if any(target == f or target.startswith(f + ".") for f in forbidden):
                bad.append(f"{mod} -> {target}")
    assert not bad, "\n".join(bad)
