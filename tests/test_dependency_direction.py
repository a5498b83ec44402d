"""Which package may import which, read from the source with `ast` (every import, also those inside functions).

- `mvss_geo` (the core) imports neither torch nor `adapt`, and reaches pose sources only by name through
  the registry: `odometry.registry` is the one `odometry` module it may import.
- `odometry` imports neither torch nor `adapt` (learned backends plug in through entry points).
- No import cycle among the modules of `mvss_geo`, `odometry` and `adapt`.
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("mvss_geo", "odometry", "adapt")


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def modules() -> dict[str, Path]:
    return {module_name(p): p for pkg in PACKAGES for p in sorted((ROOT / pkg).rglob("*.py"))}


def imports_of(path: Path, name: str) -> list[tuple[int, str]]:
    """(line, imported module) of every import statement in the file, relative imports resolved.
    `from X import Y` yields X.Y where that is a module of the project, else X."""
    known = modules()
    is_pkg = path.name == "__init__.py"
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = name.split(".") if is_pkg else name.split(".")[:-1]
                anchor = anchor[: len(anchor) - (node.level - 1)]
                base = ".".join(anchor + ([base] if base else []))
            for a in node.names:
                sub = f"{base}.{a.name}"
                out.append((node.lineno, sub if sub in known else base))
    return out


def forbidden_for_core(target: str) -> bool:
    top = target.split(".")[0]
    if top in ("torch", "torchvision", "adapt"):
        return True
    return top == "odometry" and target != "odometry.registry"


def test_core_imports_neither_torch_nor_adapt_nor_odometry_internals():
    bad = [f"{p.relative_to(ROOT)}:{line}: {target}" for name, p in modules().items() if name.startswith("mvss_geo")
           for line, target in imports_of(p, name) if forbidden_for_core(target)]
    assert not bad, "mvss_geo must not import these (pose sources: odometry.registry by name):\n" + "\n".join(bad)


def test_odometry_imports_neither_torch_nor_adapt():
    bad = [f"{p.relative_to(ROOT)}:{line}: {target}" for name, p in modules().items() if name.startswith("odometry")
           for line, target in imports_of(p, name) if target.split(".")[0] in ("torch", "adapt")]
    assert not bad, "\n".join(bad)


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of the directed graph as [a, b, ..., a], or None."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(n: str) -> list[str] | None:
        state[n] = 1
        stack.append(n)
        for m in sorted(graph.get(n, ())):
            if state.get(m) == 1:
                return stack[stack.index(m):] + [m]
            if m not in state and (found := visit(m)):
                return found
        stack.pop()
        state[n] = 2
        return None

    for n in sorted(graph):
        if n not in state and (found := visit(n)):
            return found
    return None


def import_graph() -> dict[str, set[str]]:
    """Module -> project modules it imports (a package's `__init__` counts as the package's module)."""
    mods = modules()
    return {name: {t for _, t in imports_of(p, name) if t in mods and t != name} for name, p in mods.items()}


def test_find_cycle_finds_one():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set(), "c": {"a", "b"}}) is None


def test_no_import_cycle():
    cycle = find_cycle(import_graph())
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


@pytest.mark.parametrize("target, bad", [("torch.nn", True), ("adapt.checkpoint", True), ("odometry.icp", True),
                                         ("odometry", True), ("odometry.registry", False), ("numpy", False)])
def test_core_rule(target, bad):
    assert forbidden_for_core(target) is bad
