"""The layers a newcomer sees from ``ls``: the vocabulary and file layer at the bottom of
``workflows/``, the simulation, robots, procedure, training and telemetry above it, the edge that
wires them (``workflows/jobs.py``, the worker, the CLI), the service on top. Read from the source
with ``ast`` (every import, lazy ones inside functions too): a new import that runs back up a layer
or closes a cycle fails here, naming it."""

from __future__ import annotations

import ast
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BOTTOM = {"workflows.messages", "workflows.files", "workflows.protocols"}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def imports() -> dict[str, set[str]]:
    """Each module of workflows/, server/ and scrapelab/ -> the project modules it imports."""
    graph: dict[str, set[str]] = defaultdict(set)
    for top in ("workflows", "server", "scrapelab"):
        for path in sorted((ROOT / top).rglob("*.py")):
            if "migrations" in path.parts:
                continue
            module = _module_name(path)
            graph[module]
            for node in ast.walk(ast.parse(path.read_text(), str(path))):
                if isinstance(node, ast.Import):
                    names = [alias.name for alias in node.names]
                elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                    # ``from server import telemetry`` imports server.telemetry
                    names = [node.module] + [f"{node.module}.{alias.name}" for alias in node.names]
                else:
                    continue
                graph[module].update(n for n in names if n.split(".")[0] in ("workflows", "server", "scrapelab"))
    modules = set(graph)
    return {m: {n for n in targets if n in modules and n != m} for m, targets in graph.items()}


def _unit(module: str) -> str:
    """What a cycle is counted between: a package of workflows/ (its top-level modules each on
    their own), a module of server/."""
    parts = module.split(".")
    if parts[0] == "workflows" and len(parts) > 1:
        return ".".join(parts[:2])
    return module


def _cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one member (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for target in sorted(edges.get(node, ())):
            if target not in index:
                visit(target)
                low[node] = min(low[node], low[target])
            elif target in on_stack:
                low[node] = min(low[node], index[target])
        if low[node] == index[node]:
            component = []
            while True:
                member = stack.pop()
                on_stack.discard(member)
                component.append(member)
                if member == node:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for node in sorted(edges):
        if node not in index:
            visit(node)
    return found


def _units_graph(modules: dict[str, set[str]], top: str) -> dict[str, set[str]]:
    edges: dict[str, set[str]] = defaultdict(set)
    for module, targets in modules.items():
        if module.split(".")[0] != top:
            continue
        for target in targets:
            a, b = _unit(module), _unit(target)
            if a != b and b.split(".")[0] == top and a != top and b != top:
                edges[a].add(b)
    return edges


def _where(modules: dict[str, set[str]], source: str, target: str) -> list[str]:
    return sorted(f"{m} -> {t}" for m, ts in modules.items() for t in ts if _unit(m) == source and _unit(t) == target)


def test_no_import_cycle_between_the_packages_of_workflows() -> None:
    modules = imports()
    edges = _units_graph(modules, "workflows")
    cycles = _cycles(edges)
    details = [[w for a in c for b in c if b in edges.get(a, ()) for w in _where(modules, a, b)] for c in cycles]
    assert not cycles, f"import cycles in workflows/: {details}"


def test_no_import_cycle_inside_the_service() -> None:
    modules = imports()
    edges = {m: {t for t in ts if t.startswith("server.") and t != "server"} for m, ts in modules.items()}
    edges = {m: ts for m, ts in edges.items() if m.startswith("server.")}
    assert not _cycles(edges), f"import cycles in server/: {_cycles(edges)}"


def test_nothing_imports_up_a_layer() -> None:
    modules = imports()
    wrong = []
    for module, targets in modules.items():
        for target in targets:
            if module.startswith("workflows") and target.split(".")[0] in ("server", "scrapelab"):
                wrong.append(f"{module} -> {target}: the workflows know nothing of the service or the CLI")
            if module in BOTTOM and target.startswith("workflows") and target not in BOTTOM | {"workflows"}:
                wrong.append(f"{module} -> {target}: the vocabulary and file layer import nothing above them")
            if module.startswith("workflows.") and target == "workflows.jobs" and module != "workflows.jobs":
                wrong.append(f"{module} -> {target}: workflows/jobs.py is the edge; only the worker and the CLI use it")
            if (
                module.startswith("server.jobs")
                and target.startswith("server.")
                and not (
                    target.startswith("server.jobs") or target in ("server.models", "server.settings", "server.auth")
                )
            ):
                wrong.append(f"{module} -> {target}: jobs/ is given what it needs from the service (see Supervisor)")
            if module.startswith("workflows.telemetry") and target.split(".")[:2] in (
                ["workflows", "scraping"],
                ["workflows", "training"],
            ):
                wrong.append(f"{module} -> {target}: telemetry takes messages, not the runs that make them")
            if module.startswith("workflows.training") and target.startswith("workflows.telemetry"):
                wrong.append(f"{module} -> {target}: training is given its observers at the edge")
    assert not wrong, "\n".join(sorted(wrong))


def test_the_checks_see_a_cycle_when_there_is_one() -> None:
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []
