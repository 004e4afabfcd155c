"""The checked readers: every file the project reads from a user, a run or an export.

Every path goes through ``require_regular_file`` (or ``optional_file``) before it is
opened: opening a named pipe blocks until some writer appears, and reading
``/dev/zero`` never ends, so a FIFO or a device is refused from its ``stat`` alone.
Text must be UTF-8, JSON holds no NaN or Infinity, and ``field`` checks one value of
a row read back (a JSON line, a CSV cell), naming the file, the line and the field.

The bottom layer (no torch, no cv2), so the data sources, the run files and the
dashboard all read through it; its writing twin is ``runs/writing.py``.
"""
from __future__ import annotations

import csv
import io
import json
import math
import os
import re
import stat
from pathlib import Path

from anomalyzoo.errors import AnomalyzooError

_KINDS = ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a named pipe (FIFO)"),
          (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
          (stat.S_ISSOCK, "a socket"))



def _kind(mode: int) -> str:
    return next((name for test, name in _KINDS if test(mode)), "not a regular file")


def optional_file(path: str | Path, what: str = "file", key: str | None = None) -> Path | None:
    """``path`` when it names a regular file (a symlink to one counts), None when nothing is
    there; a FIFO, a device, a directory or an unreadable parent is one line naming it."""
    path = Path(path)
    try:
        mode = os.stat(path).st_mode
    except (FileNotFoundError, NotADirectoryError):
        return None
    except OSError as exc:  # no permission on a parent, a symlink loop, a too-long name
        raise AnomalyzooError(f"cannot read {what}: {exc.strerror}", path=path, key=key) from None
    except ValueError:  # a NUL byte: no file can have that name
        raise AnomalyzooError(f"{what}: not a path (it holds a NUL byte)", path=repr(str(path)),
                              key=key) from None
    if not stat.S_ISREG(mode):
        raise AnomalyzooError(f"{what} is {_kind(mode)}, not a regular file; refused "
                              f"(reading it could block or never end)", path=path, key=key)
    return path


def require_regular_file(path: str | Path, what: str = "file", key: str | None = None) -> Path:
    """``path`` when it names a regular file; missing or special, one line naming it."""
    found = optional_file(path, what, key)
    if found is None:
        raise AnomalyzooError(f"{what} does not exist", path=path, key=key)
    return found


def read_bytes(path: str | Path, what: str = "file", key: str | None = None) -> bytes:
    """A regular file's bytes; anything else (or an unreadable file) is one line naming it."""
    path = require_regular_file(path, what, key)
    try:
        return path.read_bytes()
    except OSError as exc:  # no permission, an I/O error on a failing disk
        raise AnomalyzooError(f"cannot read {what}: {exc.strerror}", path=path, key=key) from None


def read_text(path: str | Path, what: str = "file", key: str | None = None) -> str:
    """A regular file as UTF-8 text (a leading BOM skipped); bytes that are not UTF-8 name
    the line they are on."""
    data = read_bytes(path, what, key)
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise AnomalyzooError(f"{what} is not UTF-8 text (byte 0x{data[exc.start]:02x})",
                              path=path, line=data.count(b"\n", 0, exc.start) + 1,
                              key=key) from None


# What a stored YAML file may grow to once its aliases are followed: a run's whole config is
# a few hundred nodes, while a "billion laughs" file of 2 KB (anchors nested ten deep, each
# alias used ten times) grows to 10^9, which OmegaConf.create would copy out node by node.
MAX_YAML_NODES = 100_000


def _yaml_children(node) -> list:
    import yaml

    if isinstance(node, yaml.MappingNode):
        return [part for pair in node.value for part in pair]
    if isinstance(node, yaml.SequenceNode):
        return list(node.value)
    return []


def _check_expanded_size(root, path: str | Path, what: str) -> None:
    """Refuse a YAML node graph that would expand past MAX_YAML_NODES, or that holds an alias
    to a node that contains it. PyYAML composes an alias as the anchored node itself, so the
    graph is no bigger than the text; each node's expanded size is counted once (memoised),
    depth-first without recursion, and the count stops at the cap."""
    sizes: dict[int, int] = {}
    open_nodes: set[int] = set()  # the nodes whose subtree is being counted: ancestors
    stack = [(root, False)]
    while stack:
        node, children_done = stack.pop()
        key = id(node)
        if children_done:
            open_nodes.discard(key)
            size = 1 + sum(sizes[id(child)] for child in _yaml_children(node))
            if size > MAX_YAML_NODES:
                raise AnomalyzooError(f"cannot parse {what}: its aliases (*name) would expand "
                                      f"it past {MAX_YAML_NODES} nodes, more than any stored "
                                      f"file here holds; refused", path=path)
            sizes[key] = size
        elif key in open_nodes:
            raise AnomalyzooError(f"cannot parse {what}: it holds an alias to a node that "
                                  f"contains it, which would expand forever; refused", path=path)
        elif key not in sizes:
            open_nodes.add(key)
            stack.append((node, True))
            stack.extend((child, False) for child in _yaml_children(node)
                         if id(child) not in sizes)


def parse_yaml(text: str, path: str | Path, what: str = "YAML file"):
    """The plain data (dicts, lists, scalars; None when empty) of YAML ``text``, parsed as
    ``OmegaConf.load`` parses (its loader: its float rule, duplicate keys refused), but with
    aliases bounded (``_check_expanded_size``) before anything is built, so that handing the
    data to ``OmegaConf.create`` cannot hang. A parse error is one line naming ``path``."""
    import yaml
    from omegaconf._utils import get_yaml_loader

    loader = get_yaml_loader()(text)
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        _check_expanded_size(node, path, what)
        return loader.construct_document(node)
    except yaml.MarkedYAMLError as exc:  # its problem and line, not its multi-line context
        mark = exc.problem_mark or exc.context_mark
        raise AnomalyzooError(f"cannot parse {what}: {exc.problem or exc.context}", path=path,
                              line=None if mark is None else mark.line + 1) from None
    except yaml.YAMLError as exc:
        raise AnomalyzooError(f"cannot parse {what}: {str(exc).splitlines()[0]}",
                              path=path) from None
    except RecursionError:  # PyYAML composes and constructs recursively
        raise AnomalyzooError(f"cannot parse {what}: nested too deeply", path=path) from None
    finally:
        loader.dispose()


def read_yaml(path: str | Path, what: str = "YAML file", key: str | None = None):
    """A stored YAML file's plain data (``parse_yaml``); a FIFO, a device or non-UTF-8 text
    is one line naming it, as every file read here."""
    return parse_yaml(read_text(path, what, key), path, what)


def _no_constant(name: str):
    raise ValueError(f"{name} is not a JSON value")


def _finite_float(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):  # 1e999 overflows to inf without being an Infinity literal
        raise ValueError(f"number {text[:40]} is out of the finite float range")
    return value


def parse_json(text: str):
    """``json.loads`` without NaN and Infinity, which no writer here emits (allow_nan=False)
    and no strict reader (a browser, the dashboard's server) accepts, whether spelt as a
    constant or as a number that overflows (``1e999``). Raises ValueError (a JSONDecodeError
    names the line and column) or RecursionError (nested too deeply)."""
    return json.loads(text, parse_constant=_no_constant, parse_float=_finite_float)

def read_json_object(path: str | Path, what: str | None = None) -> dict:
    """A JSON file that must hold an object; a FIFO or device, a cut, non-UTF-8, NaN-holding
    or non-object file names itself."""
    path = Path(path)
    what = what or path.name
    text = read_text(path, what)
    try:
        obj = parse_json(text)
    except ValueError as exc:  # JSONDecodeError (it names the line and column) or a constant
        raise AnomalyzooError(f"corrupt {what}: {exc}", path=path) from None
    except RecursionError:
        raise AnomalyzooError(f"corrupt {what}: nested too deeply", path=path) from None
    if not isinstance(obj, dict):
        raise AnomalyzooError(f"{what} is not a JSON object", path=path)
    return obj



# what each kind of field holds, as said in the error; "<kind> or null" also takes None
# (JSON null, an empty CSV cell)
_WANTED = {"index": "an integer >= 0", "number": "a finite number", "flag": "0 or 1",
           "text": "non-empty text"}
_INDEX = re.compile(r"[0-9]{1,18}")  # ASCII digits that fit int64 (int() takes '1_0', '٣')
_NUMBER = re.compile(r"[+-]?([0-9]+\.?[0-9]*|\.[0-9]+)([eE][+-]?[0-9]+)?")  # no nan, inf, 1_0


def cell(text: str, kind: str):
    """A CSV cell's text as the JSON value ``field`` checks; text that is not a ``kind``
    stays text, for ``field`` to refuse."""
    base = kind.removesuffix(" or null")
    if base != kind and text == "":
        return None
    if base in ("index", "flag") and _INDEX.fullmatch(text):
        return int(text)
    if base == "number" and _NUMBER.fullmatch(text):
        return float(text)
    return text


def _is(value, kind: str) -> bool:
    integer = isinstance(value, int) and not isinstance(value, bool)
    if kind.endswith(" or null"):
        return value is None or _is(value, kind.removesuffix(" or null"))
    return {"index": integer and 0 <= value < 2**63,
            "number": (integer and abs(value) < 2**63)
                      or (isinstance(value, float) and math.isfinite(value)),
            "flag": integer and value in (0, 1),
            "text": isinstance(value, str) and value != ""}[kind]


def field(value, kind: str, name: str, path: str | Path, line: int | None = None):
    """``value`` when it is a ``kind`` (a key of _WANTED, maybe with " or null"; bools are
    never numbers), else one line naming the file, the line and the field."""
    if not _is(value, kind):
        base = kind.removesuffix(" or null")
        wanted = _WANTED[base] + (" or null" if base != kind else "")
        shown = repr(value) if len(repr(value)) <= 40 else repr(value)[:40] + "..."
        raise AnomalyzooError(f"'{name}' must be {wanted}, got {shown}", path=path, line=line)
    return value


def csv_rows(text: str, path: str | Path) -> list[tuple[int, list[str]]]:
    """``(line, cells)`` of CSV text; csv's own errors (an overlong field) name the line."""
    reader = csv.reader(io.StringIO(text, newline=""))
    try:
        return [(reader.line_num, row) for row in reader]
    except csv.Error as exc:
        raise AnomalyzooError(f"not valid CSV: {exc}", path=path, line=reader.line_num + 1) from None
