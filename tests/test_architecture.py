"""The house rules that keep the code easy to change: imports point down between the floors
(tools -> world -> agent) and between the rooms of a floor (its sub-packages), no two files
import each other even by a detour, the processes start without the floors above them, and
no function or module grows large.

Each rule is a function of the module import graph (or of the sources), so that it is also
run on a copy of the real graph with one bad import added: a rule that cannot fail would pass
whatever the code does."""

from __future__ import annotations

import ast
import subprocess
import sys

import pytest

from .conftest import ROOT

FLOORS = {"agent": 0, "world": 1, "tools": 2}  # a floor may import only the floors below it
MAX_FUNCTION_LINES = 60
MAX_MODULE_LINES = 500

# The rooms of each floor: a room is a sub-package or a module, named by its dotted path; a
# module belongs to the longest room that contains it (a floor's own name is the room of its
# modules that no other room claims). Besides its own room and the floors below, a room may
# import only the modules under the prefixes listed for it, so a new room has to say here
# where it stands.
ROOMS: dict[str, set[str]] = {
    # agent: the wire protocol stands on the law's values and the run's spec; the loops, the
    # buses and the command line of an agent stand on the protocol.
    "agent.protocol": {"agent.delays", "agent.errors", "agent.latency", "agent.links",
                       "agent.params", "agent.saturation", "agent.sensing", "agent.spec",
                       "agent.stalls", "agent.tables"},
    "agent": {"agent.protocol"},
    # world: the scenario (loading and validating it) at the bottom, the reference simulator
    # and the world process on it, the batched engine above both (it reproduces the reference).
    "world.scenario": set(),
    "world": {"world.scenario"},
    "world.batch": {"world"},
    # tools: the command line on top; under it the rooms, each on the ones listed.
    "tools": set(),  # tools/__init__.py
    "tools.__main__": {"tools.cli"},
    "tools.cli": {"tools.commands"},
    "tools.commands": {"tools.conformance", "tools.launch", "tools.live", "tools.log",
                       "tools.plots", "tools.sweep", "tools.progress", "tools.swarm"},
    # the conformance kit: a closed scene's credentials, a realtime scene's log
    "tools.conformance": {"tools.launch", "tools.log"},
    "tools.live": {"tools.log", "tools.progress"},
    "tools.launch": {"tools.progress"},
    "tools.log": set(),
    "tools.sweep": set(),
    "tools.plots": set(),
    "tools.progress": set(),
    "tools.swarm": set(),
}


# --- the module graph ----------------------------------------------------------------------


def _module_name(path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _sources() -> dict[str, tuple[str, str]]:
    """module -> (its path relative to the root, its source), for every module of a floor."""
    out = {}
    for floor in FLOORS:
        for path in sorted((ROOT / floor).rglob("*.py")):
            out[_module_name(path)] = (str(path.relative_to(ROOT)), path.read_text())
    return out


def _imports(module: str, source: str, is_package: bool, modules) -> dict[str, int]:
    """The modules of the floors that ``module`` imports (lazy imports inside functions
    included), each with the line of its first import. ``from a.b import c`` is an import of
    a.b.c when that is a module, else of a.b (a package's names are its __init__'s)."""
    def resolve(name: str) -> str | None:
        while name and name not in modules:
            name = name.rpartition(".")[0]
        return name or None

    out: dict[str, int] = {}
    for node in ast.walk(ast.parse(source)):
        targets: list[str | None] = []
        if isinstance(node, ast.Import):
            targets = [resolve(a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative: from the package of ``module``
                pkg = module.split(".")[:len(module.split(".")) - (not is_package)]
                pkg = pkg[:len(pkg) - node.level + 1]
                base = ".".join(pkg + ([base] if base else []))
            if base.split(".")[0] not in FLOORS:
                continue
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in modules else resolve(base)
                       for a in node.names]
        for t in targets:
            if t is not None and t != module:
                out.setdefault(t, node.lineno)
    return out


def _graph(sources: dict[str, tuple[str, str]]) -> dict[str, dict[str, int]]:
    return {m: _imports(m, src, path.endswith("__init__.py"), sources)
            for m, (path, src) in sources.items()}


SOURCES = _sources()
GRAPH = _graph(SOURCES)


# --- the rules, as functions of a graph ----------------------------------------------------


def _floor(module: str) -> str:
    return module.split(".")[0]


def _room(module: str) -> str:
    return max((r for r in ROOMS if module == r or module.startswith(r + ".")), key=len)


def _upward(graph) -> list[str]:
    return sorted(f"{m}:{line} imports {t}" for m, deps in graph.items()
                  for t, line in deps.items() if FLOORS[_floor(t)] > FLOORS[_floor(m)])


def _between_rooms(graph) -> list[str]:
    """Imports inside a floor from one room into a module its room may not import."""
    wrong = []
    for m, deps in graph.items():
        room = _room(m)
        for t, line in deps.items():
            if _floor(t) != _floor(m) or _room(t) == room:
                continue
            if not any(t == p or t.startswith(p + ".") for p in ROOMS[room]):
                wrong.append(f"{m}:{line} imports {t} (room {room} may import "
                             f"{', '.join(sorted(ROOMS[room])) or 'no other room'})")
    return sorted(wrong)


def _cycles(graph) -> list[list[str]]:
    """The import circles between files: one cycle, as a path, for each strongly connected
    set of modules (Tarjan's algorithm, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found = []
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            v, children = work[-1]
            w = next((c for c in children if c in graph), None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = len(index)
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                elif w in on_stack:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                members = set()
                while True:
                    w = stack.pop()
                    on_stack.discard(w)
                    members.add(w)
                    if w == v:
                        break
                if len(members) > 1:
                    found.append(_a_cycle(graph, sorted(members)))
    return found


def _a_cycle(graph, members: list[str]) -> list[str]:
    """The shortest path m -> ... -> m inside one strongly connected set (breadth first)."""
    start, inside = members[0], set(members)
    parent: dict[str, str | None] = {start: None}
    queue = [start]
    for v in queue:
        for w in sorted(graph[v]):
            if w == start:
                path = [v]
                while parent[path[-1]] is not None:
                    path.append(parent[path[-1]])
                return [*reversed(path), start]
            if w in inside and w not in parent:
                parent[w] = v
                queue.append(w)
    return members  # not reached: a strongly connected set of two or more has a cycle


def _large_modules(sources) -> list[str]:
    return sorted(f"{path} ({n} lines)" for path, src in sources.values()
                  if (n := len(src.splitlines())) > MAX_MODULE_LINES)


# --- the rules on the code -----------------------------------------------------------------


def test_imports_point_down_between_floors():
    wrong = _upward(GRAPH)
    assert not wrong, "imports that point up a floor: " + "; ".join(wrong)


def test_imports_point_down_between_rooms():
    wrong = _between_rooms(GRAPH)
    assert not wrong, "imports between rooms the map does not allow: " + "; ".join(wrong)


def test_no_import_circle_between_files():
    circles = _cycles(GRAPH)
    assert not circles, "import circles: " + "; ".join(" -> ".join(c) for c in circles)


def test_no_module_is_large():
    large = _large_modules(SOURCES)
    assert not large, f"modules over {MAX_MODULE_LINES} lines: " + "; ".join(large)


def test_every_room_of_the_map_exists():
    """A room renamed or removed must leave the map too, or its rules guard nothing."""
    missing = [r for r in ROOMS if r not in SOURCES]
    assert not missing, f"rooms in ROOMS that are no module or package: {missing}"
    for allowed in ROOMS.values():
        assert all(p in SOURCES for p in allowed), allowed


def test_every_folder_is_a_package_the_install_finds():
    """A room without __init__.py, or outside pyproject's package discovery, would be left out
    of a regular (non-editable) install."""
    import fnmatch
    import tomllib

    find = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    include = find["packages"]["find"]["include"]
    for floor in FLOORS:
        for folder in [ROOT / floor, *(ROOT / floor).rglob("*")]:
            if not folder.is_dir() or not any(folder.glob("*.py")):
                continue
            name = ".".join(folder.relative_to(ROOT).parts)
            assert (folder / "__init__.py").exists(), f"{name} has no __init__.py"
            assert any(fnmatch.fnmatchcase(name, p) for p in include), f"{name} not in {include}"


# --- each rule fails on a bad import -------------------------------------------------------


def _with(module: str, imports: str) -> dict[str, dict[str, int]]:
    """The real graph, with ``module`` importing ``imports`` too (at line 1)."""
    graph = {m: dict(deps) for m, deps in GRAPH.items()}
    graph[module][imports] = 1
    return graph


def test_the_rules_see_lazy_and_package_imports():
    modules = set(SOURCES)
    got = _imports("world.x", "def f():\n    from tools.cli import main\n", False, modules)
    assert got == {"tools.cli": 2}
    got = _imports("tools.x", "from tools.sweep import grid, run\nfrom world.batch import "
                   "MAX_BATCH\nimport agent.protocol.keys\n", False, modules)
    assert got == {"tools.sweep.grid": 1, "tools.sweep.run": 1, "world.batch": 2,
                   "agent.protocol.keys": 3}
    got = _imports("tools.sweep", "from . import grid\nfrom .plan import Plan\n", True, modules)
    assert got == {"tools.sweep.grid": 1, "tools.sweep.plan": 2}


def test_an_upward_import_between_floors_fails():
    assert _upward(_with("world.simulator", "tools.log.recorder")) == [
        "world.simulator:1 imports tools.log.recorder"]


@pytest.mark.parametrize("module, imports", [
    ("world.scenario.graph", "world.simulator"),  # the scenario is below the simulator
    ("world.simulator", "world.batch.engine"),  # the reference is below the batched engine
    ("tools.log.scene", "tools.live.view"),  # the log is below what watches a run
    ("tools.sweep.engine", "tools.commands.sweep"),  # every room is below the commands
    ("tools.commands.sweep", "tools.cli"),
    ("agent.protocol.messages", "agent.node"),  # the protocol is below the loops
])
def test_an_upward_import_between_rooms_fails(module, imports):
    wrong = _between_rooms(_with(module, imports))
    assert len(wrong) == 1 and wrong[0].startswith(f"{module}:1 imports {imports} "), wrong


def test_an_import_circle_fails():
    """Two files of one room, or three through a detour, that import each other."""
    assert _cycles(_with("tools.sweep.grid", "tools.sweep.engine")) == [
        ["tools.sweep.engine", "tools.sweep.grid", "tools.sweep.engine"]]
    [circle] = _cycles(_with("agent.spec", "agent.node"))  # node -> protocol.params -> spec
    assert circle[0] == circle[-1] and {"agent.spec", "agent.node"} <= set(circle), circle


def test_a_large_module_fails():
    sources = dict(SOURCES)
    sources["tools.big"] = ("tools/big.py", "x = 1\n" * (MAX_MODULE_LINES + 1))
    assert _large_modules(sources) == [f"tools/big.py ({MAX_MODULE_LINES + 1} lines)"]


# --- the rest of the house rules ------------------------------------------------------------


def test_agent_and_world_processes_start_without_tools():
    code = ("import sys, agent.main, world.main, agent.zenoh_bus, world.node\n"
            "bad = sorted(m for m in sys.modules if m == 'tools' or m.startswith('tools.'))\n"
            "assert not bad, bad\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    for module in ("agent", "world"):
        r = subprocess.run([sys.executable, "-m", module, "--help"], capture_output=True,
                           text=True, cwd=ROOT)
        assert r.returncode == 0 and "--zenoh-config" in r.stdout, r.stderr


@pytest.mark.parametrize("floor", list(FLOORS))
def test_no_function_is_large(floor):
    large = []
    for path, src in (v for m, v in SOURCES.items() if _floor(m) == floor):
        for node in ast.walk(ast.parse(src)):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                lines = node.end_lineno - node.lineno + 1
                if lines > MAX_FUNCTION_LINES:
                    large.append(f"{path}: {node.name} ({lines} lines)")
    assert not large, "functions over 60 lines: " + "; ".join(large)


def test_every_error_is_a_formation_error():
    """One base class: a caller can catch everything formation-lab reports in one clause."""
    import agent.errors
    from agent import bus, discovery, node, options, protocol
    from tools.launch import supervisor
    from tools.live import replay, view
    from tools.log import reader, record_node, recorder
    from tools.sweep import grid
    from world import node as world_node
    from world import scenario

    classes = [options.UsageError, scenario.ScenarioError, protocol.ProtocolError,
               bus.BusError, node.AgentError, world_node.RunFailed, supervisor.LaunchFailed,
               record_node.RecorderError, reader.LogError, recorder.LogExists,
               replay.ReplayError, view.ViewError, grid.SweepError, discovery.NoWorld]
    for cls in classes:
        assert issubclass(cls, agent.errors.FormationError), cls
        assert cls.__name__ in agent.errors.__doc__, f"{cls.__name__} not in the tree"
