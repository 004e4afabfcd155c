"""Shared fixtures: one tiny on-disk SARAS-layout dataset per session, composed configs.

Under pytest-xdist (`make test` runs ``-n 2 --dist loadfile``) every worker is its own
process with its own session fixtures, basetemp and $ANOMALYZOO_CACHE; see
``pytest_xdist_make_scheduler`` and ``pytest_collection_modifyitems`` for how test files
are handed to the workers.
"""
from __future__ import annotations

import os
import shutil
import signal
import tempfile
import time
import warnings
from pathlib import Path

import av
import cv2
import numpy as np
import pytest
import torch

from anomalyzoo.config import CONF_DIR, compose  # noqa: F401  (CONF_DIR: tests that read conf/)
from anomalyzoo.registry import load_all

load_all()

# xdist workers on a 2-core box: one intra-op thread each (and in the processes they start),
# so two workers do not oversubscribe the cores and spin-wait on each other.
if int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1")) > 1:
    torch.set_num_threads(1)
    os.environ.setdefault("OMP_NUM_THREADS", "1")

# Test files that reuse another file's expensive work (through the worker's basetemp or a
# session fixture) run on the same xdist worker, else each worker builds it: the notebooks
# read test_sweep's sweep, the extreme-value table builds on test_ranges' every_config.
# Paths below tests/.
SAME_WORKER_AS = {"project/test_notebooks.py": "sweep/test_sweep.py",
                  "trust/test_extremes.py": "config/test_ranges.py"}


def worker_group(test_file: str) -> str:
    """The path of the file whose worker a test file (a node id's path part, as
    ``tests/project/test_notebooks.py``) runs on: its SAME_WORKER_AS partner, else itself."""
    for file, partner in SAME_WORKER_AS.items():
        if test_file == file or test_file.endswith("/" + file):
            return test_file[: len(test_file) - len(file)] + partner
    return test_file


def scene_images(style: str, n: int) -> list[np.ndarray]:
    """``n`` BGR frames of one synthetic scene (field stop, vessels, highlights), 480x270."""
    from anomalyzoo.data.synthetic.render import STYLES, Scene

    return [f.image for f in Scene((0,), STYLES[style], (480, 270), 25.0, n, [], 1.0).frames()]


def write_with_pyav(path: Path, images: list[np.ndarray], size: tuple[int, int], *,
                    codec: str = "mpeg4", pix_fmt: str = "yuv420p", colorspace: str | None = None,
                    color_range: str | None = None, rotation: int = 0, title: str | None = None,
                    metadata_encoding: str = "utf-8") -> Path:
    """A video of ``images`` (BGR, resized to ``size``) written by PyAV, which can tag what
    OpenCV's writer cannot: display rotation, title, pixel format, colour matrix and range."""
    with av.open(str(path), "w", metadata_encoding=metadata_encoding) as container:
        if title is not None:
            container.metadata["title"] = title
        stream = container.add_stream(codec, rate=25)
        stream.width, stream.height = size
        stream.pix_fmt = pix_fmt
        if rotation:
            stream.set_display_rotation(rotation)
        for image in images:
            frame = av.VideoFrame.from_ndarray(
                cv2.resize(image, size, interpolation=cv2.INTER_AREA), format="bgr24")
            if colorspace is not None:
                frame = frame.reformat(format=pix_fmt, dst_colorspace=colorspace,
                                       dst_color_range=color_range)
            for packet in stream.encode(frame):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)
    return path


def pytest_configure(config):
    """$ANOMALYZOO_CACHE (frame cache, synthetic copies, the infer.path=auto probe) is a fresh
    directory per process (per xdist worker), never the user's real cache. Set before the test
    modules are imported, so environments they copy from os.environ at import (the subprocess
    ENVs of test_sweep/test_scaleout) get it too."""
    config._anomalyzoo_cache = tempfile.mkdtemp(prefix="anomalyzoo_cache_")
    config._anomalyzoo_cache_before = os.environ.get("ANOMALYZOO_CACHE")
    os.environ["ANOMALYZOO_CACHE"] = config._anomalyzoo_cache


def pytest_unconfigure(config):
    cache = getattr(config, "_anomalyzoo_cache", None)
    if cache is None:
        return
    before = config._anomalyzoo_cache_before
    if before is None:
        os.environ.pop("ANOMALYZOO_CACHE", None)
    else:
        os.environ["ANOMALYZOO_CACHE"] = before
    shutil.rmtree(cache, ignore_errors=True)


@pytest.hookimpl(optionalhook=True)  # an xdist hook: no error where xdist is not installed
def pytest_xdist_make_scheduler(config, log):
    """``--dist loadfile``, except that a file in SAME_WORKER_AS runs with its partner file.
    (Not ``--dist loadgroup`` with xdist_group marks: on pytest 9.2 xdist 3.8 drops the
    groups silently, pytest-dev/pytest-xdist#1386.)"""
    if config.getvalue("dist") != "loadfile":
        return None
    from xdist.scheduler import LoadFileScheduling

    class LoadFileWithPartners(LoadFileScheduling):
        def _split_scope(self, nodeid: str) -> str:
            return worker_group(super()._split_scope(nodeid))

    return LoadFileWithPartners(config, log)


def pytest_collection_modifyitems(config, items):
    """On an xdist worker: the files (with their partners) that hold slow tests first, each
    file's tests kept together in their order. With ``--no-loadscope-reorder`` (the Makefile)
    xdist hands the files out in this order, so the long ones start at once and the many
    quick files fill in behind them, instead of a long file starting last."""
    if not os.environ.get("PYTEST_XDIST_WORKER"):
        return
    group = {item: worker_group(item.nodeid.partition("::")[0]) for item in items}
    slow = {group[item] for item in items if item.get_closest_marker("slow")}
    first: dict[str, int] = {}
    for i, item in enumerate(items):
        first.setdefault(group[item], i)
    items.sort(key=lambda item: (group[item] not in slow, first[group[item]]))


# A pure-Python loop's time on a quiet core of the 2-core CI machine (tests/conftest.py
# machine_slowdown): what "1x" means for the deadlines below.
PROBE_QUIET_S = 0.006
MAX_SLOWDOWN = 20.0


def machine_slowdown() -> float:
    """How many times slower than a quiet 2-core machine this one runs right now: the larger
    of a short CPU probe against its quiet time and the load average per core, at least 1.
    ``$ANOMALYZOO_TEST_SLOWDOWN`` sets it outright. Measured at each call: a CI box's load
    changes over a suite."""
    if os.environ.get("ANOMALYZOO_TEST_SLOWDOWN"):
        return float(os.environ["ANOMALYZOO_TEST_SLOWDOWN"])
    took = []
    for _ in range(3):
        t0 = time.perf_counter()
        sum(i * i for i in range(200_000))
        took.append(time.perf_counter() - t0)
    probe = sorted(took)[1] / PROBE_QUIET_S
    load = os.getloadavg()[0] / (os.cpu_count() or 1)
    return min(MAX_SLOWDOWN, max(1.0, probe, load))


def deadline(seconds: float) -> float:
    """A wait's deadline in seconds, scaled by how slow the machine is now: a test that waits
    on a stream, a browser or a server waits for the event it needs, and only fails when the
    event is late for this machine, not for a quiet one."""
    return seconds * machine_slowdown()


def wait_for_first_frame(proc, out: Path) -> None:
    """Until a stream started as ``proc`` has written a frame to ``out / "stream.jsonl"``; a
    stream that exits first, or scores nothing in time for this machine, fails the test."""
    give_up = time.monotonic() + deadline(120)
    frames = out / "stream.jsonl"
    while not (frames.is_file() and frames.stat().st_size > 0):
        assert proc.poll() is None, proc.communicate()[1][-2000:]
        assert time.monotonic() < give_up, "no frame scored in time"
        time.sleep(0.01)


@pytest.fixture(scope="session")
def tiny_saras(tmp_path_factory) -> Path:
    """4 normal train clips + 2 test clips with smoke / bleeding spans, 48x32 px."""
    from data_fixtures import write_saras

    root = tmp_path_factory.mktemp("tiny_saras") / "saras"
    return write_saras(root, {f"clip_{i}": 40 for i in range(4)}, {"test_1": 60, "test_2": 60},
                       [("test_1", 20, 39, "smoke"), ("test_2", 10, 30, "bleeding")])


def compose_cfg(overrides: list[str]):
    return compose(overrides)


def shared_copy(directory: Path, dest: Path, edit_json: str | None = None, edit=None) -> Path:
    """A copy of a run or export directory, as a colleague would share it; ``edit`` changes the
    JSON object of its file ``edit_json`` (metrics.json, export.json) in place."""
    import json

    shared = Path(shutil.copytree(directory, dest))
    if edit_json is not None:
        path = shared / edit_json
        tree = json.loads(path.read_text())
        edit(tree)
        path.write_text(json.dumps(tree))
    return shared


def refusals_of_every_task(tmp_path: Path, overrides: list[str]) -> dict:
    """task -> the AnomalyzooError ``run`` raises for fit, test, stream and export on
    ``overrides``, each before any work: data.root and from_run name nothing, and no
    run_dir is created."""
    from anomalyzoo.tasks import run
    from anomalyzoo.errors import AnomalyzooError

    errors = {}
    for task in ("fit", "test", "stream", "export"):
        cfg = compose_cfg([f"task={task}", f"data.root={tmp_path / 'missing'}",
                           f"from_run={tmp_path / 'no_run'}", f"run_dir={tmp_path / 'run'}",
                           *overrides])
        with pytest.raises(AnomalyzooError) as err:
            run(cfg)
        assert not (tmp_path / "run").exists(), task
        errors[task] = err.value
    return errors


def every_choice() -> list[list[str]]:
    """One override list per option of every conf/ group and every published plugin config."""
    from hydra.core.config_store import ConfigStore

    conf, store = Path(CONF_DIR), ConfigStore.instance()
    choices = []
    for group in sorted(p.name for p in conf.iterdir() if p.is_dir() and p.name != "hydra"):
        names = {p.stem for p in (conf / group).glob("*.yaml")}
        names |= {n.removesuffix(".yaml") for n in store.list(group)
                  if n.endswith(".yaml")} if group in store.repo else set()
        choices += [[f"{group}={n}"] for n in sorted(names)]
    return choices


@pytest.fixture(scope="session")
def every_config() -> list[tuple[list[str], object]]:
    """(overrides, composed config) per option of every group (every_choice): composing is
    Hydra's ~0.1 s each, so the range tests and the extreme-value table share one pass (their
    files run on one worker: SAME_WORKER_AS). Read-only: a test that sets values changes a
    ``copy.deepcopy`` of a config."""
    return [(overrides, compose_cfg(overrides)) for overrides in every_choice()]


def config_leaves(node, prefix=""):
    """(dotted key, value) of every setting of a plain config container; a list of numbers
    (model.bins) is one setting."""
    if isinstance(node, dict):
        for k, v in node.items():
            yield from config_leaves(v, f"{prefix}.{k}" if prefix else str(k))
    elif isinstance(node, list):
        if node and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in node):
            yield prefix, node
        elif not node or any(isinstance(v, (dict, list)) for v in node):
            for i, v in enumerate(node):
                yield from config_leaves(v, f"{prefix}.{i}")
    else:
        yield prefix, node


def number_like(value) -> bool:
    """A number, a list of numbers, null (a number's 'unset'), ``???`` or an interpolation
    (``${model.input_size}``): what could be a number the range table must cover."""
    if isinstance(value, bool):
        return False
    if isinstance(value, (int, float, list)) or value is None:
        return True
    return isinstance(value, str) and (value == "???" or value.startswith("${"))


@pytest.fixture
def tiny_overrides(tiny_saras, tmp_path) -> list[str]:
    return ["model=tiny_ae", f"data.root={tiny_saras}", "data.stride=2", "data.calib_videos=1",
            f"data.cache_dir={tmp_path / 'cache'}", f"run_dir={tmp_path / 'run'}",
            "trainer.max_epochs=1", "trainer.enable_progress_bar=false"]


def tiny_train_overrides(tiny_saras: Path, tmp: Path, *overrides: str) -> list[str]:
    """train_tiny's overrides (its run in ``tmp / 'run'``), less run_dir."""
    return ["model=tiny_ae", f"data.root={tiny_saras}", "data.stride=2", "data.calib_videos=1",
            f"data.cache_dir={tmp / 'cache'}", "trainer.max_epochs=1",
            "trainer.enable_progress_bar=false", *overrides]


def train_tiny(tiny_saras: Path, tmp: Path, *overrides: str) -> Path:
    """A tiny trained run (tiny_ae, 1 epoch, stride 2) in ``tmp / 'run'``."""
    from anomalyzoo.tasks import run

    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # a 1-epoch 32x32 model trains faster without OpenMP contention
    try:
        run(compose_cfg([*tiny_train_overrides(tiny_saras, tmp), f"run_dir={tmp / 'run'}",
                         *overrides]))
    finally:  # a run that fails on purpose leaves the thread count as it was too
        torch.set_num_threads(threads)
    return tmp / "run"


@pytest.fixture(scope="session")
def trained_run(tiny_saras, tmp_path_factory) -> Path:
    """One tiny run at precision=auto (bf16 with AMX, fp32 without), shared by the
    stream/export tests."""
    return train_tiny(tiny_saras, tmp_path_factory.mktemp("stream_run"))


@pytest.fixture(scope="session", params=["32-true", "bf16-mixed"])
def run_at_precision(request, tiny_saras, tmp_path_factory) -> Path:
    """The tiny run trained and evaluated at each forced precision, on any CPU: bf16 is
    emulated (slow, but tiny) where the CPU has no native bf16."""
    return train_tiny(tiny_saras, tmp_path_factory.mktemp("run_" + request.param),
                      f"trainer.precision={request.param}")


@pytest.fixture(scope="session")
def exported(trained_run, tmp_path_factory) -> Path:
    from anomalyzoo.tasks import run

    out = tmp_path_factory.mktemp("stream_export")
    run(compose_cfg(["task=export", f"from_run={trained_run}", f"run_dir={out}", "export.int8=true"]))
    return out


@pytest.fixture(autouse=True)
def restore_torch_threads():
    """threads sets torch's process-wide thread count; give other tests theirs back."""
    threads = torch.get_num_threads()
    yield
    torch.set_num_threads(threads)


@pytest.fixture(autouse=True)
def restore_sigint_handler(request):
    """The CLI's Ctrl-C handling, and the stream's, set the process's SIGINT handler: every
    test starts with Python's own, the handler a fresh command has, so a test that presses
    Ctrl-C (signal.raise_signal) meets what a user's command meets."""
    found = signal.getsignal(signal.SIGINT)
    if found is not signal.default_int_handler:  # a test before this one left it: say so
        warnings.warn(f"{request.node.nodeid} started with SIGINT handled by {found!r}; "
                      "reset to Python's own")
        signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, signal.default_int_handler)


@pytest.fixture(scope="session", autouse=True)
def quiet_load_bucket():
    """Training's precision=auto caches its probe per load bucket (engine/train_auto.py): the
    suite's own other worker would move fits between buckets, and two fits a test compares
    could then train at different precisions. Every fit in the suite sees a quiet machine;
    tests/engine/test_train_auto.py pins other loads itself and measures the real one."""
    from anomalyzoo.engine import train_auto

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(train_auto, "busy_cores_elsewhere", lambda seconds=0.0: 0.0)
        yield


def rank_bf16_first(monkeypatch) -> None:
    """precision=auto's probe, its timings made to rank bf16-mixed first (at tiny size fp32
    usually wins), so a test sees what each CPU kind decides once bf16 is the faster."""
    from anomalyzoo.engine import train_auto

    real_probe = train_auto.probe

    def bf16_first(*args, **kwargs):
        rows = real_probe(*args, **kwargs)
        for r in rows.values():
            r["fps"] *= 100.0 if r["precision"] == "bf16-mixed" else 1.0
        return rows

    monkeypatch.setattr(train_auto, "probe", bf16_first)
