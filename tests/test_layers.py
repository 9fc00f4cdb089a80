"""The house: each package imports only from the floors below it, and no two modules
import each other (directly or round a longer circle). Read from the code's own imports
(every ``import``, module level or inside a function), so a new arrow that climbs back up
fails here."""

from __future__ import annotations

import ast

from tests.conftest import REPO

FLOORS = {
    "gateway": 1,
    "foundation": 2,
    "market_emulator": 3, "trainer": 3, "viewer": 3,
    "bidder": 4,
    "pricemaker": 5,
}
"""Ground first. Packages on one floor may not import each other."""

APART = {"bidder": {"market_emulator", "viewer"}}
"""Packages a package may not import although they stand below it: the bidder and the
market are peers, which share only the wire (gateway) and the market maths (foundation),
so a bidder shipped against the real feed carries no emulator."""


def _imports() -> dict[str, set[str]]:
    """Module -> the project modules it imports."""
    out: dict[str, set[str]] = {}
    for package in FLOORS:
        for path in (REPO / package).rglob("*.py"):
            module = ".".join(path.relative_to(REPO).with_suffix("").parts)
            module = module.removesuffix(".__init__")
            names: set[str] = set()
            for node in ast.walk(ast.parse(path.read_text(), str(path))):
                if isinstance(node, ast.Import):
                    names.update(a.name for a in node.names)
                elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                    names.add(node.module)
                    names.update(f"{node.module}.{a.name}" for a in node.names)
            out[module] = {n for n in names if n.split(".")[0] in FLOORS}
    return out


def _resolve(name: str, modules: set[str]) -> str | None:
    while name and name not in modules:
        name = name.rpartition(".")[0]
    return name or None


def upward(graph: dict[str, set[str]]) -> list[str]:
    """Imports of a package on the same floor or higher."""
    wrong = []
    for module, names in graph.items():
        mine = module.split(".")[0]
        for name in names:
            theirs = name.split(".")[0]
            if theirs != mine and FLOORS[theirs] >= FLOORS[mine]:
                wrong.append(f"{module} (floor {FLOORS[mine]}) imports {name} "
                             f"(floor {FLOORS[theirs]})")
    return sorted(set(wrong))


def apart(graph: dict[str, set[str]]) -> list[str]:
    """Imports that :data:`APART` forbids."""
    return sorted({f"{module} imports {name}" for module, names in graph.items()
                   for name in names
                   if name.split(".")[0] in APART.get(module.split(".")[0], ())})


def circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Groups of modules that import each other, directly or round a circle (Tarjan)."""
    modules = set(graph)
    edges = {m: {r for n in names if (r := _resolve(n, modules)) and r != m
                 and not m.startswith(r + ".")}  # a package's own submodules, not a cycle
             for m, names in graph.items()}
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(edges[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return found


def test_no_import_climbs_back_up() -> None:
    graph = _imports()
    assert len(graph) > 40  # the reader found the code
    assert not (wrong := upward(graph)), "\n".join(wrong)


def test_the_bidder_does_not_import_the_market() -> None:
    assert not (wrong := apart(_imports())), "\n".join(wrong)


def test_no_two_modules_import_each_other() -> None:
    assert not (found := circles(_imports())), f"modules that import each other: {found}"


def test_the_checks_catch_what_they_look_for() -> None:
    graph = {"foundation.config": {"pricemaker.report"}, "pricemaker.report": set(),
             "pricemaker.simulate": {"pricemaker.figures"},
             "pricemaker.figures": {"pricemaker.simulate.SimulationResult"},
             "viewer.model": {"trainer.weights"}, "trainer.weights": set()}
    assert upward(graph) == [
        "foundation.config (floor 2) imports pricemaker.report (floor 5)",
        "viewer.model (floor 3) imports trainer.weights (floor 3)"]
    assert circles(graph) == [["pricemaker.figures", "pricemaker.simulate"]]
    assert apart({"bidder.registry": {"market_emulator.scenario.other_offers", "foundation.stack"},
                  "pricemaker.run": {"market_emulator.env"}}) == [
        "bidder.registry imports market_emulator.scenario.other_offers"]
