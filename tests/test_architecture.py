"""The house rules that keep the code easy to change: imports point down (tools -> world ->
agent), the processes start without the floors above them, and no function grows large."""

from __future__ import annotations

import ast
import subprocess
import sys

import pytest

from .conftest import ROOT

FLOORS = {"agent": 0, "world": 1, "tools": 2}  # a package may import only lower floors
MAX_FUNCTION_LINES = 60


def _modules(package: str):
    for path in sorted((ROOT / package).rglob("*.py")):
        yield path, ast.parse(path.read_text(), filename=str(path))


def _imported_packages(tree: ast.AST) -> set[tuple[str, int]]:
    """Top-level packages of every import, lazy ones inside functions included."""
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out |= {(a.name.split(".")[0], node.lineno) for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.add((node.module.split(".")[0], node.lineno))
    return out


@pytest.mark.parametrize("package", list(FLOORS))
def test_imports_point_down(package):
    wrong = []
    for path, tree in _modules(package):
        for imported, line in _imported_packages(tree):
            if imported in FLOORS and FLOORS[imported] > FLOORS[package]:
                wrong.append(f"{path.relative_to(ROOT)}:{line} imports {imported}")
    assert not wrong, "imports that point up: " + "; ".join(sorted(wrong))


def test_the_rule_itself_catches_an_upward_import():
    tree = ast.parse("def f():\n    from tools.cli import main\n")
    assert ("tools", 2) in _imported_packages(tree)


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


@pytest.mark.parametrize("package", list(FLOORS))
def test_no_function_is_large(package):
    large = []
    for path, tree in _modules(package):
        for node in ast.walk(tree):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                lines = node.end_lineno - node.lineno + 1
                if lines > MAX_FUNCTION_LINES:
                    large.append(f"{path.relative_to(ROOT)}: {node.name} ({lines} lines)")
    assert not large, "functions over 60 lines: " + "; ".join(large)


def test_every_error_is_a_formation_error():
    """One base class: a caller can catch everything formation-lab reports in one clause."""
    import agent.errors
    from agent import bus, discovery, node, options, protocol
    from tools import launch, logread, record_node, recorder, replay, sweep, view
    from world import node as world_node
    from world import scenario

    classes = [options.UsageError, scenario.ScenarioError, protocol.ProtocolError,
               bus.BusError, node.AgentError, world_node.RunFailed, launch.LaunchFailed,
               record_node.RecorderError, logread.LogError, recorder.LogExists,
               replay.ReplayError, view.ViewError, sweep.SweepError, discovery.NoWorld]
    for cls in classes:
        assert issubclass(cls, agent.errors.FormationError), cls
        assert cls.__name__ in agent.errors.__doc__, f"{cls.__name__} not in the tree"
