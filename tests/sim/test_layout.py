"""The layout is the architecture: the package graph points one way, no module import circle,
no long function in the simulator and the camera geometry (an ``ast`` walk of the sources)."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2] / "geomap"
MAX_LINES = 80
# the frame and element types: the one data module a leaf or the simulator reads (geomap.data
# imports its other submodules lazily, so this pulls in no dataset code)
FRAME_TYPES = "geomap.data.elements"
FORBIDDEN = {  # package -> packages it must not import
    "render": {"bev", "sim", "data", "metrics", "model", "engine", "cli"},
    "bev": {"sim", "data", "metrics", "model", "engine", "cli"},
    "metrics": {"bev", "sim", "data", "model", "engine", "cli"},
    "sim": {"data", "metrics", "model", "engine", "cli"},
}


def module_name(path: Path) -> str:
    parts = ("geomap",) + path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {module_name(p): p for p in sorted(ROOT.rglob("*.py"))}


def imports(path: Path) -> set:
    """The geomap modules a source file imports (function-level imports too);
    ``from package import submodule`` names the submodule."""
    name = module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    tree = ast.parse(path.read_text())
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.startswith("geomap")}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[:len(package.split(".")) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if not target.startswith("geomap"):
                continue
            subs = {f"{target}.{a.name}" for a in node.names if f"{target}.{a.name}" in MODULES}
            out |= subs if subs and len(subs) == len(node.names) else {target} | subs
    return out


def package_of(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


def test_the_walk_sees_the_known_edges():
    """The checker itself: known imports are found (relative, absolute, function-level)."""
    assert "geomap.bev.rig" in imports(MODULES["geomap.sim.relief"])
    assert "geomap.sim.scene" in imports(MODULES["geomap.sim.camera"])
    assert "geomap.sim" in imports(MODULES["geomap.engine.inputs"])  # inside a method
    assert package_of("geomap.sim.lidar") == "sim"


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_packages_point_one_way(package):
    bad = sorted((m, t) for m, p in MODULES.items() if package_of(m) == package for t in imports(p)
                 if package_of(t) in FORBIDDEN[package] and t != FRAME_TYPES)
    assert not bad, f"{package} imports what it must not: {bad}"


def test_bev_does_not_import_sim_when_imported():
    """bev's lazy names: importing geomap.bev (all of its modules) loads nothing of geomap.sim."""
    import subprocess
    import sys

    code = ("import sys, geomap.bev, geomap.bev.export3d, geomap.bev.gkt, geomap.bev.sca, geomap.bev.augment; "
            "print(sorted(m for m in sys.modules if m.startswith('geomap.sim')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         cwd=ROOT.parent).stdout.strip()
    assert out == "[]"


def _cycles(graph: dict) -> list:
    """Strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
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


def test_cycles_finder():
    assert _cycles({"a": {"b"}, "b": {"a"}, "c": {"a"}}) == [["a", "b"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_circle():
    """No circle among geomap's modules, counting the imports inside functions too."""
    graph = {m: {t for t in imports(p) if t in MODULES and t != m} for m, p in MODULES.items()}
    assert _cycles(graph) == []


@pytest.mark.parametrize("package", sorted(d.name for d in ROOT.iterdir() if (d / "__init__.py").exists()))
def test_no_function_over_80_lines(package):
    long = []
    for path in sorted((ROOT / package).rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = node.end_lineno - node.lineno + 1
                if n > MAX_LINES:
                    long.append(f"{path.name}:{node.name} ({n} lines)")
    assert not long, long
