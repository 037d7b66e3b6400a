"""The package's import graph against its layers: every import (module-level or inside a function) of a module
of a higher layer, and every cycle of imports — deferred ones (inside a function) counted too: an import moved into
a function still makes two modules that cannot be understood, tested or moved apart. `python scripts/import_layers.py`
prints the report (exit 1 when there is either); tests/test_layers.py runs the same check.

Layers, lowest first (docs/architecture.md): a module imports only from its own layer or lower ones.
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
LAYERS: tuple[tuple[str, ...], ...] = (
    ("__init__", "errors", "runtime", "config", "claims", "run_folder"),
    ("envs",),
    ("policies",),
    ("settings", "data"),
    ("rollout",),
    ("agent",),
    ("training", "collect", "channels", "peers"),
    ("evaluation",),
    ("sweep",),
    ("cli",),
)
LAYER = {part: i for i, parts in enumerate(LAYERS) for part in parts}


def modules() -> dict[str, Path]:
    """Every module of the package: dcwm_pipeline/**.py, and cli/ (installed as dcwm_pipeline.cli)."""
    found = {}
    for base, prefix in ((ROOT / "dcwm_pipeline", "dcwm_pipeline"), (ROOT / "cli", "dcwm_pipeline.cli")):
        for path in sorted(base.rglob("*.py")):
            parts = list(path.relative_to(base).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            found[".".join([prefix, *parts])] = path
    return found


def layer_of(module: str) -> int:
    parts = module.split(".")
    return LAYER[parts[1] if len(parts) > 1 else "__init__"]


def imports(module: str, path: Path, known: set[str]) -> list[tuple[str, int, bool]]:
    """(imported module, line, at module level) for each import of a package module in `path`."""
    tree = ast.parse(path.read_text(), str(path))
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    top = {id(node) for node in tree.body}
    for node in tree.body:  # `if TYPE_CHECKING:` blocks hold annotations only
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            top.discard(id(node))
            for inner in ast.walk(node):
                inner._typing_only = True  # type: ignore[attr-defined]
    found: dict[tuple[str, int], bool] = {}
    for node in ast.walk(tree):
        if getattr(node, "_typing_only", False):
            continue
        names: list[str] = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(anchor + ([base] if base else []))
            names = [f"{base}.{a.name}" if f"{base}.{a.name}" in known else base for a in node.names]
        for name in names:
            while name and name not in known:
                name = name.rpartition(".")[0]
            if name and name != module:
                found[(name, node.lineno)] = id(node) in top
    return [(name, line, at_top) for (name, line), at_top in found.items()]


def check() -> tuple[list[str], list[list[str]], dict[str, set[str]]]:
    """(upward imports, import cycles, the import graph: module-level and deferred imports alike)."""
    mods = modules()
    known = set(mods)
    upward, graph = [], {m: set() for m in mods}
    for module, path in mods.items():
        for target, line, _at_top in imports(module, path, known):
            if layer_of(target) > layer_of(module):
                upward.append(
                    f"{path.relative_to(ROOT)}:{line}: {module} (layer {layer_of(module)}) imports {target} (layer "
                    f"{layer_of(target)})"
                )
            graph[module].add(target)
    return upward, cycles(graph), graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan's algorithm), each a cycle of imports."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    sys.setrecursionlimit(10_000)
    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def main() -> int:
    upward, circles, graph = check()
    edges = sum(len(v) for v in graph.values())
    print(
        f"{len(graph)} modules, {edges} imports between them (module-level or deferred); layers: "
        + " → ".join("/".join(parts) for parts in LAYERS)
    )
    print(f"upward imports: {len(upward)}")
    for line in upward:
        print(f"  {line}")
    print(f"import cycles: {len(circles)}")
    for circle in circles:
        print(f"  {' ↔ '.join(circle)}")
    return 1 if upward or circles else 0


if __name__ == "__main__":
    sys.exit(main())
