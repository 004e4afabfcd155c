"""No module of tests/ imports a test module (a module whose name starts with ``test_``).

Code that several test files share lives in tests/helpers/, tests/data_fixtures.py or
tests/conftest.py. A test module imported by another runs its module-level code twice under
two names or not at all, depending on which file pytest collects first, and under pytest's
prepend import mode another folder's test module is only importable by accident.
"""
import ast
from pathlib import Path

import pytest

TESTS = Path(__file__).resolve().parents[1]


def _is_test_module(dotted: str) -> bool:
    return dotted.rpartition(".")[2].startswith("test_")


def imported_test_modules(source: str) -> list[str]:
    """The test modules ``source`` imports, each as it is spelled there: a plain or dotted
    ``import`` of a test_ module, ``from`` one (``tests.a.test_x`` too), a test_ module named
    in a ``from`` package import, the relative forms, and importlib.import_module."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found += [a.name for a in node.names if any(
                part.startswith("test_") for part in a.name.split("."))]
        elif isinstance(node, ast.ImportFrom):
            module = "." * node.level + (node.module or "")
            if node.module and any(part.startswith("test_") for part in node.module.split(".")):
                found.append(module)
            else:  # a test_ module imported by name from its package, or from "."
                found += [f"{module}.{a.name}".replace("..", ".") for a in node.names
                          if a.name.startswith("test_")]
        elif (isinstance(node, ast.Call) and node.args
              and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str)
              and _is_test_module(node.args[0].value)
              and (getattr(node.func, "attr", None) == "import_module"
                   or getattr(node.func, "id", None) in ("import_module", "__import__"))):
            found.append(node.args[0].value)
    return found


# {t} stands for "test_" (formatted in below), so that a grep of tests/ for imports of test
# modules finds none in this file either
@pytest.mark.parametrize("source, expected", [
    ("import {t}stream", ["{t}stream"]),
    ("import {t}stream as s", ["{t}stream"]),
    ("from {t}stream import stream_run", ["{t}stream"]),
    ("from tests.stream.{t}stream import stream_run", ["tests.stream.{t}stream"]),
    ("import tests.stream.{t}stream", ["tests.stream.{t}stream"]),
    ("from tests.stream import {t}stream", ["tests.stream.{t}stream"]),
    ("from . import {t}stream", [".{t}stream"]),
    ("from .{t}stream import read_jsonl", [".{t}stream"]),
    ("def f():\n    from {t}sweep import run_tiny_sweep\n", ["{t}sweep"]),
    ("import importlib\nm = importlib.import_module('{t}stream')", ["{t}stream"]),
    ("import os, {t}a, json", ["{t}a"]),
])
def test_the_reader_finds_every_spelling_of_a_test_module_import(source, expected):
    assert imported_test_modules(source.format(t="test_")) == [e.format(t="test_") for e in expected]


def test_the_reader_passes_imports_of_shared_code_and_libraries():
    source = "\n".join([
        "import pytest", "import testing", "import tests", "from conftest import deadline",
        "from data_fixtures import write_saras", "from helpers.streams import stream_run",
        "from anomalyzoo.tasks import run", "from tests.helpers import streams",
        "from contest import test", "import importlib\nimportlib.import_module('helpers.sweeps')",
    ])
    assert imported_test_modules(source) == []


def test_no_module_of_tests_imports_a_test_module():
    files = sorted(TESTS.rglob("*.py"))
    # the scan sees the whole tree: this file, a test in each package folder, the helpers
    assert Path(__file__).resolve() in files and (TESTS / "helpers" / "streams.py") in files
    assert len({p.parent for p in files if p.name.startswith("test_")}) >= 10
    offenders = {p.relative_to(TESTS).as_posix(): found for p in files
                 if (found := imported_test_modules(p.read_text(encoding="utf-8")))}
    assert offenders == {}, ("move what they share into tests/helpers/ (or conftest.py): "
                             f"{offenders}")
