"""No hangs and no crash (issue 36): an alias bomb in a stored YAML file, a special file among
the plugins, a negative camera index and a pace near zero are each one line; an export that
failed on a full disk leaves a directory its own retry may use.

The command-line cases run with a timeout (conftest.deadline), so a regression that hangs
fails the test instead of the suite."""
from __future__ import annotations

import errno
import os
import socket
import subprocess
import sys
from contextlib import contextmanager
from pathlib import Path

import pytest
import yaml
from conftest import compose_cfg, deadline
from omegaconf import OmegaConf
from omegaconf._utils import get_yaml_loader

from anomalyzoo import registry
from anomalyzoo.tasks import run
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.runs import writing
from anomalyzoo.runs.owner import RunDirRefused, check_same_run
from anomalyzoo.runs.reading import MAX_YAML_NODES, parse_yaml
from anomalyzoo.runs.rundir import RunDir
from anomalyzoo.stream.source import FrameReader, open_capture
from anomalyzoo.stream.sources import MultiSource
from anomalyzoo.sweep import results as sweep_results

ROOT = Path(__file__).resolve().parents[2]


def alias_bomb(levels: int, fan: int = 10) -> str:
    """A "billion laughs" mapping: each level's anchor is a list of ``fan`` aliases of the
    level below, so the last one expands to fan**levels strings."""
    lines = ["l0: &l0 [" + ", ".join(['"lol"'] * fan) + "]"]
    lines += [f"l{i}: &l{i} [" + ", ".join([f"*l{i - 1}"] * fan) + "]" for i in range(1, levels)]
    return "\n".join(lines) + "\n"


def cli(*args: str, env: dict | None = None, cwd: Path = ROOT) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "anomalyzoo", *args], cwd=cwd,
                          env={**os.environ, "OMP_NUM_THREADS": "1", **(env or {})},
                          capture_output=True, text=True, timeout=deadline(60))


def error_lines(res: subprocess.CompletedProcess) -> list[str]:
    return [line for line in res.stderr.splitlines() if line.startswith("error:")]


@pytest.fixture
def nothing_expanded(monkeypatch):
    """Fail the test if a refused YAML file reaches OmegaConf or PyYAML's constructor."""
    def expanded(*args, **kwargs):
        raise AssertionError("an alias bomb reached the constructor")

    monkeypatch.setattr(OmegaConf, "create", expanded)
    monkeypatch.setattr(yaml.constructor.BaseConstructor, "construct_document", expanded)


def _config(path: Path) -> None:
    (path / "config.yaml").write_text(alias_bomb(9))  # 1.0 KB of text, 10^9 strings
    RunDir(path).config()


RESUMING = OmegaConf.create({"task": "fit"})  # made before nothing_expanded patches create


def _resume(path: Path) -> None:
    (path / "config.yaml").write_text(alias_bomb(9))
    check_same_run(path / "config.yaml", RESUMING)


def _sweep(path: Path) -> None:
    (path / ".hydra").mkdir()
    (path / ".hydra" / "overrides.yaml").write_text(alias_bomb(9))
    sweep_results.job_overrides(path)


@pytest.mark.parametrize("reader,name", [(_config, "config.yaml"), (_resume, "config.yaml"),
                                         (_sweep, ".hydra/overrides.yaml")],
                         ids=["run-config", "resume", "sweep-overrides"])
def test_an_alias_bomb_is_refused_before_anything_expands(tmp_path, nothing_expanded, reader,
                                                          name):
    """test, export, stream and the dashboard read a run's config through RunDir.config,
    resume through check_same_run, the sweep table a job's overrides: each refuses the file
    in one line naming it, and OmegaConf never sees it."""
    with pytest.raises(AnomalyzooError) as err:
        reader(tmp_path)
    assert err.value.path == str(tmp_path / name)
    assert f"would expand it past {MAX_YAML_NODES} nodes" in str(err.value)
    assert "\n" not in str(err.value)
    if reader is _resume:
        assert isinstance(err.value, RunDirRefused)  # nothing was written into run_dir


def test_a_deep_alias_bomb_and_a_self_alias_are_refused(nothing_expanded):
    """Forty levels (10^40 strings) stop at the cap like nine; an alias inside its own anchor
    would expand forever."""
    with pytest.raises(AnomalyzooError, match="would expand it past"):
        parse_yaml(alias_bomb(40), "deep.yaml", "the run's config")
    with pytest.raises(AnomalyzooError, match="an alias to a node that contains it"):
        parse_yaml("a: &x [1, *x]\n", "loop.yaml", "the run's config")


def test_yaml_within_the_cap_parses_as_omegaconf_loads_it():
    text = ("base: &base {lr: 1e-3, layers: [1, 2]}\nmodel: *base\nseed: 0\nwhen: 2024-01-01\n"
            + alias_bomb(4))  # 10^4 strings: under the cap
    parsed = parse_yaml(text, "ok.yaml")
    assert parsed == yaml.load(text, Loader=get_yaml_loader())
    assert parsed["model"] == {"lr": 0.001, "layers": [1, 2]}  # OmegaConf's float rule
    assert parsed["when"] == "2024-01-01"  # no timestamps, as OmegaConf
    with pytest.raises(AnomalyzooError, match="found duplicate key a") as err:
        parse_yaml("a: 1\na: 2\n", "dup.yaml")
    assert err.value.line == 2


def test_an_alias_bomb_run_is_one_line_on_the_command_line(tmp_path):
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "config.yaml").write_text(alias_bomb(9))
    res = cli("task=export", f"from_run={tmp_path / 'run'}", f"run_dir={tmp_path / 'out'}")
    assert res.returncode == 2, res.stderr[-2000:]
    assert len(error_lines(res)) == 1 and "config.yaml" in error_lines(res)[0]
    assert "Traceback" not in res.stderr and not (tmp_path / "out").exists()


@contextmanager
def special_file(path: Path, kind: str):
    if kind == "fifo":
        os.mkfifo(path)
        yield
        return
    with socket.socket(socket.AF_UNIX) as sock:
        sock.bind(str(path))
        yield


@pytest.mark.parametrize("kind", ["fifo", "socket"])
def test_a_special_file_among_the_plugins_is_refused(tmp_path, monkeypatch, kind):
    with special_file(tmp_path / "evil.py", kind):
        monkeypatch.setenv("ANOMALYZOO_PLUGINS", str(tmp_path))
        with pytest.raises(AnomalyzooError, match="plugin file is not a regular file") as err:
            registry.plugin_files()
    assert err.value.path == str(tmp_path / "evil.py")


def test_a_fifo_among_the_plugins_does_not_hang_help(tmp_path):
    os.mkfifo(tmp_path / "evil.py")
    res = cli("--help", env={"ANOMALYZOO_PLUGINS": str(tmp_path)})
    assert res.returncode == 2
    assert error_lines(res) == [f"error: {tmp_path / 'evil.py'}: plugin file is not a regular "
                                f"file (a FIFO, a device, a socket or a directory); refused, as "
                                f"importing it could block or never end"]


def test_a_negative_camera_index_is_refused_not_a_segfault(trained_run, tmp_path):
    """cv2.VideoCapture(-1) segfaults (exit 139): refused before OpenCV sees it."""
    res = cli("task=stream", f"from_run={trained_run}", "source=-1",
              f"run_dir={tmp_path / 'stream'}")
    assert res.returncode == 2, res.stderr[-2000:]
    assert error_lines(res) == ["error: key 'source': a camera index is 0 to 9999 (0 is the "
                                "first camera), got -1"]


@pytest.mark.parametrize("source,message", [
    ("10000", "a camera index is 0 to 9999"),  # past OpenCV's C int would be a traceback
    ("\u00b2", "video file does not exist"),  # isdigit() but not int(): a file name
])
def test_other_camera_like_sources_are_one_line(source, message):
    with pytest.raises(AnomalyzooError, match=message) as err:
        open_capture(source)
    assert err.value.key == "source"


def test_a_pace_near_zero_names_its_own_key(trained_run, tiny_saras, tmp_path):
    """stream.pace_fps=1e-300 overflowed the reader's wait, reported as a fault of 'source'."""
    with pytest.raises(AnomalyzooError) as err:
        run(compose_cfg(["task=stream", f"from_run={trained_run}",
                         f"source={tiny_saras / 'test' / 'test_1.mp4'}",
                         f"run_dir={tmp_path / 'stream'}", "stream.mode=realtime",
                         "stream.pace_fps=1e-300"]))
    assert err.value.key == "stream.pace_fps" and "got 1e-300" in str(err.value)
    assert not (tmp_path / "stream").exists()  # refused before the claim
    video = tiny_saras / "test" / "test_1.mp4"
    with pytest.raises(AnomalyzooError, match="finite number of frames/s >= 0.1"):
        FrameReader(video, 16, realtime=True, pace_fps=0.05)
    with pytest.raises(AnomalyzooError) as err:  # a stream's setting, not one source's fault
        MultiSource([video, video], 16, realtime=True, pace_fps=1e-300)
    assert str(err.value).startswith("key 'stream.pace_fps': must be null")


def test_an_export_that_failed_on_a_full_disk_may_be_retried(trained_run, tmp_path, monkeypatch):
    """The disk fills up as weights.pt is written, after model.onnx: the failed export
    removes what it wrote, so the same command, once there is space, exports there."""
    real = writing.atomic_file
    failed = []

    def full_once(path, *args, **kwargs):
        if Path(path).name == "weights.pt" and not failed:
            failed.append(path)
            raise writing.write_failed(path, OSError(errno.ENOSPC, os.strerror(errno.ENOSPC)),
                                       writing.KEPT)
        return real(path, *args, **kwargs)

    out = tmp_path / "export"
    command = ["task=export", f"from_run={trained_run}", f"run_dir={out}"]
    monkeypatch.setattr(writing, "atomic_file", full_once)
    with pytest.raises(AnomalyzooError, match="No space left on device: the disk is full"):
        run(compose_cfg(command))
    assert failed and not {"model.onnx", "weights.pt", "export.json"} & set(os.listdir(out))
    monkeypatch.setattr(writing, "atomic_file", real)  # space again
    meta = run(compose_cfg(command))
    assert meta["export_dir"] == str(out)
    assert {"model.onnx", "weights.pt", "export.json"} <= set(os.listdir(out))
