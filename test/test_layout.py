"""The package's layout holds: no import loop between modules, and the dataset's four
subpackages depend on each other one way only (catalogue ← reading ← recording; remote
beside them)."""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parent.parent / 'robopocket_ros'
DATASET_ROOMS = ('catalogue', 'recording', 'reading', 'remote')


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(PACKAGE.parent).with_suffix('').parts)
    return '.'.join(parts[:-1] if parts[-1] == '__init__' else parts)


def _import_graph() -> dict[str, set[str]]:
    """Each core module's imports of other core modules, at module level (those under
    ``if TYPE_CHECKING:`` too: a loop a type checker sees is still a loop)."""
    files = {_module_name(p): p for p in PACKAGE.rglob('*.py')
             if 'nodes' not in p.relative_to(PACKAGE).parts[:1]
             and 'msg_adapters' not in p.relative_to(PACKAGE).parts[:1]}
    graph: dict[str, set[str]] = {}
    for name, path in files.items():
        found: set[str] = set()
        for node in ast.parse(path.read_text(encoding='utf8')).body:
            for stmt in (node.body if isinstance(node, ast.If) else [node]):
                if isinstance(stmt, ast.ImportFrom) and stmt.module and not stmt.level:
                    for alias in stmt.names:
                        whole = f'{stmt.module}.{alias.name}'
                        found.add(whole if whole in files else stmt.module)
                elif isinstance(stmt, ast.Import):
                    found.update(alias.name for alias in stmt.names)
        graph[name] = {m for m in found if m in files and m != name}
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one node (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                out.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_no_module_of_the_core_imports_itself_round_about() -> None:
    assert _cycles(_import_graph()) == []


def test_the_dataset_subpackages_depend_one_way() -> None:
    def room(module: str) -> str | None:
        parts = module.split('.')
        return parts[2] if len(parts) > 3 and parts[1] == 'dataset' else None

    graph = _import_graph()
    rooms = {name: set() for name in DATASET_ROOMS}
    for module, imported in graph.items():
        source = room(module)
        if source is not None:
            rooms[source] |= {r for m in imported if (r := room(m)) not in (None, source)}
    assert sorted(p.name for p in (PACKAGE / 'dataset').iterdir() if p.is_dir()
                  and p.name != '__pycache__') == sorted(DATASET_ROOMS)
    assert rooms['catalogue'] == set()
    assert rooms['reading'] <= {'catalogue'}
    assert rooms['remote'] <= {'catalogue'}
    assert _cycles({name: set(deps) for name, deps in rooms.items()}) == []
