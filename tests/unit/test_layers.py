"""The layering of ARCHITECTURE.md, checked on the source: who may import whom, and no circles.

Only module-level imports count (an import inside a function is a deliberate late binding,
``if TYPE_CHECKING:`` blocks are for annotations only).
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

#: package prefix -> prefixes it may import from (itself always allowed)
ALLOWED: dict[str, tuple[str, ...]] = {
    "gcs.control": (),
    "gcs.link.protocol": ("gcs.scenario.mission_items", "gcs.scenario.errors"),
    "gcs.link": ("swarm_base.clock", "gcs.frames", "gcs.scenario.mission_items", "gcs.scenario.errors"),
    "gcs.scenario": ("gcs.frames", "gcs.control"),
    "gcs.results": ("gcs.frames", "gcs.scenario"),
    "gcs.report": ("gcs.results", "gcs.scenario", "gcs.frames"),
    "gcs.swarm": (
        "gcs.control",
        "gcs.link",
        "gcs.results",
        "gcs.scenario",
        "swarm_base.clock",
        "gcs.frames",
    ),
    "gcs.web": ("gcs.results", "gcs.report", "gcs.scenario", "gcs.frames"),
    "gcs.offline": (
        "gcs.control",
        "gcs.results",
        "gcs.scenario",
        "gcs.offline_telemetry",
        "swarm_base.dynamics",
    ),
    "gcs.offline_telemetry": (),
    "gcs.evaluate": (
        "gcs.control",
        "gcs.results",
        "gcs.scenario",
        "gcs.offline",
        "gcs.offline_telemetry",
        "gcs.frames",
        "swarm_base.dynamics",
    ),
    "swarm_base.clock": (),
    "swarm_base.virtual_time": (),
    "gcs.frames": (),
    "sim_vehicle_stub": (
        "swarm_base.clock",
        "swarm_base.virtual_time",
        "swarm_base.wire.signature",
        "swarm_base.wire.codec",
        "swarm_base.wire.crc",
        "swarm_base.wire.decode",
        "swarm_base.udp_reads",
        "swarm_base.wire.event_messages",
        "gcs.link.session.px4_events",
    ),
}


def _modules() -> dict[str, Path]:
    out = {}
    for package in ("gcs", "sim_vehicle_stub"):
        for path in (ROOT / package).rglob("*.py"):
            parts = path.relative_to(ROOT).with_suffix("").parts
            name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            out[name] = path
    return out


def _top_level_imports(path: Path, name: str) -> set[str]:
    found: set[str] = set()
    is_package = path.name == "__init__.py"
    for node in ast.parse(path.read_text()).body:
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: resolve against this module's package
                base = name.split(".")[: len(name.split(".")) - node.level + is_package]
                found.add(".".join([*base, node.module or ""]).rstrip("."))
            elif node.module:
                found.add(node.module)
    return {m for m in found if m.split(".")[0] in ("gcs", "sim_vehicle_stub")}


def _rule(module: str) -> tuple[str, tuple[str, ...]] | None:
    best = max(
        (p for p in ALLOWED if module == p or module.startswith(p + ".")), key=len, default=""
    )
    return (best, ALLOWED[best]) if best else None


def _inside(module: str, prefix: str) -> bool:
    return module == prefix or module.startswith(prefix + ".")


def test_every_layer_imports_only_what_it_may() -> None:
    broken = []
    for module, path in _modules().items():
        rule = _rule(module)
        if rule is None:  # the composition layers (cli, demo) may use everything
            continue
        own, allowed = rule
        for imported in _top_level_imports(path, module):
            if not (_inside(imported, own) or any(_inside(imported, a) for a in allowed)):
                broken.append(f"{module} imports {imported}")
    assert not broken, broken


def test_there_are_no_import_circles() -> None:
    mods = _modules()
    graph = {m: {i for i in _top_level_imports(p, m) if i in mods} for m, p in mods.items()}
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
