"""The package imports flow one way: every module imports only from its own layer or the layers below.

The layers, lowest first (docs/architecture.md): models → leaves → what the
animator specifies → the maths → transcription → codegen → solvers → output →
scenario → batch → cli. Every ``import`` counts, including those inside functions
(a lazy import is an import), and there is no exception: ``problem.compile()``
reaches codegen through a hook that codegen fills (``ocp.problem.register_compiler``).
Within a layer any import is allowed, but no chain of imports may come back to where
it started (a cycle); the scripts in benchmarks/ may not import each other in a cycle either.

The tree cannot regrow silently: no file in ``ocp/`` or ``models/`` over
:data:`MAX_FILE_LINES` lines, no class over :data:`MAX_CLASS_LINES`. And ``import ocp``
stays light: it does not import matplotlib, Dask or the other heavy optional
packages (:data:`NOT_AT_IMPORT`), which load where they are used.
"""

from __future__ import annotations

import ast
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

LAYERS = [
    ["models"],
    ["ocp.errors", "ocp._files", "ocp._signals", "ocp._checks", "ocp._buffers", "ocp.solution", "ocp.trajectory"],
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
MAX_FILE_LINES = 400
MAX_CLASS_LINES = 250
#: Packages that ``import ocp`` must not import (pictures, batches, USD, the L-BFGS-B path: where used).
NOT_AT_IMPORT = ("matplotlib", "dask", "distributed", "pxr", "PIL", "scipy.optimize")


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


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """The first import cycle of ``graph`` (module -> the modules it imports) as [a, b, …, a], or None."""
    state, stack = {}, []

    def visit(m):
        state[m] = "open"
        stack.append(m)
        for d in sorted(graph[m]):
            if state.get(d) == "open":
                return stack[stack.index(d):] + [d]
            if d not in state and (found := visit(d)):
                return found
        stack.pop()
        state[m] = "done"
        return None

    for m in sorted(graph):
        if m not in state and (found := visit(m)):
            return found
    return None


def test_no_import_cycle():
    cycle = _cycle({m: deps - FACADES for m, deps in GRAPH.items()})
    assert cycle is None, "import cycle: " + " → ".join(cycle or ())


def test_no_import_cycle_among_the_benchmarks():
    scripts = {path.stem: path for path in sorted((ROOT / "benchmarks").glob("*.py"))}
    graph = {}
    for name, path in scripts.items():
        tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
        names = {a.name for node in ast.walk(tree) if isinstance(node, ast.Import) for a in node.names}
        names |= {node.module for node in ast.walk(tree) if isinstance(node, ast.ImportFrom) and not node.level}
        graph[name] = {n for n in names if n in scripts and n != name}
    cycle = _cycle(graph)
    assert cycle is None, "import cycle among benchmarks/*.py: " + " → ".join(cycle or ())


@pytest.mark.parametrize("folder", ["benchmarks", "examples", "tests"])
def test_scripts_import_only_what_the_packages_have(folder):
    """Every ``from ocp… / models… import name`` in the scripts names a module or an attribute that exists
    (a module that moved, say ``models.cloth_forces``, fails here, not when a benchmark is next run)."""
    import importlib

    missing = []
    for path in sorted((ROOT / folder).glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
            if isinstance(node, ast.Import):
                pairs = [(a.name, None) for a in node.names]
            elif isinstance(node, ast.ImportFrom) and not node.level and node.module:
                pairs = [(node.module, a.name) for a in node.names]
            else:
                continue
            for module, name in pairs:
                if module.split(".")[0] not in ("ocp", "models"):
                    continue
                try:
                    found = importlib.import_module(module)
                    if name is not None and not hasattr(found, name):
                        importlib.import_module(f"{module}.{name}")
                except ImportError:
                    missing.append(f"{path.relative_to(ROOT)}:{node.lineno}: {module}" + (f" {name}" if name else ""))
    assert not missing, f"imports that no longer resolve: {missing}"


def _sources():
    return sorted(p for package in ("ocp", "models") for p in (ROOT / package).rglob("*.py"))


def test_no_file_too_long():
    long = {str(p.relative_to(ROOT)): n for p in _sources()
            if (n := len(p.read_text(encoding="utf-8").splitlines())) > MAX_FILE_LINES}
    assert not long, f"files over {MAX_FILE_LINES} lines (split them by concept): {long}"


def test_no_class_too_long():
    long = {}
    for path in _sources():
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
            if isinstance(node, ast.ClassDef) and node.end_lineno - node.lineno + 1 > MAX_CLASS_LINES:
                long[f"{path.relative_to(ROOT)}:{node.name}"] = node.end_lineno - node.lineno + 1
    assert not long, f"classes over {MAX_CLASS_LINES} lines (split them by concept): {long}"


def test_import_ocp_leaves_heavy_optional_packages_alone():
    """In a fresh interpreter ``import ocp`` imports none of NOT_AT_IMPORT; ``ocp.plotting`` then loads matplotlib."""
    code = ("import json, sys; import ocp; before = sorted(m for m in {names} if m in sys.modules); "
            "ocp.plotting.save_pictures; print(json.dumps([before, 'matplotlib' in sys.modules]))")
    env = os.environ | {"PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.run([sys.executable, "-c", code.format(names=list(NOT_AT_IMPORT))], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    loaded, plotting_loads_matplotlib = json.loads(proc.stdout.strip().splitlines()[-1])
    assert loaded == [], f"import ocp imports {loaded}: import them where they are used"
    assert plotting_loads_matplotlib
