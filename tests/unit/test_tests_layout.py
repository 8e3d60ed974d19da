"""The tests' own layout, checked on their source: a test module imports no other test module
(what tests share lives in tests/support), tests/ holds no loose helper beside conftest.py, and
tests/unit is socket-free: no module there imports ``socket`` or a helper that opens one."""

from __future__ import annotations

import ast
from collections.abc import Iterator
from pathlib import Path

TESTS = Path(__file__).resolve().parents[1]
TEST_PACKAGES = ("tests.unit", "tests.system")

#: modules that open sockets, or start something that does (the emulator on loopback, SITL,
#: `gcs fly` or `sim-vehicle` as a process): tests/unit imports none of them
SOCKET_MODULES = (
    "socket",
    "socketserver",
    "ssl",
    "http.client",
    "http.server",
    "urllib.request",
    "aiohttp",
    "tests.support.netutil",
    "tests.support.emulator_client",
    "tests.support.udp_relay",
    "tests.support.sitl",
    "tests.support.sitl_flights",
    "tests.support.ardupilot_script",
    "tests.support.px4_script",
    "tests.support.gcs_process",
    "tests.support.swarm_flights",
    "sim_vehicle_stub.emulator_thread",
    "sim_vehicle_stub.process",
)
#: names and methods that open sockets (GroundStation(...).add_link, Emulator.run_in_thread,
#: asyncio's endpoints and streams): a unit test names none of them
SOCKET_NAMES = frozenset(
    {
        "EmulatorThread",
        "run_in_thread",
        "add_link",
        "open_link",
        "open_connection",
        "open_unix_connection",
        "create_connection",
        "create_datagram_endpoint",
        "create_server",
        "start_server",
        "start_sim_vehicle",
        "px4_on_udp",
        "free_udp_port",
        "free_tcp_port",
        "free_port_block",
        "udp_socket_on_loopback",
    }
)


def imported(tree: ast.AST) -> Iterator[tuple[int, str]]:
    """(line, module) for every import anywhere in ``tree`` (inside functions too): for
    ``from a import b`` both ``a`` and ``a.b``; relative imports keep their dots;
    ``importlib.import_module("x")`` and ``__import__("x")`` with a literal name count too."""
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, alias.name
        elif isinstance(node, ast.ImportFrom):
            base = "." * node.level + (node.module or "")
            yield node.lineno, base
            for alias in node.names:
                yield node.lineno, f"{base}.{alias.name}" if node.module else base + alias.name
        elif isinstance(node, ast.Call) and node.args:
            func, arg = node.func, node.args[0]
            name = func.attr if isinstance(func, ast.Attribute) else getattr(func, "id", None)
            if (
                name in ("import_module", "__import__")
                and isinstance(arg, ast.Constant)
                and isinstance(arg.value, str)
            ):
                yield node.lineno, arg.value


def names_used(tree: ast.AST) -> Iterator[tuple[int, str]]:
    """(line, name) for every bare name, attribute and imported name in ``tree``."""
    for node in ast.walk(tree):
        if isinstance(node, ast.Name):
            yield node.lineno, node.id
        elif isinstance(node, ast.Attribute):
            yield node.lineno, node.attr
        elif isinstance(node, ast.ImportFrom):
            for alias in node.names:
                yield node.lineno, alias.name


def is_test_module(module: str) -> bool:
    """A module of tests/unit or tests/system (or a relative import, which only another test
    module could answer: the test folders are no packages)."""
    return module.startswith(".") or any(
        module == pkg or module.startswith(pkg + ".") for pkg in TEST_PACKAGES
    )


def opens_sockets(module: str) -> bool:
    return any(module == m or module.startswith(m + ".") for m in SOCKET_MODULES)


def modules_in(folder: str) -> list[Path]:
    return sorted((TESTS / folder).glob("*.py"))


def parsed(path: Path) -> ast.AST:
    return ast.parse(path.read_text(encoding="utf-8"), filename=str(path))


def test_no_test_module_imports_another_test_module() -> None:
    """What two test modules share is a support module, never one test module's names."""
    found = [
        f"{path.relative_to(TESTS.parent)}:{line}: imports {module}"
        for folder in ("unit", "system", "support")
        for path in modules_in(folder)
        for line, module in imported(parsed(path))
        if is_test_module(module)
    ]
    assert not found, "\n".join(found)


def test_shared_helpers_live_in_tests_support() -> None:
    """tests/ itself holds only conftest.py; tests/support is a package of helpers, no tests;
    a test module's file name is unique across unit and system (pytest imports them by it)."""
    assert [p.name for p in TESTS.glob("*.py")] == ["conftest.py"]
    support = [p.name for p in modules_in("support")]
    assert "__init__.py" in support
    assert not [name for name in support if name.startswith("test_")]
    unit = {p.name for p in modules_in("unit")}
    system = {p.name for p in modules_in("system")}
    assert not unit & system
    assert all(name.startswith("test_") for name in unit | system)


def test_unit_tests_open_no_sockets() -> None:
    """``unit`` means socket-free: a test that needs a socket, the emulator on loopback or a
    child process serving one belongs in tests/system."""
    found = []
    for path in modules_in("unit"):
        tree = parsed(path)
        where = path.relative_to(TESTS.parent)
        found += [f"{where}:{ln}: imports {m}" for ln, m in imported(tree) if opens_sockets(m)]
        found += [f"{where}:{ln}: uses {n}" for ln, n in names_used(tree) if n in SOCKET_NAMES]
    assert not found, "\n".join(found)


def test_the_checks_see_imports_in_every_form() -> None:
    source = """
import tests.system.test_fly
from tests.unit import test_metrics
from tests import system
from . import sibling


def later():
    from tests.unit.test_metrics import helper
    import importlib
    importlib.import_module("tests.system.test_swarm")
    from tests.support import netutil
    from sim_vehicle_stub import EmulatorThread
    station.add_link(link)


from tests.support.synthetic_runs import straight_run
"""
    tree = ast.parse(source)
    modules = list(imported(tree))
    assert sorted(line for line, m in modules if is_test_module(m)) == [2, 3, 3, 4, 5, 5, 9, 9, 11]
    assert [m for _, m in modules if opens_sockets(m)] == ["tests.support.netutil"]
    used = {n for _, n in names_used(tree) if n in SOCKET_NAMES}
    assert used == {"EmulatorThread", "add_link"}
    assert not is_test_module("tests.support.synthetic_runs")
    assert not is_test_module("tests.units_of_measure")
