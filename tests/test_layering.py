"""The package's layering, read from the source with ``ast`` (see ARCHITECTURE.md).

Rules enforced here:

1. Dependencies point one way: a module may import only modules of its own layer or of
   lower layers (:data:`LAYERS`); nothing outside ``cmdlib.cli`` imports the command line;
   no computation module imports ``cmdlib.plots``.  Imports inside one layer form no cycle.
2. Imports sit at the top of each module: a function may import lazily only the optional
   heavy third-party libraries of :data:`LAZY_OK`, never a ``cmdlib`` module.  A deferred
   import (:mod:`cmdlib.lazy`: ``lazy.module("cmdlib.x")``, ``lazy.attach(..., {"name":
   "cmdlib.x:name"})``) counts as an import of the module named by its string literal, so
   deferred imports obey the same rules.
3. No module over :data:`MAX_MODULE_LINES` lines, no function over :data:`MAX_FUNCTION_LINES`
   lines of code (its docstring not counted).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "cmdlib"

#: Layer of each top-level part of the package (lower may be imported by higher).
LAYERS = {
    "paper": 0, "report": 0, "validate": 0, "blas": 0, "lazy": 0,
    "params": 1, "cache": 1,
    "model": 2,
    "qp": 3, "sets": 3, "controller": 3,
    "closedloop": 4,
    "analysis": 5, "export": 5,
    "plots": 6,
    "cli": 7, "__main__": 7,
}
#: Third-party libraries a function may import lazily (optional or slow to import).
LAZY_OK = {"cvxpy", "ipywidgets", "tqdm", "IPython", "distributed", "dask", "shapely",
           "matplotlib", "sympy", "control"}
MAX_MODULE_LINES = 800
MAX_FUNCTION_LINES = 80


def _modules():
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE.parent).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        yield ".".join(parts), path


MODULES = dict(_modules())


def _part(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


def _resolve(module: str, path: Path, node: ast.ImportFrom) -> list[str]:
    if node.level:
        base = module.split(".")
        if path.name != "__init__.py":
            base = base[:-1]
        base = base[: len(base) - (node.level - 1)]
        target = ".".join(base + ([node.module] if node.module else []))
    else:
        target = node.module or ""
    names = [f"{target}.{a.name}" for a in node.names]
    # "from cmdlib.x import y": y is a module when cmdlib.x.y exists, else a name of cmdlib.x
    return [n if n in MODULES else target for n in names]


def _deferred(call: ast.Call) -> list[str]:
    """Modules named by a ``lazy.module(...)`` / ``lazy.attach(...)`` call (cmdlib.lazy)."""
    func = call.func
    if not (isinstance(func, ast.Attribute) and isinstance(func.value, ast.Name) and func.value.id == "lazy"
            and func.attr in ("module", "attach")):
        return []
    literals = [n.value for arg in call.args for n in ast.walk(arg)
                if isinstance(n, ast.Constant) and isinstance(n.value, str)]
    return [s.partition(":")[0] for s in literals if s == "cmdlib" or s.startswith("cmdlib.")]


def _imports(module: str, path: Path):
    """(imported module, line, inside a function) for every import of ``module``, deferred ones included."""
    tree = ast.parse(path.read_text(), filename=str(path))
    out = []
    names = {}  # module-level constant name -> its value node (lazy.attach(__name__, _FRONT_DOOR))
    for node in tree.body:
        if isinstance(node, ast.Assign) and len(node.targets) == 1 and isinstance(node.targets[0], ast.Name):
            names[node.targets[0].id] = node.value

    def visit(node, in_function):
        for child in ast.iter_child_nodes(node):
            inner = in_function or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef))
            if isinstance(child, ast.Import):
                out.extend((a.name, child.lineno, in_function) for a in child.names)
            elif isinstance(child, ast.ImportFrom):
                out.extend((t, child.lineno, in_function) for t in _resolve(module, path, child))
            elif isinstance(child, ast.Call):
                call = ast.Call(child.func, [names.get(a.id, a) if isinstance(a, ast.Name) else a
                                             for a in child.args], [])
                out.extend((t, child.lineno, in_function) for t in _deferred(call))
            visit(child, inner)

    visit(tree, False)
    return out


def _internal_edges():
    edges = {}
    for module, path in MODULES.items():
        edges[module] = {(t, line) for t, line, _ in _imports(module, path)
                         if t == "cmdlib" or t.startswith("cmdlib.")}
    return edges


def test_every_part_has_a_layer():
    parts = {_part(m) for m in MODULES} - {""}
    assert parts <= set(LAYERS), f"modules without a layer in LAYERS: {sorted(parts - set(LAYERS))}"


def test_dependencies_point_one_way():
    bad = []
    for module, targets in _internal_edges().items():
        src = _part(module)
        if not src:  # cmdlib/__init__.py: the curated front door may import any layer but the CLI
            bad += [f"{module} imports {t}" for t, _ in targets if _part(t) in ("cli", "__main__")]
            continue
        for target, line in targets:
            dst = _part(target)
            if not dst:
                bad.append(f"{module}:{line} imports the package root ({target}); import the module")
            elif LAYERS[dst] > LAYERS[src]:
                bad.append(f"{module}:{line} (layer {LAYERS[src]}) imports {target} (layer {LAYERS[dst]})")
    assert not bad, "upward imports:\n" + "\n".join(sorted(bad))


def test_no_import_cycles():
    graph = {m: {t for t, _ in ts if t in MODULES and t != m} for m, ts in _internal_edges().items()}
    # a package __init__ re-exporting its submodules is not a cycle with them
    graph = {m: {t for t in ts if not m.startswith(t + ".")} for m, ts in graph.items()}
    state, cycles = {}, []

    def dfs(node, stack):
        state[node] = 1
        stack.append(node)
        for nxt in graph.get(node, ()):
            if state.get(nxt) == 1:
                cycles.append(" -> ".join(stack[stack.index(nxt):] + [nxt]))
            elif nxt not in state:
                dfs(nxt, stack)
        stack.pop()
        state[node] = 2

    for m in graph:
        if m not in state:
            dfs(m, [])
    assert not cycles, "import cycles:\n" + "\n".join(cycles)


def test_imports_at_the_top():
    bad = []
    for module, path in MODULES.items():
        for target, line, in_function in _imports(module, path):
            if in_function and target.split(".")[0] not in LAZY_OK:
                bad.append(f"{module}:{line} imports {target} inside a function")
    assert not bad, "function-local imports:\n" + "\n".join(bad)


def test_module_sizes():
    big = {m: n for m, p in MODULES.items() if (n := len(p.read_text().splitlines())) > MAX_MODULE_LINES}
    assert not big, f"modules over {MAX_MODULE_LINES} lines: {big}"


def _code_lines(fn: ast.FunctionDef) -> int:
    n = fn.end_lineno - fn.lineno + 1
    body = fn.body
    if body and isinstance(body[0], ast.Expr) and isinstance(getattr(body[0], "value", None), ast.Constant) \
            and isinstance(body[0].value.value, str):
        n -= body[0].end_lineno - body[0].lineno + 1
    return n


def test_function_sizes():
    long = []
    for module, path in MODULES.items():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and _code_lines(node) > MAX_FUNCTION_LINES:
                long.append(f"{module}:{node.lineno} {node.name} ({_code_lines(node)} lines)")
    assert not long, f"functions over {MAX_FUNCTION_LINES} lines of code:\n" + "\n".join(long)


@pytest.mark.parametrize("rule", ["upward", "lazy", "deferred", "deferred-in-function", "attach"])
def test_the_checks_can_fail(tmp_path, rule):
    """The import reader finds an upward import, a function-local cmdlib import and deferred imports."""
    src = {"upward": "from cmdlib.cli import main\n",
           "lazy": "def f():\n    from cmdlib import model\n    return model\n",
           "deferred": "from cmdlib import lazy\ncli = lazy.module('cmdlib.cli')\n",
           "deferred-in-function": "from cmdlib import lazy\ndef f():\n    return lazy.module('cmdlib.model')\n",
           "attach": "from cmdlib import lazy\nN = {'main': 'cmdlib.cli:main'}\n_g, _d = lazy.attach(__name__, N)\n",
           }[rule]
    path = tmp_path / "probe.py"
    path.write_text(src)
    found = [f for f in _imports("cmdlib.params.probe", path) if f[0] != "cmdlib"]
    if rule in ("upward", "deferred", "attach"):
        assert found and found[-1][0].startswith("cmdlib.cli") and found[-1][2] is False, found
    else:
        assert found and found[-1][2] is True, found
