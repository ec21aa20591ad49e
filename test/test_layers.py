"""The layers of BRIEF.md / issue 9, read from the package's own imports (ast, every import
statement, also those inside functions): layers only look down, no cycles, ROS only in nodes.

    errors, units, files                 (no mkm_ros imports but errors)
    model/  signals/                     (numpy/scipy only)
    metrics/  data/  config              (data may use signals; config may use model)
    fitting/
    diagnosis/
    reporting/  logging/
    cli/  nodes/  __main__               (fronts; neither imports the other)

And the house rules of issue 9 on every Python file of mkm_ros/, test/, benchmarks/ and launch/
(ast again): a file has fewer than 500 lines, a function or method at most 80.
"""
import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / 'mkm_ros'
LAYERS = (
    ('errors', 'units', 'files', '__init__'),
    ('model', 'signals'),
    ('metrics', 'data', 'config'),
    ('fitting',),
    ('diagnosis',),
    ('reporting', 'logging'),
    ('cli', 'nodes', '__main__'),
)
RANK = {part: rank for rank, parts in enumerate(LAYERS) for part in parts}
ROS = ('rclpy',)  # the client library; message packages are plain data
ROS_ALLOWED = ('nodes', 'logging')  # logging only for type helpers (BRIEF.md)
FRONTS = ('cli', 'nodes', '__main__')


def module_name(path: Path) -> str:
    rel = path.relative_to(PACKAGE.parent).with_suffix('')
    parts = rel.parts[:-1] if rel.name == '__init__' else rel.parts
    return '.'.join(parts)


def imports_of(path: Path, modules=()) -> set[str]:
    """Return the absolute names of every module path imports (relative imports resolved).

    `from pkg import a, b` counts as importing pkg.a and pkg.b when those are in modules, and
    as importing pkg only when some name is not a module (pkg's own content).
    """
    tree = ast.parse(path.read_text(), str(path))
    name = module_name(path)
    package = name if path.name == '__init__.py' else name.rpartition('.')[0]
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ''
            if node.level:
                up = package.split('.')[:len(package.split('.')) - node.level + 1]
                base = '.'.join(up + ([base] if base else []))
            names = {f'{base}.{alias.name}' for alias in node.names}
            found |= names
            if not names <= set(modules):
                found.add(base)
    return found


def graph() -> dict[str, set[str]]:
    """Map each module to the mkm_ros modules it imports.

    `from pkg import mod` counts as an import of pkg.mod, not of pkg (imports_of).
    """
    files = {module_name(p): p for p in PACKAGE.rglob('*.py')}
    return {mod: {m for m in imports_of(path, files) if m in files and m != mod}
            for mod, path in files.items()}


def part(module: str) -> str:
    """The layer key of a module: mkm_ros.fitting.pso -> 'fitting', mkm_ros -> '__init__'."""
    parts = module.split('.')
    return parts[1] if len(parts) > 1 else '__init__'


GRAPH = graph()


def test_every_module_has_a_layer():
    assert sorted({part(m) for m in GRAPH} - set(RANK)) == []


@pytest.mark.parametrize('module', sorted(GRAPH))
def test_layers_only_look_down(module):
    up = sorted(m for m in GRAPH[module] if RANK[part(m)] > RANK[part(module)])
    assert up == [], f'{module} imports a layer above it'


def test_fronts_do_not_import_each_other():
    crossing = sorted((m, i) for m, deps in GRAPH.items() for i in deps
                      if part(m) in FRONTS and part(i) in FRONTS and part(m) != part(i)
                      and part(m) != '__main__')
    assert crossing == []


def test_errors_and_units_import_nothing_of_the_package():
    assert GRAPH['mkm_ros.errors'] == set() and GRAPH['mkm_ros.units'] == set()
    assert GRAPH['mkm_ros.files'] <= {'mkm_ros.errors'}


def test_only_nodes_import_rclpy():
    files = {module_name(p): p for p in PACKAGE.rglob('*.py')}
    users = sorted(m for m, path in files.items() if part(m) not in ROS_ALLOWED
                   and any(i == r or i.startswith(r + '.') for i in imports_of(path) for r in ROS))
    assert users == []


def _cycles(nodes: set[str]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in GRAPH[v] & nodes:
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

    for v in sorted(nodes):
        if v not in index:
            visit(v)
    return out


def test_no_import_cycles():
    assert _cycles(set(GRAPH)) == []


def test_the_checks_see_a_violation():
    """The walker finds imports inside functions and relative ones (so the rules can fail)."""
    src = PACKAGE / 'fitting' / 'engine.py'
    assert 'mkm_ros.errors' in imports_of(src)
    assert any(part(m) == 'reporting' for m in GRAPH['mkm_ros.cli.fit'])
    assert RANK[part('mkm_ros.cli.fit')] > RANK[part('mkm_ros.fitting.fit')]


REPO = PACKAGE.parent
HOUSE_ROOTS = ('mkm_ros', 'test', 'benchmarks', 'launch')
MAX_FILE_LINES = 499  # under 500
MAX_FUNCTION_LINES = 80


def house_files() -> list[Path]:
    return sorted(p for root in HOUSE_ROOTS for p in (REPO / root).rglob('*.py')
                  if '__pycache__' not in p.parts)


def long_functions(source: str, limit: int = MAX_FUNCTION_LINES) -> list[tuple[str, int]]:
    """Return (qualified name, lines) of every function or method of source over limit lines.

    A function's lines run from its ``def`` to its last line (decorators not counted); nested
    functions and methods are checked on their own too.
    """
    out = []

    def visit(node, prefix):
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                name = prefix + child.name
                if not isinstance(child, ast.ClassDef):
                    lines = child.end_lineno - child.lineno + 1
                    if lines > limit:
                        out.append((name, lines))
                visit(child, name + '.')
            else:
                visit(child, prefix)

    visit(ast.parse(source), '')
    return out


def test_files_are_under_500_lines():
    big = sorted((p.relative_to(REPO).as_posix(), n) for p in house_files()
                 if (n := len(p.read_text().splitlines())) > MAX_FILE_LINES)
    assert big == []


def test_functions_are_at_most_80_lines():
    long = sorted((p.relative_to(REPO).as_posix(), name, n) for p in house_files()
                  for name, n in long_functions(p.read_text()))
    assert long == []


def test_the_house_checks_see_a_long_function():
    """An 80-line function passes; an 81-line method and a nested function are found."""
    fits = 'def fits():\n' + '    x = 0\n' * 79
    method = 'class C:\n    def method(self):\n' + '        x = 0\n' * 80
    nested = 'def outer():\n    def inner():\n' + '        x = 0\n' * 80
    assert long_functions(fits) == []
    assert long_functions(fits + method) == [('C.method', 81)]
    assert long_functions(nested) == [('outer', 82), ('outer.inner', 81)]
