"""Standalone C export: a problem's rollout, φ and dφ/du as a ``.c``/``.h`` pair with an example.

:func:`export` writes the four :class:`ocp.problem.ProblemFunctions` of
``problem.graph`` as self-contained C (only ``math.h``), plus an example
program, a data file with u and p, a Makefile and a README, rendered from the
files in ``ocp/codegen/templates/`` (package data). Placeholders there are
``@NAME@``-style upper-case words between ``@``.
"""

from __future__ import annotations

import re
from importlib import resources
from pathlib import Path

import casadi as ca
import numpy as np

from ..problem import KeyframeProblem
from .compile import code_generator, unsupported_parts

__all__ = ["export"]

_IDENTIFIER = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")
_PLACEHOLDER = re.compile(r"@([A-Z][A-Z0-9_]*)@")


def _template(name: str) -> str:
    return resources.files(__package__).joinpath("templates", name).read_text(encoding="utf-8")


def _render(name: str, **values) -> str:
    """The template ``name`` with each ``@KEY@`` replaced by ``values["KEY"]``; every placeholder must be given."""
    return _PLACEHOLDER.sub(lambda m: str(values[m.group(1)]), _template(name))


def _renamed(f: ca.Function, name: str) -> ca.Function:
    """``f`` under another name, its graph inlined (so no extra call layer)."""
    args = f.mx_in()
    return ca.Function(name, args, f.call(args, True, False), f.name_in(), f.name_out())


def _writable_folder(folder) -> Path:
    path = Path(folder).expanduser()
    if path.exists() and not path.is_dir():
        raise ValueError(f"export folder {str(path)!r} exists and is not a folder; give a folder path")
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = path / ".keyframe-ocp-probe"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise ValueError(f"cannot write to the export folder {str(path)!r}: {exc.strerror or exc}; "
                         "give a writable folder") from None
    return path


def export(problem: KeyframeProblem, folder, u=None, *, name: str = "keyframe") -> dict[str, Path]:
    """Write standalone C for ``problem`` into ``folder`` (created if needed).

    Files (``<name>`` defaults to "keyframe"; existing files of these names are overwritten):

    * ``<name>.c``, ``<name>.h`` — self-contained C (only ``math.h``), with
      ``<name>_simulate(u, p) -> Q``, ``<name>_objective(u, p) -> phi``,
      ``<name>_objective_gradient(u, p) -> (phi, grad)`` and
      ``<name>_keyframe_errors(Q, p) -> errors`` in CasADi's calling convention.
    * ``main.c`` — an example that reads u and p from the data file, calls the
      rollout and objective+gradient and prints φ, a few entries of dφ/du and
      the final state of particle 0, as ``name = value`` lines.
    * ``<name>_data.txt`` — "n_controls n_parameters" on the first line, then
      u (n_controls values) and p (n_parameters values), one per line, exact
      (17 significant digits).
    * ``Makefile`` and ``README.md`` — how to build and run it; the README lists
      this problem's sizes, control map and parameter layout.

    Parameters
    ----------
    problem : an :class:`ocp.KeyframeProblem` (compiled or not: its ``graph`` is exported).
    folder : output folder.
    u : controls written to the data file, shaped ``problem.u_shape`` or flat
        (default zeros).
    name : C identifier prefixing the files and every exported symbol.

    Returns
    -------
    dict of file role ("source", "header", "main", "data", "makefile", "readme") to path.
    """
    if not isinstance(problem, KeyframeProblem):
        raise TypeError(f"export needs an ocp.KeyframeProblem, got {type(problem).__name__}")
    if not isinstance(name, str) or not _IDENTIFIER.match(name):
        raise ValueError(f"name must be a C identifier (letters, digits, _; not starting with a digit), got {name!r}")
    if not isinstance(folder, (str, Path)):
        raise TypeError(f"folder must be a path (str or pathlib.Path), got {type(folder).__name__}")
    u = problem.flat_u(u)
    cg = code_generator(f"{name}.c", with_header=True)
    graph = problem.graph
    for f in (graph.simulate, graph.objective, graph.objective_gradient, graph.keyframe_errors):
        cg.add(_renamed(f, f"{name}_{f.name()}"))
    unsupported = unsupported_parts(cg.dump())
    if unsupported:
        raise ValueError(f"CasADi cannot generate C for part of this problem ({unsupported}); the "
                         "export would not compile. For a cloth, use linear_solver='cg' (the default) or 'qr'.")
    path = _writable_folder(folder)
    cg.generate(str(path) + "/")
    files = {"source": path / f"{name}.c", "header": path / f"{name}.h", "main": path / "main.c",
             "data": path / f"{name}_data.txt", "makefile": path / "Makefile", "readme": path / "README.md"}
    p = np.asarray(problem.parameters, float)
    lines = [f"{u.size} {p.size}"] + [repr(float(x)) for x in u] + [repr(float(x)) for x in p]
    files["data"].write_text("\n".join(lines) + "\n", encoding="utf-8")
    files["main"].write_text(_render("main.c", NAME=name), encoding="utf-8")
    files["makefile"].write_text(_render("Makefile", NAME=name), encoding="utf-8")
    files["readme"].write_text(_readme(problem, name), encoding="utf-8")
    return files


def _readme(problem: KeyframeProblem, name: str) -> str:
    L = problem.layout
    rows = [f"| q_0 = [x_0; v_0] | {L.q0.start} | {L.n_state} |",
            f"| α | {L.alpha} | 1 |",
            f"| β (smoothness) | {L.smoothness} | 1 |" if problem.smoothness > 0 else
            f"| β (smoothness: compiled out, this problem has β = 0; φ is NaN for β ≠ 0, export a problem "
            f"with β > 0 to vary it) | {L.smoothness} | 1 |",
            f"| weights w_1…w_K | {L.weights.start} | {L.n_keyframes} |"]
    for k, kf in enumerate(problem.keyframes):
        s = L.target(k)
        rows.append(f"| target of keyframe {k + 1} ({type(kf).__name__}, step {kf.step}) | {s.start} | "
                    f"{s.stop - s.start} |")
    return _render(
        "README.md", NAME=name, PROBLEM=repr(problem), N_CONTROLS=problem.n_controls, N_P=L.size,
        N_STATE=L.n_state, N_STEPS=problem.n_steps, N_COLS=problem.n_steps + 1,
        U_SHAPE=" × ".join(map(str, problem.u_shape)), CONTROLS=type(problem.controls).__name__,
        N_KEYFRAMES=L.n_keyframes, LAYOUT="\n".join(rows), CASADI=ca.__version__)
