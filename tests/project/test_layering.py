"""The package's layering, checked from the source with ``ast`` (no import is executed).

A *unit* is a subpackage of anomalyzoo (``runs``, ``data``, ``deploy`` ...) or a
top-level module (``errors``, ``config``, ``__main__`` ...); the root
``anomalyzoo/__init__.py`` is the unit ``anomalyzoo``. Every ``import`` /
``from ... import`` anywhere in a file counts -- at module level or inside a
function (lazy imports are edges too) -- except inside ``if TYPE_CHECKING:``.
Relative imports are resolved against the importing module's package.

``registry.load_all`` imports the built-in packages by *name* through
``importlib.import_module``: that is plugin discovery, not an import edge, and
this test (which reads only Import/ImportFrom nodes) does not see it.

Bottom to top, as README's package table says (``MAY_IMPORT`` below is that table):
errors, vocabulary < ranges, registry, hardware, overrides < runs < data < models, losses,
scores < decision < dashboard < deploy < {stream, report} < engine < sweep < tasks < __main__;
config (composing a config as the CLI does) imports only the base modules, and engine (a fused
model's members) and __main__ use it. ``tasks`` is the dispatcher (``run(cfg)``), the only unit ``__main__`` reaches the
tasks through; engine/ keeps training. stream/ (live) and report/ (offline) are siblings: both
build on decision/, neither imports the other.
"""
from __future__ import annotations

import ast
import subprocess
import sys
import textwrap
from collections import defaultdict, deque
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import pytest
from conftest import deadline

ROOT = Path(__file__).resolve().parents[2]
PKG = "anomalyzoo"
PKG_DIR = ROOT / PKG

# --- what is allowed ------------------------------------------------------------------

LOW = ("data", "models", "losses", "scores", "decision")
ABOVE_LOW = ("engine", "deploy", "stream", "dashboard", "report", "sweep", "tasks")
# runs/ may import, from anomalyzoo, only these units (itself included)
RUNS_MAY_IMPORT = ("errors", "ranges", "vocabulary", "runs")
# torch and the packages built on it (plus cv2): runs/ must not reach any of them
HEAVY = ("torch", "torchvision", "torchmetrics", "lightning", "lightning_fabric",
         "pytorch_lightning", "cv2")
DASHBOARD_NEVER = ("stream", "engine", "deploy", "report", "sweep")
DEPLOY_NEVER = ("engine", "stream", "report", "sweep", "dashboard")

# README's package table: what each unit may import from anomalyzoo (besides itself)
BASE = {"errors", "vocabulary"}
CORE = BASE | {"ranges", "registry", "hardware", "overrides"}
SCORING = {"models", "losses", "scores"}
BELOW_DEPLOY = CORE | {"runs", "data", "decision"} | SCORING
MAY_IMPORT = {
    "errors": set(), "vocabulary": set(),
    "ranges": BASE, "registry": BASE, "hardware": BASE, "overrides": BASE,
    "runs": {"errors", "ranges", "vocabulary"},
    "data": CORE | {"runs"},
    **{u: CORE | {"runs", "data"} | SCORING for u in SCORING},
    # score -> alarm: thresholds, alarm budget, smoothing, events, the detector step
    "decision": CORE | {"runs"},
    "dashboard": CORE | {"runs"},
    "deploy": BELOW_DEPLOY,
    "stream": BELOW_DEPLOY | {"deploy", "dashboard"},
    "report": BELOW_DEPLOY,            # offline: never the live stream (a sibling)
    "engine": BELOW_DEPLOY | {"deploy", "report", "config"},  # config: a fused model's members
    "sweep": CORE | {"runs", "report"},
    # the top: config composes (registry.load_all imports every package to register it);
    # tasks dispatches (engine: its memory_check sizes every task against the machine)
    "config": CORE, "tasks": CORE | {"engine"},
    "__main__": CORE | {"config", "runs", "tasks", "data"},  # data: a first run's announcement
    PKG: set(),
}


# --- reading the source ---------------------------------------------------------------

@dataclass(frozen=True)
class Edge:
    src: str      # importing module, dotted
    dst: str      # imported module (dotted, inside anomalyzoo) or an external top-level name
    path: str     # importing file, relative to the repository root
    line: int

    def where(self) -> str:
        return f"{self.path}:{self.line}"


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


@lru_cache(maxsize=None)
def _modules() -> dict[str, Path]:
    return {_module_name(p): p for p in sorted(PKG_DIR.rglob("*.py"))}


def _is_type_checking(test: ast.expr) -> bool:
    return ((isinstance(test, ast.Name) and test.id == "TYPE_CHECKING")
            or (isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"))


def _import_nodes(node: ast.AST):
    """Every Import/ImportFrom under ``node``, skipping ``if TYPE_CHECKING:`` bodies."""
    for child in ast.iter_child_nodes(node):
        if isinstance(child, ast.If) and _is_type_checking(child.test):
            for sub in child.orelse:           # the else branch does run
                if isinstance(sub, (ast.Import, ast.ImportFrom)):
                    yield sub
                yield from _import_nodes(sub)
            continue
        if isinstance(child, (ast.Import, ast.ImportFrom)):
            yield child
        yield from _import_nodes(child)


def _resolve(module: str, is_package: bool, node: ast.ImportFrom) -> str:
    """The absolute module a ``from X import ...`` names (relative levels resolved)."""
    if node.level == 0:
        return node.module or ""
    base = module.split(".") if is_package else module.split(".")[:-1]
    if node.level > 1:
        base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


@lru_cache(maxsize=None)
def _edges() -> tuple[Edge, ...]:
    mods = _modules()
    out: list[Edge] = []
    for module, path in mods.items():
        rel = path.relative_to(ROOT).as_posix()
        is_package = path.name == "__init__.py"
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=rel)
        for node in _import_nodes(tree):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            else:
                base = _resolve(module, is_package, node)
                # ``from pkg import name``: name is a submodule when such a file exists
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in mods else base
                           for a in node.names]
            for t in targets:
                internal = t == PKG or t.startswith(PKG + ".")
                out.append(Edge(module, t if internal else t.split(".")[0], rel, node.lineno))
    return tuple(dict.fromkeys(out))      # one edge per (file, line, target)


def _internal(e: Edge) -> bool:
    return e.dst == PKG or e.dst.startswith(PKG + ".")


def unit(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else PKG


def _unit_edges() -> list[Edge]:
    return [e for e in _edges() if _internal(e)]


def _fail(title: str, bad: list[Edge]) -> None:
    if bad:
        lines = "\n".join(f"  {e.where()}: {e.src} imports {e.dst} (unit {unit(e.dst)})"
                          for e in sorted(bad, key=lambda e: (e.path, e.line)))
        pytest.fail(f"{title}:\n{lines}", pytrace=False)


# --- the reader itself ----------------------------------------------------------------

def test_every_unit_imports_only_what_the_package_table_allows():
    units = {unit(m) for m in _modules()}
    assert units == set(MAY_IMPORT), f"units without a row in MAY_IMPORT: {units ^ set(MAY_IMPORT)}"
    _fail("imports the README's package table does not allow",
          [e for e in _unit_edges() if unit(e.dst) != unit(e.src)
           and unit(e.dst) not in MAY_IMPORT[unit(e.src)]])


def test_reader_sees_the_package():
    mods = _modules()
    assert f"{PKG}.runs.rundir" in mods and f"{PKG}.__main__" in mods
    units = {unit(e.src) for e in _unit_edges()}
    assert {"runs", "data", "models", "deploy", "engine", "stream", "__main__"} <= units
    # load_all's importlib.import_module("anomalyzoo.engine") is not an edge
    assert not any(unit(e.src) == "registry" and unit(e.dst) == "engine" for e in _unit_edges())


def test_reader_resolves_relative_and_skips_type_checking():
    src = ("from typing import TYPE_CHECKING\n"
           "if TYPE_CHECKING:\n"
           "    from anomalyzoo.engine import tasks\n"
           "else:\n"
           "    import json\n"
           "def f():\n"
           "    from ..runs import rundir\n"
           "    from . import sibling\n")
    nodes = list(_import_nodes(ast.parse(src)))
    seen = [n.names[0].name if isinstance(n, ast.Import) else (n.level, n.module) for n in nodes]
    assert seen == [(0, "typing"), "json", (2, "runs"), (1, None)]
    assert _resolve("anomalyzoo.deploy.model", False, nodes[2]) == "anomalyzoo.runs"
    assert _resolve("anomalyzoo.deploy", True, nodes[2]) == "anomalyzoo.runs"
    assert _resolve("anomalyzoo.deploy.model", False, nodes[3]) == "anomalyzoo.deploy"


# --- the rules ------------------------------------------------------------------------

def test_low_layers_never_import_the_top():
    bad = [e for e in _unit_edges() if unit(e.src) in LOW and unit(e.dst) in ABOVE_LOW]
    _fail(f"{'/'.join(LOW)} must not import {'/'.join(ABOVE_LOW)}", bad)


def test_runs_imports_only_errors_ranges_vocabulary():
    bad = [e for e in _unit_edges()
           if unit(e.src) == "runs" and unit(e.dst) not in RUNS_MAY_IMPORT]
    _fail(f"runs/ may import from anomalyzoo only {', '.join(RUNS_MAY_IMPORT)}", bad)


def test_runs_reaches_no_torch_even_transitively():
    """Follow every edge out of runs/ (lazy ones too, and each parent package's __init__)."""
    by_src: dict[str, list[Edge]] = defaultdict(list)
    for e in _edges():
        by_src[e.src].append(e)

    def parents(mod: str) -> list[str]:
        parts = mod.split(".")
        return [".".join(parts[:i]) for i in range(1, len(parts))]

    came_by: dict[str, Edge | None] = {}
    for m in _modules():
        if unit(m) == "runs":
            came_by[m] = None
            for p in parents(m):
                came_by.setdefault(p, None)
    queue = deque(came_by)
    bad: set[str] = set()
    while queue:
        mod = queue.popleft()
        for e in by_src.get(mod, []):
            if not _internal(e):
                if e.dst in HEAVY:
                    chain, cur = [e], came_by.get(mod)
                    while cur is not None:
                        chain.append(cur)
                        cur = came_by.get(cur.src)
                    bad.add(" <- ".join(f"{c.where()} ({c.src} imports {c.dst})" for c in chain))
                continue
            for nxt in (e.dst, *parents(e.dst)):
                if nxt in _modules() and nxt not in came_by:
                    came_by[nxt] = e
                    queue.append(nxt)
    if bad:
        pytest.fail("runs/ reaches a torch-family import:\n  " + "\n  ".join(sorted(bad)),
                    pytrace=False)


def test_dashboard_never_imports_stream_engine_deploy_report_sweep():
    bad = [e for e in _unit_edges()
           if unit(e.src) == "dashboard" and unit(e.dst) in DASHBOARD_NEVER]
    _fail(f"dashboard/ must not import {'/'.join(DASHBOARD_NEVER)}", bad)


def test_deploy_never_imports_engine_stream_report_sweep():
    bad = [e for e in _unit_edges()
           if unit(e.src) == "deploy" and unit(e.dst) in DEPLOY_NEVER]
    _fail(f"deploy/ must not import {'/'.join(DEPLOY_NEVER)}", bad)


def test_report_and_stream_never_import_each_other():
    """Offline evaluation and the live stream share decision/, not each other."""
    siblings = {("report", "stream"), ("stream", "report")}
    bad = [e for e in _unit_edges() if (unit(e.src), unit(e.dst)) in siblings]
    _fail("report/ and stream/ are siblings above decision/: neither may import the other", bad)


def test_nothing_imports_main():
    bad = [e for e in _unit_edges() if unit(e.dst) == "__main__" and unit(e.src) != "__main__"]
    _fail("__main__ is the top: nothing else in anomalyzoo may import it", bad)


def test_no_cycles_between_units():
    graph: dict[str, dict[str, list[Edge]]] = defaultdict(lambda: defaultdict(list))
    for e in _unit_edges():
        a, b = unit(e.src), unit(e.dst)
        if a != b:
            graph[a][b].append(e)
    nodes = sorted(set(graph) | {b for a in list(graph) for b in graph[a]})

    # Tarjan's strongly connected components: every component of two or more units is a cycle
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    comps: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, {})):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                comps.append(sorted(comp))

    for v in nodes:
        if v not in index:
            visit(v)

    def shortest_cycle(comp: list[str]) -> list[str]:
        best: list[str] = []
        for start in comp:                      # BFS from start back to start, inside comp
            prev: dict[str, str] = {}
            queue = deque([start])
            while queue:
                v = queue.popleft()
                if start in graph[v]:
                    path = [v]
                    while path[-1] != start:
                        path.append(prev[path[-1]])
                    cyc = [*reversed(path), start]
                    if not best or len(cyc) < len(best):
                        best = cyc
                    break
                for w in sorted(graph[v]):
                    if w in comp and w not in prev and w != start:
                        prev[w] = v
                        queue.append(w)
        return best

    msgs = []
    for comp in comps:
        cyc = shortest_cycle(comp)
        lines = [f"import cycle: {' -> '.join(cyc)}"]
        lines += [f"  {a} -> {b}: {min(graph[a][b], key=lambda e: (e.path, e.line)).where()}"
                  for a, b in zip(cyc, cyc[1:])]
        lines.append(f"all edges inside the component {{{', '.join(comp)}}}:")
        for a in comp:
            for b in sorted(graph[a]):
                if b in comp:
                    lines += [f"  {a} -> {b}: {e.where()}: {e.src} imports {e.dst}"
                              for e in sorted(graph[a][b], key=lambda e: (e.path, e.line))]
        msgs.append("\n".join(lines))
    if msgs:
        pytest.fail("\n".join(msgs), pytrace=False)


# --- at run time: the torch-free entry points stay torch-free ------------------------

@pytest.mark.parametrize("modules", [
    ["anomalyzoo.runs.rundir", "anomalyzoo.runs.errors_store", "anomalyzoo.runs.stream_files",
     "anomalyzoo.runs.owner"],
    ["anomalyzoo.dashboard.replay"],
], ids=["runs", "dashboard.replay"])
def test_import_loads_no_torch(modules):
    # a fresh interpreter: this one has torch already (conftest imports it)
    code = (f"import {', '.join(modules)}, sys; "
            "assert 'torch' not in sys.modules, "
            "sorted(m for m in sys.modules if m.split('.')[0] == 'torch')[:5]")
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                          text=True, timeout=deadline(120))
    assert proc.returncode == 0, f"importing {', '.join(modules)} loaded torch:\n{proc.stderr}"


def test_the_dispatcher_and_every_registered_task_load_no_lightning():
    """Lightning (with torch._dynamo) is a large part of a command's start (``python -X
    importtime -c 'import lightning'``): engine/ imports it only in the tasks that train or
    load a LightningModule, so the dispatcher's checks (anomalyzoo/tasks.py) and the tasks
    that do not train start without it. Here: every task registered (run's load_all), then a
    range refusal through run()."""
    code = textwrap.dedent("""
        import sys
        from anomalyzoo.config import compose
        from anomalyzoo.errors import AnomalyzooError
        from anomalyzoo.tasks import run
        try:
            run(compose(["model.epochs=0"]))
        except AnomalyzooError as e:
            assert "model.epochs" in str(e), e
        else:
            raise SystemExit("no refusal")
        heavy = sorted(m for m in sys.modules
                       if m.split(".")[0] == "lightning" or m.startswith("torch._dynamo"))
        assert not heavy, heavy[:5]
        """)
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                          text=True, timeout=deadline(120))
    assert proc.returncode == 0, f"the dispatcher loaded Lightning:\n{proc.stderr}"
