"""The rules of ARCHITECTURE.md, checked on the source: who may import whom (at module level
and inside functions), no circles, no I/O in the law and the protocol machines, and the size
limits of modules and functions.

Only ``if TYPE_CHECKING:`` blocks are left out: they hold names for annotations, never run.
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("gcs", "sim_vehicle_stub", "swarm_base")

#: package prefix -> prefixes it may import from (itself always allowed); the longest prefix
#: that names a module is its rule. Modules without a rule are composition roots (below).
ALLOWED: dict[str, tuple[str, ...]] = {
    "swarm_base": (),
    "gcs.control": (),
    "gcs.frames": (),
    "gcs.offline_telemetry": (),
    "gcs.link.protocol": ("gcs.scenario.mission_items", "gcs.scenario.errors"),
    "gcs.link.wire": ("swarm_base",),
    "gcs.link.transport": ("gcs.link.wire", "swarm_base"),
    "gcs.link.session": (
        "gcs.link.protocol",
        "gcs.link.transport",
        "gcs.link.wire",
        "gcs.frames",
        "gcs.scenario.mission_items",
        "gcs.scenario.errors",
        "swarm_base",
    ),
    "gcs.link": ("gcs.link.session", "gcs.link.transport", "gcs.link.wire", "swarm_base"),
    "gcs.scenario": ("gcs.frames", "gcs.control"),
    "gcs.results": ("gcs.frames", "gcs.scenario"),
    "gcs.report": ("gcs.results", "gcs.scenario", "gcs.frames"),
    "gcs.swarm": (
        "gcs.control",
        "gcs.link",
        "gcs.results",
        "gcs.scenario",
        "gcs.frames",
        "swarm_base",
    ),
    "gcs.web": ("gcs.results", "gcs.report", "gcs.scenario", "gcs.frames", "gcs.swarm.frame"),
    "gcs.offline": (
        "gcs.control",
        "gcs.results",
        "gcs.scenario",
        "gcs.offline_telemetry",
        "swarm_base",
    ),
    "gcs.evaluate": (
        "gcs.control",
        "gcs.results",
        "gcs.scenario",
        "gcs.offline",
        "gcs.offline_telemetry",
        "gcs.frames",
        "swarm_base",
    ),
    "sim_vehicle_stub": ("swarm_base",),
}
#: the composition roots: they wire the rest together and may import anything
ROOTS = ("gcs", "gcs.__main__", "gcs.cli", "gcs.demo")

#: size limits (lines): a function in a CLI module is measured from its body, since a typer
#: command's signature holds one Annotated parameter per option
MODULE_LINES = 500
FUNCTION_LINES = 80
CLI_MODULES = ("gcs.cli", "sim_vehicle_stub.cli")


def _modules() -> dict[str, Path]:
    out = {}
    for package in PACKAGES:
        for path in (ROOT / package).rglob("*.py"):
            parts = path.relative_to(ROOT).with_suffix("").parts
            name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            out[name] = path
    return out


def _runtime_nodes(tree: ast.AST) -> Iterator[ast.AST]:
    """Every node, except what sits under ``if TYPE_CHECKING:``."""
    for node in ast.iter_child_nodes(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            yield from (n for child in node.orelse for n in [child, *_runtime_nodes(child)])
            continue
        yield node
        yield from _runtime_nodes(node)


def _imports(path: Path, name: str, *, top_level_only: bool = False) -> set[str]:
    """The project modules ``name`` imports (inside functions too, unless told otherwise)."""
    found: set[str] = set()
    is_package = path.name == "__init__.py"
    tree = ast.parse(path.read_text())
    nodes = tree.body if top_level_only else _runtime_nodes(tree)
    for node in nodes:
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: resolve against this module's package
                base = name.split(".")[: len(name.split(".")) - node.level + is_package]
                found.add(".".join([*base, node.module or ""]).rstrip("."))
            elif node.module:
                found.add(node.module)
    return {m for m in found if m.split(".")[0] in PACKAGES}


def _rule(module: str) -> tuple[str, tuple[str, ...]] | None:
    best = max((p for p in ALLOWED if _inside(module, p)), key=len, default="")
    return (best, ALLOWED[best]) if best else None


def _inside(module: str, prefix: str) -> bool:
    return module == prefix or module.startswith(prefix + ".")


def test_every_layer_imports_only_what_it_may() -> None:
    broken = []
    for module, path in _modules().items():
        rule = _rule(module)
        if rule is None:
            continue
        own, allowed = rule
        for imported in _imports(path, module):
            if not (_inside(imported, own) or any(_inside(imported, a) for a in allowed)):
                broken.append(f"{module} imports {imported}")
    assert not broken, broken


def test_only_the_composition_roots_go_without_a_rule() -> None:
    mods = _modules()
    free = [m for m in mods if _rule(m) is None]
    assert all(m == "gcs" or any(_inside(m, r) for r in ROOTS[1:]) for m in free), free
    # outside its roots, the ground station never imports the emulator
    emulator_users = [
        m
        for m, path in mods.items()
        if _rule(m)
        and _inside(m, "gcs")
        and any(_inside(i, "sim_vehicle_stub") for i in _imports(path, m))
    ]
    assert not emulator_users, emulator_users


def test_there_are_no_import_circles() -> None:
    mods = _modules()
    graph = {m: {i for i in _imports(p, m) if i in mods} for m, p in mods.items()}
    circles: list[list[str]] = []
    state: dict[str, int] = {}  # 1 on the stack, 2 done

    def visit(m: str, stack: list[str]) -> None:
        state[m] = 1
        for n in sorted(graph[m]):
            # a package importing its own submodules (re-exports) is not a circle
            if state.get(n) == 1 and not _inside(m, n):
                circles.append([*stack[stack.index(n) :], n])
            elif n not in state:
                visit(n, [*stack, n])
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [m])
    assert not circles, circles


def test_the_control_law_and_protocol_machines_do_no_io() -> None:
    io = {"asyncio", "socket", "select", "serial", "subprocess", "threading"}
    for module, path in _modules().items():
        if _inside(module, "gcs.control") or _inside(module, "gcs.link.protocol"):
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.Import | ast.ImportFrom):
                    names = [a.name for a in node.names] if isinstance(node, ast.Import) else []
                    names.append(getattr(node, "module", None) or "")
                    assert not io & {n.split(".")[0] for n in names}, (module, names)


def test_modules_and_functions_stay_within_their_size_limits() -> None:
    too_long = []
    for module, path in _modules().items():
        source = path.read_text()
        lines = len(source.splitlines())
        if lines > MODULE_LINES:
            too_long.append(f"{module}: {lines} lines (limit {MODULE_LINES})")
        cli = any(_inside(module, c) for c in CLI_MODULES)
        for node in ast.walk(ast.parse(source)):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                first = node.body[0].lineno if cli else node.lineno
                length = (node.end_lineno or node.lineno) - first + 1
                if length > FUNCTION_LINES:
                    too_long.append(f"{module}.{node.name}: {length} lines")
    assert not too_long, too_long
