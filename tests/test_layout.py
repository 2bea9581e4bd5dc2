"""The package's shape: no import cycles (deferred imports included), no imports of another module's
private names, and nothing in the library that points outside the installed package."""
import ast
import re
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "lqh"


def _modules():
    for path in sorted(PKG.rglob("*.py")):
        parts = path.relative_to(PKG.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        yield name, path


MODULES = dict(_modules())


def _resolve(module, node):
    """The absolute module an ImportFrom names, seen from ``module``."""
    if node.level == 0:
        return node.module
    base = module.split(".")
    is_pkg = MODULES[module].name == "__init__.py"
    base = base if is_pkg else base[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def _imports(module):
    """(imported module, names) for every import in ``module``, at any depth (deferred ones too)."""
    tree = ast.parse(MODULES[module].read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield a.name, ()
        elif isinstance(node, ast.ImportFrom):
            target = _resolve(module, node)
            names = [a.name for a in node.names]
            attrs = [n for n in names if f"{target}.{n}" not in MODULES]
            if attrs:                    # "from pkg import mod" depends on pkg.mod, not on what pkg re-exports
                yield target, attrs
            for n in names:
                if f"{target}.{n}" in MODULES:
                    yield f"{target}.{n}", ()


def _graph():
    graph = {}
    for module in MODULES:
        deps = set()
        for target, _ in _imports(module):
            while target and target not in MODULES:     # "lqh.core.mesh.X" -> the module that holds it
                target = target.rpartition(".")[0]
            if target and target != module and target.startswith("lqh"):
                deps.add(target)
        graph[module] = deps
    return graph


def _cycles(graph):
    """Strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph[v]:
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


def _is_package_of(pkg, module):
    return module == pkg or module.startswith(pkg + ".")


def test_the_import_graph_is_acyclic():
    graph = _graph()
    # a package's __init__ re-exports its modules; importing the package from its own modules is a cycle
    cycles = _cycles(graph)
    assert not cycles, "import cycles: " + "; ".join(" <-> ".join(c) for c in cycles)


def test_the_cycle_finder_finds_a_cycle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


def test_no_module_imports_another_modules_private_names():
    bad = []
    for module in MODULES:
        for target, names in _imports(module):
            if not target.startswith("lqh") or target == module:
                continue
            private = [n for n in names if n.startswith("_") and not n.startswith("__")]
            # a private module of one's own package is fine to import from (lqh.solvers._kernels_np
            # from lqh.solvers.local); a private *name* of another module is not
            if private:
                bad.append(f"{module}: from {target} import {', '.join(private)}")
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize("module", sorted(MODULES))
def test_library_code_points_nowhere_outside_the_package(module):
    text = MODULES[module].read_text()
    assert not re.search(r"parents\[\d\]|\.\./shared|\"shared\"|'shared'", text), \
        f"{module} builds a path outside the installed package"
    assert not re.search(r"parent\.parent\s*/\s*['\"]assets", text), f"{module} reads the repository's assets/"
