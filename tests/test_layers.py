"""The package imports flow one way: every module imports only from its own layer or the layers below.

The layers, lowest first (docs/architecture.md): models → leaves → what the
animator specifies → the maths → transcription → codegen → solvers → output →
scenario → batch → cli. Every ``import`` counts, including those inside functions
(a lazy import is an import), and there is no exception: ``problem.compile()``
reaches codegen through a hook that codegen fills (``ocp.problem.register_compiler``).
Within a layer any import is allowed, but no chain of imports may come back to where
it started (a cycle).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

LAYERS = [
    ["models"],
    ["ocp.errors", "ocp._files", "ocp._checks", "ocp._buffers", "ocp.solution", "ocp.trajectory"],
    ["ocp.controls", "ocp.scaling", "ocp.keyframes", "ocp.shapes"],
    ["ocp.objective", "ocp.adjoint", "ocp.rollout", "ocp.problem"],
    ["ocp.transcription"],
    ["ocp.codegen"],
    ["ocp.solvers", "ocp.solve", "ocp.coarse_to_fine"],
    ["ocp.export", "ocp.plotting"],
    ["ocp.scenario"],
    ["ocp.batch"],
    ["ocp.cli", "ocp.__main__"],
]
FACADES = {"ocp"}  # ocp/__init__.py re-exports the whole API


def _modules() -> dict[str, Path]:
    out = {}
    for package in ("ocp", "models"):
        for path in sorted((ROOT / package).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = path
    return out


MODULES = _modules()


def _resolve(importer: str, path: Path, node: ast.AST) -> list[str]:
    """The project modules an import statement of ``importer`` loads."""
    package = importer if path.name == "__init__.py" else importer.rpartition(".")[0]
    if isinstance(node, ast.Import):
        names = [a.name for a in node.names]
    else:
        if node.level:
            base = package.split(".")
            base = base[:len(base) - node.level + 1]
            stem = ".".join(base + ([node.module] if node.module else []))
        else:
            stem = node.module or ""
        names = [f"{stem}.{a.name}" if f"{stem}.{a.name}" in MODULES else stem for a in node.names]
    found = []
    for name in names:
        while name and name not in MODULES:
            name = name.rpartition(".")[0]
        if name and name != importer:
            found.append(name)
    return found


def _imports() -> dict[str, set[str]]:
    graph = {}
    for name, path in MODULES.items():
        tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
        graph[name] = {m for node in ast.walk(tree) if isinstance(node, (ast.Import, ast.ImportFrom))
                       for m in _resolve(name, path, node)}
    return graph


def _layer(module: str) -> int:
    for k, layer in enumerate(LAYERS):
        if any(module == p or module.startswith(p + ".") for p in layer):
            return k
    raise AssertionError(f"{module} is in no layer: add it to tests/test_layers.py and docs/architecture.md")


GRAPH = _imports()


@pytest.mark.parametrize("module", sorted(set(MODULES) - FACADES))
def test_no_upward_import(module):
    upward = sorted(m for m in GRAPH[module] if m not in FACADES and _layer(m) > _layer(module))
    assert not upward, f"{module} (layer {_layer(module)}) imports from higher layers: {upward}"


def test_models_import_nothing_from_ocp():
    bad = {m: sorted(d for d in deps if d.startswith("ocp")) for m, deps in GRAPH.items() if m.startswith("models")}
    assert not any(bad.values()), bad


def test_only_the_facade_imports_the_facade():
    users = sorted(m for m, deps in GRAPH.items() if "ocp" in deps and m not in FACADES)
    assert not users, f"modules importing the ocp package itself (import the module you need): {users}"


def test_no_import_cycle():
    state, stack = {}, []

    def visit(m):
        state[m] = "open"
        stack.append(m)
        for d in sorted(GRAPH[m] - FACADES):
            if state.get(d) == "open":
                raise AssertionError("import cycle: " + " → ".join(stack[stack.index(d):] + [d]))
            if d not in state:
                visit(d)
        stack.pop()
        state[m] = "done"

    for m in sorted(GRAPH):
        if m not in state:
            visit(m)

