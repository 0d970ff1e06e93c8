"""The import graph of the product: layers point down, and nothing imports in a circle.

Every ``import`` of every module under ``lau_platform/``, ``agents/`` and ``sim/`` is read
from the source (function-level and type-checking imports included), so the rule holds for
what the code could import, not only for what one run happens to import.
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("lau_platform", "agents", "sim")

#: Layers, lowest first (docs/architecture.md). A module may import only from its own layer
#: or a lower one; the first matching prefix decides a module's layer.
LAYERS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("configuration", ("lau_platform", "lau_platform.errors", "lau_platform.config",
                       "lau_platform.params", "lau_platform.platform_params",
                       "lau_platform.rng", "lau_platform.signals", "lau_platform.actuation",
                       "lau_platform.system")),
    ("models and control blocks", ("lau_platform.",)),
    ("agents and simulator", ("agents", "sim")),
    ("runtime and transport", ("lau_platform.runtime", "lau_platform.transport")),
    ("CLI and scenarios", ("lau_platform.scenarios", "lau_platform.cli", "lau_platform.demo",
                           "lau_platform.programs", "lau_platform.client",
                           "lau_platform.bluesky", "lau_platform.sweep")),
)
#: (importer, imported) package pairs that must not occur: the agents and the simulator do not
#: know each other, and the transport builds on the runtime, never the reverse.
FORBIDDEN = (("agents", "sim"), ("sim", "agents"),
             ("lau_platform.runtime", "lau_platform.transport"))


def _modules() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            rel = path.relative_to(ROOT).with_suffix("")
            parts = list(rel.parts)
            if parts[-1] == "__init__":
                parts.pop()
            out[".".join(parts)] = path
    return out


MODULES = _modules()


def _imports(path: Path) -> Iterator[str]:
    """Names of our modules that ``path`` imports (``from a.b import c``: ``a.b.c`` if that is
    a module, else ``a.b``)."""
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [f"{node.module}.{a.name}" if f"{node.module}.{a.name}" in MODULES
                     else node.module for a in node.names]
        else:
            continue
        for name in names:
            while name and name not in MODULES:
                name = name.rpartition(".")[0]
            if name:
                yield name


GRAPH = {m: sorted(set(_imports(p)) - {m}) for m, p in MODULES.items()}


def _layer(module: str) -> int:
    best, best_len = -1, -1
    for i, (_, prefixes) in enumerate(LAYERS):
        for p in prefixes:
            hit = module == p or (p.endswith(".") and module.startswith(p)) or \
                module.startswith(p + ".")
            if hit and len(p) > best_len:
                best, best_len = i, len(p)
    return best


def _package(module: str) -> str:
    """The package a module belongs to for the package-level rules (a top-level module of
    lau_platform counts as its own package)."""
    parts = module.split(".")
    return ".".join(parts[:2]) if parts[0] == "lau_platform" and len(parts) > 1 else parts[0]


def test_every_module_has_a_layer() -> None:
    assert [m for m in MODULES if _layer(m) < 0] == []
    # the table really sorts: these land where docs/architecture.md puts them
    assert _layer("lau_platform.params") == 0 and _layer("lau_platform.lqr") == 1
    assert _layer("agents.lau_agent") == 2 and _layer("lau_platform.transport.codec") == 3
    assert _layer("lau_platform.scenarios.platform") == 4


def test_layers_point_down() -> None:
    up = [f"{m} ({LAYERS[_layer(m)][0]}) imports {d} ({LAYERS[_layer(d)][0]})"
          for m, deps in GRAPH.items() for d in deps if _layer(d) > _layer(m)]
    assert up == []


@pytest.mark.parametrize(("importer", "imported"), FORBIDDEN)
def test_packages_kept_apart(importer: str, imported: str) -> None:
    def within(module: str, pkg: str) -> bool:
        return module == pkg or module.startswith(pkg + ".")

    bad = [(m, d) for m, deps in GRAPH.items() for d in deps
           if within(m, importer) and within(d, imported)]
    assert bad == []


def _cycles(graph: dict[str, list[str]]) -> list[list[str]]:
    """Strongly connected components with more than one node (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph.get(v, []):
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

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_no_import_cycle_between_modules() -> None:
    assert _cycles(GRAPH) == []


def test_no_import_cycle_between_packages() -> None:
    pkgs: dict[str, set[str]] = {}
    for m, deps in GRAPH.items():
        pkgs.setdefault(_package(m), set()).update(
            _package(d) for d in deps if _package(d) != _package(m))
    assert _cycles({k: sorted(v) for k, v in pkgs.items()}) == []


def test_the_checker_sees_a_cycle() -> None:
    """The cycle finder itself: a planted cycle is found, a chain is not."""
    assert _cycles({"a": ["b"], "b": ["c"], "c": ["a"], "d": ["a"]}) == [["a", "b", "c"]]
    assert _cycles({"a": ["b"], "b": ["c"], "c": []}) == []


@pytest.mark.parametrize("node", ["agent_node", "coordinator_node"])
def test_a_controller_process_does_not_load_the_simulator(node: str) -> None:
    """An agent or coordinator process imports the runtime's hosts, not the lockstep loop and
    the plant models behind it (each costs start-up time of every process)."""
    import os
    import subprocess
    import sys
    code = (f"import sys, lau_platform.transport.{node}; "
            "print(sorted(m for m in sys.modules if m == 'sim' or m.startswith('sim.')))")
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                          text=True, timeout=300, env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "[]"
