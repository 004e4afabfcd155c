"""Run and export directories are data: a crafted file is refused and never executed,
an unreadable one is one line naming it, and a rerun never mixes checkpoints."""
import json
import os
import shutil
from pathlib import Path

import pytest
import torch
from conftest import compose_cfg

from anomalyzoo.engine.rundir import RunDir
from anomalyzoo.engine.tasks import run
from anomalyzoo.errors import AnomalyzooError


class RunsCode:
    """Unpickling this calls os.system: what a crafted checkpoint does."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return os.system, (f"touch {self.marker}",)


def craft(path: Path, marker: Path) -> None:
    torch.save({"state_dict": {}, "payload": RunsCode(marker)}, path)


@pytest.fixture
def shared_run(trained_run, tmp_path) -> Path:
    """A copy of the tiny trained run, as a colleague would share it."""
    return Path(shutil.copytree(trained_run, tmp_path / "shared"))


@pytest.mark.parametrize("task", ["stream", "export", "test"])
def test_a_crafted_checkpoint_is_refused_and_runs_nothing(shared_run, tiny_saras, tmp_path, task):
    marker = tmp_path / "pwned"
    for name in ("best.ckpt", "last.ckpt"):
        craft(shared_run / "checkpoints" / name, marker)
    overrides = {"stream": [f"source={tiny_saras / 'test' / 'test_1.mp4'}", "infer.path=eager",
                            "stream.console=false"],
                 "export": [],
                 # a score that is not stored makes task=test reload the checkpoint
                 "test": ["score=patch_max", "score.patch=4"]}[task]
    with pytest.raises(AnomalyzooError, match="refused to load, it may be crafted: .*posix.system"):
        run(compose_cfg([f"task={task}", f"from_run={shared_run}", f"run_dir={tmp_path / 'out'}",
                         *overrides]))
    assert not marker.exists()


def test_a_crafted_pt2_is_never_loaded_by_the_onnx_path(exported, tiny_saras, tmp_path):
    shared = Path(shutil.copytree(exported, tmp_path / "export"))
    marker = tmp_path / "pwned"
    craft(shared / "model.pt2", marker)
    summary = run(compose_cfg(["task=stream", f"from_run={shared}", "infer.path=onnx",
                               f"source={tiny_saras / 'test' / 'test_1.mp4'}", "stream.console=false",
                               f"run_dir={tmp_path / 'out'}"]))
    assert summary["completed"] and summary["frames_scored"] > 0
    assert not marker.exists()


def _rewrite_meta(export_dir: Path, edit) -> None:
    meta_path = export_dir / "export.json"
    meta = json.loads(meta_path.read_text())
    edit(meta)
    meta_path.write_text(json.dumps(meta))


@pytest.mark.parametrize("edit,message", [
    (lambda m: m["files"].update(onnx="/etc/passwd"), "files.onnx.*file name inside"),
    (lambda m: m["files"].update(onnx="../model.onnx"), "files.onnx.*file name inside"),
    (lambda m: m.update(format_version=99), "format_version 99 is not supported"),
    (lambda m: m["threshold"].update(high=float("inf")), "threshold high must be a finite number"),
    (lambda m: m["threshold"].update(low=1e9, high=1.0), "low 1000000000.0 is above high 1.0"),
    (lambda m: m["threshold"].update(low=-2e9, high=-1e9), "high -1000000000.0 is negative"),
    (lambda m: m.clear(), "format_version None"),
    (lambda m: m["preprocessing"].update(image_size="big"), "preprocessing.image_size"),
])
def test_export_json_is_validated(exported, tmp_path, edit, message):
    shared = Path(shutil.copytree(exported, tmp_path / "export"))
    _rewrite_meta(shared, edit)
    from anomalyzoo.engine.export import load_deployed

    with pytest.raises(AnomalyzooError, match=message) as err:
        load_deployed(shared)
    assert "export.json" in str(err.value)


def test_invalid_export_json_is_one_line(exported, tmp_path):
    from anomalyzoo.engine.export import load_deployed

    shared = Path(shutil.copytree(exported, tmp_path / "export"))
    (shared / "export.json").write_text("{not json")
    with pytest.raises(AnomalyzooError, match="export.json: corrupt export.json"):
        load_deployed(shared)


@pytest.mark.parametrize("name,content,message", [
    ("metrics.json", "{trunc", "corrupt metrics.json"),
    ("errors.npz", "not a zip", "errors.npz.*cannot read"),
    ("config.yaml", "a: [unclosed", "cannot parse the run's config"),
])
def test_corrupt_run_files_are_one_line_errors(shared_run, tmp_path, name, content, message):
    (shared_run / name).write_text(content)
    with pytest.raises(AnomalyzooError, match=message):
        run(compose_cfg(["task=test", f"from_run={shared_run}", f"run_dir={tmp_path / 'out'}"]))


def test_a_truncated_best_checkpoint_falls_back_to_last(shared_run, caplog):
    best = shared_run / "checkpoints" / "best.ckpt"
    best.write_bytes(best.read_bytes()[:100])
    state = RunDir.open(shared_run).state_dict()
    assert state and all(torch.is_tensor(v) for v in state.values())
    assert "using last.ckpt instead" in caplog.text


def test_every_consumer_loads_the_checkpoint_metrics_json_names(shared_run):
    metrics = json.loads((shared_run / "metrics.json").read_text())
    run_dir = RunDir.open(shared_run)
    assert run_dir.checkpoints()[0].name == metrics["params"]["best_checkpoint"]
    # a stray file name that leads elsewhere is ignored, never followed
    metrics["params"]["best_checkpoint"] = "../../elsewhere.ckpt"
    (shared_run / "metrics.json").write_text(json.dumps(metrics))
    assert [p.name for p in run_dir.checkpoints()] == ["best.ckpt", "last.ckpt"]
