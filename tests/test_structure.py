"""Package structure: the data path is one way, the layers of docs/architecture.md hold.

Every ``import`` and ``from ... import`` in the package is read with :mod:`ast`,
including imports deferred inside functions (a deferred import still makes a cycle of
dependencies; it only hides it from the interpreter). An edge goes from a module to the
module it names (a ``from pkg import name`` where ``pkg.name`` is a module goes to that
module). Parent-package ``__init__`` files run on import but are not edges here.

Beyond cycles: every edge between subpackages points down the layers of
``docs/architecture.md`` (:data:`LAYERS`), no module imports another module's private
name, no module chooses a matplotlib backend at import, and the face ``tiltcas`` loads
its names lazily.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

import tiltcas

ROOT = Path(tiltcas.__file__).resolve().parent


def _modules() -> dict[str, Path]:
    mods = {}
    for path in ROOT.rglob("*.py"):
        rel = path.relative_to(ROOT.parent).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        mods[".".join(parts)] = path
    return mods


def _edges(mods: dict[str, Path]) -> dict[str, set[str]]:
    edges: dict[str, set[str]] = {m: set() for m in mods}
    for mod, path in mods.items():
        package = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    up = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                    base = ".".join(up + ([base] if base else []))
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in mods else base for a in node.names]
            for t in targets:
                while t and t not in mods:
                    t = t.rpartition(".")[0]
                if t and t != mod and t.startswith("tiltcas"):
                    edges[mod].add(t)
    return edges


def _cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(edges[v]):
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

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return out


def test_the_scanner_sees_a_known_edge():
    edges = _edges(_modules())
    assert "tiltcas.model.dynamics" in edges["tiltcas.model.feedback"]
    assert "tiltcas.model.rk4" in edges["tiltcas.codegen.functions"]


def test_no_import_cycles_among_tiltcas_modules():
    # The face (tiltcas/__init__.py) imports nothing at run time (its names load lazily,
    # its imports are for type checkers only), so it is no edge's source.
    assert _cycles({**_edges(_modules()), "tiltcas": set()}) == []


def test_the_cycle_finder_finds_a_planted_cycle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


# --------------------------------------------------------------------------- layers
#: The layers of docs/architecture.md, from the ground up: a subpackage imports only lower rows.
LAYERS: tuple[tuple[str, ...], ...] = (
    ("errors",),
    ("outputs", "inputs", "budget", "processes", "progress", "text", "version"),
    ("figures",),
    ("model",),
    ("conditions",),
    ("codegen",),
    ("flight",),
    ("allocation",),
    ("track",),
    ("identify",),
    ("sweep",),
    ("overactuated",),
    ("report",),
    ("experiments",),
    ("cli",),
    ("__main__",),
)


def _layer_of(module: str) -> int:
    """The layer of a module (``tiltcas.flight.simulator`` -> the layer of ``flight``)."""
    top = module.split(".")[1]
    for k, row in enumerate(LAYERS):
        if top in row:
            return k
    raise AssertionError(f"{module}: its subpackage {top!r} is in no layer of LAYERS (docs/architecture.md)")


def _upward(edges: dict[str, set[str]]) -> list[tuple[str, str]]:
    """Edges that do not point down the layers (the face ``tiltcas`` is no edge's target)."""
    bad = []
    for a, targets in edges.items():
        if a == "tiltcas":
            continue
        for b in targets:
            if b == "tiltcas":  # the face: no module imports it (checked below)
                continue
            if a.split(".")[1] != b.split(".")[1] and _layer_of(b) >= _layer_of(a):
                bad.append((a, b))
    return sorted(bad)


def test_every_module_is_in_a_layer():
    for mod in _modules():
        if mod != "tiltcas":
            _layer_of(mod)


def test_imports_point_down_the_layers():
    assert _upward(_edges(_modules())) == []


def test_the_layer_check_finds_a_planted_upward_edge():
    edges = {
        "tiltcas.model.dynamics": {"tiltcas.flight.simulator"},
        "tiltcas.cli.x": {"tiltcas.model.params"},
    }
    assert _upward(edges) == [("tiltcas.model.dynamics", "tiltcas.flight.simulator")]


def _imports(path: Path) -> list[ast.ImportFrom]:
    return [n for n in ast.walk(ast.parse(path.read_text(), str(path))) if isinstance(n, ast.ImportFrom)]


def test_no_module_imports_the_face():
    mods = _modules()
    for mod, path in mods.items():
        for node in _imports(path):
            if node.module == "tiltcas" and node.level == 0:
                names = [a.name for a in node.names if f"tiltcas.{a.name}" not in mods]  # not subpackages
                assert names == [], f"{mod} imports {names} from the face (import them from their modules)"


# --------------------------------------------------------------------------- private names
def _private_imports(mods: dict[str, Path]) -> list[tuple[str, str]]:
    """``from M import _name`` across modules, where ``_name`` is not a module."""
    out = []
    for mod, path in mods.items():
        for node in _imports(path):
            if not (node.module or "").startswith("tiltcas"):
                continue
            for a in node.names:
                if (
                    a.name.startswith("_")
                    and not a.name.startswith("__")
                    and f"{node.module}.{a.name}" not in mods
                ):
                    out.append((mod, f"{node.module}.{a.name}"))
    return sorted(out)


def test_no_module_imports_another_modules_private_name():
    assert _private_imports(_modules()) == []


def test_the_private_name_check_finds_a_planted_import(tmp_path):
    (tmp_path / "m.py").write_text("from tiltcas.model.params import _nonnegative\n")
    assert _private_imports({"tiltcas.x.m": tmp_path / "m.py"}) == [
        ("tiltcas.x.m", "tiltcas.model.params._nonnegative")
    ]


# --------------------------------------------------------------------------- side effects
def _backend_choices(path: Path) -> list[int]:
    """Lines where a module calls ``matplotlib.use`` outside any function (at import)."""
    tree = ast.parse(path.read_text(), str(path))
    inside: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            inside.update(id(n) for n in ast.walk(node))
    return [
        node.lineno
        for node in ast.walk(tree)
        if isinstance(node, ast.Call)
        and id(node) not in inside
        and isinstance(node.func, ast.Attribute)
        and node.func.attr == "use"
        and isinstance(node.func.value, ast.Name)
        and node.func.value.id == "matplotlib"
    ]


def test_no_module_chooses_a_matplotlib_backend_at_import():
    found = {m: lines for m, p in _modules().items() if (lines := _backend_choices(p))}
    assert found == {}


def test_the_backend_check_finds_a_planted_call(tmp_path):
    (tmp_path / "m.py").write_text(
        "import matplotlib\nmatplotlib.use('Agg')\ndef f():\n    matplotlib.use('Agg')\n"
    )
    assert _backend_choices(tmp_path / "m.py") == [2]


# --------------------------------------------------------------------------- the face
def test_the_face_names_resolve_to_their_modules():
    import importlib

    face = tiltcas._FACE
    assert set(tiltcas.__all__) == {"__version__", *face} and len(tiltcas.__all__) == len(face) + 1
    for name, module in face.items():
        obj = getattr(tiltcas, name)
        assert obj is getattr(importlib.import_module(module), name), name
    assert set(face) <= set(dir(tiltcas))
    with pytest.raises(AttributeError, match="no attribute 'nonsense'"):
        tiltcas.nonsense  # noqa: B018


def test_import_tiltcas_is_lazy():
    code = (
        "import sys, tiltcas\n"
        "heavy = [m for m in ('casadi', 'numpy', 'matplotlib', 'scipy') if m in sys.modules]\n"
        "print(','.join(heavy))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""
