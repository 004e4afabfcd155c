"""task=export: files, metadata with the fitted threshold, and streaming from the export."""
import json

import numpy as np
import onnxruntime as ort
import pytest
import torch
from omegaconf import OmegaConf
from helpers.streams import read_jsonl, stream_run

from anomalyzoo.deploy.model import ERROR, load_deployed
from anomalyzoo.engine.build import load_system
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.runs.rundir import RunDir


def test_export_writes_models_and_metadata(exported, trained_run):
    meta = json.loads((exported / "export.json").read_text())
    run_metrics = json.loads((trained_run / "metrics.json").read_text())
    assert meta["threshold"] == run_metrics["threshold"]
    assert meta["threshold"]["name"] == "dual" and meta["threshold"]["low"] < meta["threshold"]["high"]
    assert meta["score"] == {"name": "rmse"} and meta["format_version"] == 4
    assert meta["io"] == {"input": "images", "output": "recon"}  # a reconstruction, not errors
    train_cfg = RunDir.open(trained_run).config()
    assert meta["model"] == OmegaConf.to_container(train_cfg.model, resolve=True)
    assert meta["model"]["name"] == "tiny_ae" and meta["model"]["encoder"]["width"] == 8
    assert set(meta["files"]) == {"onnx", "weights", "onnx_int8"} and not (exported / "model.pt2").exists()
    assert meta["preprocessing"]["image_size"] == 32 and meta["preprocessing"]["stride"] == 2
    assert meta["preprocessing"]["colour_order"].startswith("RGB")
    assert meta["training_run"] == str(trained_run.resolve())
    # the path the test stage ran: what the stream's auto checks its candidates against
    assert meta["infer_path"] == run_metrics["params"]["infer_path"]
    for name in meta["files"].values():
        assert (exported / name).is_file(), name
    state = torch.load(exported / meta["files"]["weights"], weights_only=True)["state_dict"]
    net = load_system(RunDir.open(trained_run)).net
    assert state.keys() == net.state_dict().keys()
    assert all(torch.equal(state[k], v) for k, v in net.state_dict().items())
    session = ort.InferenceSession(str(exported / meta["files"]["onnx"]))
    x = np.random.default_rng(0).random((3, 3, 32, 32), dtype=np.float32)
    (y,) = session.run(None, {"images": x})
    assert y.shape == (3, 3, 32, 32) and 0.0 <= y.min() and y.max() <= 1.0


def test_exported_programs_match_the_checkpoint(exported, trained_run):
    images = np.random.default_rng(1).integers(0, 256, (5, 32, 32, 3), dtype=np.uint8)
    from_run, from_export = load_deployed(trained_run), load_deployed(exported)
    reference = from_run.predictor("eager").images(images).errors[ERROR]
    for path in ("eager", "fused", "onnx"):
        errors = from_export.predictor(path).images(images).errors[ERROR]
        np.testing.assert_allclose(errors, reference, rtol=1e-4, err_msg=path)
    assert from_export.policy.state() == from_run.policy.state()


@pytest.mark.parametrize("path", ["onnx", "eager"])
def test_stream_from_export_gives_the_checkpoints_labels(exported, trained_run, tiny_saras,
                                                         tmp_path, path):
    video = tiny_saras / "test" / "test_2.mp4"
    stream_run(trained_run, video, tmp_path / "ckpt", "infer.path=eager")
    summary = stream_run(exported, video, tmp_path / "export", f"infer.path={path}")
    a, b = read_jsonl(tmp_path / "ckpt" / "stream.jsonl"), read_jsonl(tmp_path / "export" / "stream.jsonl")
    assert summary["from"] == str(exported) and summary["stride"] == 2
    assert [r["label"] for r in a] == [r["label"] for r in b] and len(a) == 30
    assert (tmp_path / "ckpt" / "events.csv").read_text() == (tmp_path / "export" / "events.csv").read_text()


def test_export_needs_a_run(tmp_path):
    from conftest import compose_cfg

    from anomalyzoo.tasks import run

    with pytest.raises(AnomalyzooError, match="from_run"):
        run(compose_cfg(["task=export", f"run_dir={tmp_path}"]))
    with pytest.raises(AnomalyzooError, match="not an anomalyzoo run directory"):
        run(compose_cfg(["task=export", f"from_run={tmp_path}", f"run_dir={tmp_path / 'o'}"]))


def test_an_export_naming_no_inference_path_is_refused(exported, tmp_path):
    import shutil

    crafted = tmp_path / "export"
    shutil.copytree(exported, crafted)
    meta = json.loads((crafted / "export.json").read_text())
    meta["infer_path"] = "$(rm -rf ~)"
    (crafted / "export.json").write_text(json.dumps(meta))
    with pytest.raises(AnomalyzooError, match="names no inference path") as err:
        load_deployed(crafted)
    assert err.value.key == "infer_path" and str(err.value.path) == str(crafted / "export.json")


def test_a_version_2_export_still_streams_as_a_reconstruction(exported, tmp_path):
    """Before version 3, io was not read: a version-2 export is a reconstruction model, whatever
    its io says."""
    import shutil

    old = tmp_path / "export"
    shutil.copytree(exported, old)
    meta = json.loads((old / "export.json").read_text())
    meta.update(format_version=2, io={"input": "images", "output": "errors"})
    (old / "export.json").write_text(json.dumps(meta))
    images = np.random.default_rng(2).integers(0, 256, (2, 32, 32, 3), dtype=np.uint8)
    model = load_deployed(old)
    assert not model.scores_frames
    np.testing.assert_allclose(model.predictor("onnx").images(images).errors[ERROR],
                               load_deployed(exported).predictor("onnx").images(images).errors[ERROR])
