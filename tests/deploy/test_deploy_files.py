"""The files a deployment reads (export.json and the files it names, a run's metrics.json and
config.yaml), crafted or damaged: one line naming the file and the key, never a traceback."""
import os
import re
from pathlib import Path

import pytest
import yaml
from conftest import compose_cfg, shared_copy

from anomalyzoo.deploy.model import load_deployed
from anomalyzoo.errors import AnomalyzooError


def _refused(directory: Path) -> AnomalyzooError:
    with pytest.raises(AnomalyzooError) as err:
        load_deployed(directory)
    assert "\n" not in str(err.value)
    return err.value


@pytest.mark.parametrize("key,name", [("onnx", "model\0.onnx"), ("weights", "weights\0.pt")])
def test_a_nul_byte_in_an_export_file_name_is_one_line(exported, tmp_path, key, name):
    """was ValueError: embedded null byte"""
    shared = shared_copy(exported, tmp_path / "export", "export.json",
                         lambda m: m["files"].update({key: name}))
    err = _refused(shared)
    assert err.path == str(shared / "export.json") and err.key == f"files.{key}"
    assert "must be a file name inside the export directory, got " + repr(name) in err.message


def _self_loop(export_dir: Path, name: str) -> str:
    (export_dir / name).unlink()
    os.symlink(name, export_dir / name)
    return name


def _two_link_loop(export_dir: Path, name: str) -> str:
    os.symlink("loop_b", export_dir / "loop_a")
    os.symlink("loop_a", export_dir / "loop_b")
    return "loop_a"


@pytest.mark.parametrize("key,file", [("onnx", "model.onnx"), ("weights", "weights.pt")])
@pytest.mark.parametrize("loop", [_self_loop, _two_link_loop], ids=["self", "two-links"])
def test_a_symlink_loop_as_an_export_file_is_one_line(exported, tmp_path, key, file, loop):
    """was RuntimeError: Symlink loop, from Path.resolve"""
    shared = shared_copy(exported, tmp_path / "export")
    named = loop(shared, file)
    meta = shared / "export.json"
    meta.write_text(meta.read_text().replace(f'"{key}": "{file}"', f'"{key}": "{named}"'))
    err = _refused(shared)
    assert err.path == str(shared / named) and err.key == f"files.{key}"
    assert "symbolic links" in err.message


def _config(edit):
    def apply(run_dir: Path) -> None:
        path = run_dir / "config.yaml"
        cfg = yaml.safe_load(path.read_text())
        edit(cfg)
        path.write_text(yaml.safe_dump(cfg))
    return apply


@pytest.mark.parametrize("edit,key,message", [
    # was TypeError: load_run did not wrap build_network
    (lambda c: c["model"]["encoder"].update(banana=1), "model",
     "the model config does not build a network: TypeError: .*unexpected keyword argument 'banana'"),
    (lambda c: c["model"].update(name="nope"), "model.name", "unknown model 'nope'; available: .*tiny_ae"),
    (lambda c: c["score"].update(name="nope"), "score.name", "unknown score 'nope'; available: .*rmse"),
    # was an allocator error (64 GB); anomalyzoo/ranges.py bounds the key
    (lambda c: c["model"]["encoder"].update(latent_channels=10 ** 9), "model.encoder.latent_channels",
     "got 1000000000; allowed"),
], ids=["encoder-key", "model-name", "score-name", "latent-channels"])
def test_a_crafted_run_config_is_one_line_naming_config_yaml_and_the_key(trained_run, tmp_path,
                                                                        edit, key, message):
    shared = shared_copy(trained_run, tmp_path / "shared")
    _config(edit)(shared)
    err = _refused(shared)
    assert err.path == str(shared / "config.yaml") and err.key == key
    assert re.search(message, err.message)


def test_a_size_within_its_range_that_does_not_fit_the_checkpoint_is_refused_before_allocating(
        trained_run, tmp_path):
    """The network is built on the meta device and matched with the checkpoint first: a crafted
    size is refused by the shapes, never by the allocator."""
    shared = shared_copy(trained_run, tmp_path / "shared")
    _config(lambda c: c["model"]["encoder"].update(latent_channels=4096))(shared)
    err = _refused(shared)
    assert err.path == str(shared / "checkpoints")
    assert "the state dict does not fit the model config of config.yaml" in err.message
    assert "the model config builds (16, 4096, 1, 1)" in err.message


@pytest.mark.parametrize("params", [[1, 2], "text", 3])
def test_metrics_json_params_that_are_not_a_mapping_are_one_line(trained_run, tmp_path, params):
    """was AttributeError: 'list' object has no attribute 'get'"""
    shared = shared_copy(trained_run, tmp_path / "shared", "metrics.json",
                         lambda m: m.update(params=params))
    err = _refused(shared)
    assert err.path == str(shared / "metrics.json") and err.key == "params"
    assert err.message == f"params must be a mapping, got {params!r}"


@pytest.mark.parametrize("which", ["run", "export"])
def test_an_unknown_stored_threshold_name_names_the_file_and_the_key(trained_run, exported, tmp_path,
                                                                   which):
    directory, file = (trained_run, "metrics.json") if which == "run" else (exported, "export.json")
    shared = shared_copy(directory, tmp_path / "shared", file,
                         lambda m: m["threshold"].update(name="nope"))
    err = _refused(shared)
    assert err.path == str(shared / file) and err.key == "threshold.name"
    assert err.message.startswith("unknown threshold policy 'nope'; available: ")


@pytest.mark.parametrize("group, value, key", [("threshold", "nope", "threshold.name"),
                                               ("score", "nope", "score.name")])
def test_re_evaluating_a_run_whose_config_names_an_unknown_part_names_config_yaml(
        trained_run, tmp_path, monkeypatch, group, value, key):
    """task=test keeps the run's own score and threshold when the command names none: an unknown
    name there is the run file's fault, and the line says which file."""
    from omegaconf import OmegaConf

    from anomalyzoo.engine import reevaluate
    from anomalyzoo.overrides import named_settings
    from anomalyzoo.tasks import run

    # as the real command line that names no score and no threshold
    monkeypatch.setattr(reevaluate, "command_line_settings", lambda: named_settings([]))
    shared = shared_copy(trained_run, tmp_path / "shared")
    saved = OmegaConf.load(shared / "config.yaml")
    saved[group].name = value
    (shared / "config.yaml").write_text(OmegaConf.to_yaml(saved))
    out = tmp_path / "rescored"
    with pytest.raises(AnomalyzooError) as info:
        run(compose_cfg(["task=test", f"from_run={shared}", f"run_dir={out}"]))
    assert info.value.path == str(shared / "config.yaml") and info.value.key == key
    assert "\n" not in str(info.value) and not out.exists()
