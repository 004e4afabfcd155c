"""task=export of models that score frames directly (FrameScorers): the ONNX graph gives
per-frame errors, and the export streams on eager and onnx with the run's test-stage errors
and labels, at both forced precisions (a FrameScorer runs in fp32 whatever the run's)."""
import importlib.util
import json
import shutil

import numpy as np
import onnx
import pytest
import torch
from conftest import compose_cfg, train_tiny
from helpers.streams import VIDEO, export_run, read_jsonl, stage_of, stream_run

from anomalyzoo.dashboard.live import LiveBoard
from anomalyzoo.deploy.model import ERROR, load_deployed
from anomalyzoo.deploy.predictor import FrameScorerView, Predictor
from anomalyzoo.tasks import run
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.models.weights import network_state
from anomalyzoo.runs.rundir import RunDir
from anomalyzoo.stream import auto_path

# fp32 on both sides, at every precision: eager from weights.pt is the run's network bit for
# bit; ONNX Runtime orders float sums its own way (measured at 32 px: up to 5e-7 relative for
# colorhist; 1.1e-5 for feature_gauss, whose Mahalanobis distance with 20 normal frames
# amplifies its features' rounding); scores.csv and stream.jsonl round errors to 1e-6
TOLERANCE = {"eager": 1e-5, "onnx": 5e-5}
FEATURES = ("model=feature_gauss", "model.input_size=32", "model.backbone=efficientnet_lite0_random",
            "model.layers=[stage1]")


@pytest.fixture(scope="module")
def colorhist_runs(tiny_saras, tmp_path_factory) -> dict:
    """{precision: (run, export)}: colorhist fitted and exported at each forced precision."""
    from anomalyzoo.deploy import export_task

    runs = {}
    for precision in ("32-true", "bf16-mixed"):
        tmp = tmp_path_factory.mktemp("colorhist_" + precision)
        runs[precision] = (train_tiny(tiny_saras, tmp, "model=colorhist", "model.input_size=32",
                                      f"trainer.precision={precision}"), tmp / "export")
    fp32, bf16 = (runs[p][0] for p in ("32-true", "bf16-mixed"))
    export_run(fp32, runs["32-true"][1])
    # a FrameScorer is fitted in fp32 at every precision (engine/system.FrameScorerSystem): the
    # bf16 run's network is the fp32 run's bit for bit, so its export copies that graph
    # instead of tracing it again (5 s); everything else of the export is its own
    a, b = (network_state(RunDir.open(r).trained_from()) for r in (fp32, bf16))
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(export_task, "export_onnx",
                   lambda net, size, path, name=None: shutil.copy(runs["32-true"][1] / "model.onnx", path))
        export_run(bf16, runs["bf16-mixed"][1])
    return runs


@pytest.fixture(scope="module")
def feature_gauss(tiny_saras, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("feature_gauss")
    trained = train_tiny(tiny_saras, tmp, *FEATURES, "trainer.precision=32-true")
    return trained, export_run(trained, tmp / "export")


def _streams_as_its_test_stage(trained, export, video, out, path):
    summary = stream_run(export, video, out, f"infer.path={path}", "stream.smoothing=none")
    rows = read_jsonl(out / "stream.jsonl")
    errors, labels = stage_of(trained)
    assert summary["infer_path"] == path and sorted(r["frame"] for r in rows) == sorted(errors)
    got = np.array([r["error"] for r in rows])
    want = np.array([errors[r["frame"]] for r in rows])
    assert np.max(np.abs(got - want) / want) <= TOLERANCE[path], path
    # the same labels, but for a frame closer to a threshold than the errors' tolerance (the
    # stream runs on other threads than the test stage, so the last bits may differ)
    threshold = json.loads((trained / "metrics.json").read_text())["threshold"]
    bounds = [threshold[k] for k in ("low", "high") if threshold.get(k) is not None]
    far = [r for r in rows
           if all(abs(errors[r["frame"]] - b) > TOLERANCE[path] * abs(errors[r["frame"]]) for b in bounds)]
    assert len(far) >= len(rows) // 2  # the check still covers most frames
    assert [r["label"] for r in far] == [labels[r["frame"]] for r in far]
    return summary


@pytest.mark.parametrize("precision", ["32-true", "bf16-mixed"])
def test_colorhist_exports_an_errors_graph_that_streams_as_its_test_stage(colorhist_runs, precision,
                                                                         tiny_saras, tmp_path):
    trained, export = colorhist_runs[precision]
    meta = json.loads((export / "export.json").read_text())
    assert meta["format_version"] == 4 and meta["io"] == {"input": "images", "output": "errors"}
    assert meta["precision"] == precision and meta["infer_path"] == "eager"
    assert set(meta["files"]) == {"onnx", "weights"} and meta["model"]["name"] == "colorhist"
    assert meta["threshold"] == json.loads((trained / "metrics.json").read_text())["threshold"]
    graph = onnx.load(str(export / "model.onnx"))
    # the histogram's scatter_add: ScatterElements with reduction "add" (opset 16 and later)
    scatters = [n for n in graph.graph.node if n.op_type == "ScatterElements"]
    assert scatters and all(a.s == b"add" for n in scatters for a in n.attribute if a.name == "reduction")
    assert max(o.version for o in graph.opset_import if o.domain in ("", "ai.onnx")) >= 16
    state = torch.load(export / "weights.pt", weights_only=True)["state_dict"]
    run_state = network_state(RunDir.open(trained).trained_from())
    assert state.keys() == run_state.keys() and all(torch.equal(state[k], v) for k, v in run_state.items())
    video = tiny_saras / "test" / f"{VIDEO}.mp4"
    for path in ("onnx", "eager"):
        _streams_as_its_test_stage(trained, export, video, tmp_path / path, path)


def test_feature_gauss_export_streams_on_onnx_and_auto_measures_both(feature_gauss, tiny_saras,
                                                                     tmp_path, monkeypatch):
    trained, export = feature_gauss
    video = tiny_saras / "test" / f"{VIDEO}.mp4"
    _streams_as_its_test_stage(trained, export, video, tmp_path / "onnx", "onnx")
    monkeypatch.setattr(auto_path, "PROBE_S", 0.2)  # which paths are measured, not how fast
    summary = stream_run(export, video, tmp_path / "auto", "infer.path=auto")
    auto = summary["infer_auto"]
    # its fp32 paths (the export was trained at 32-true): ONNX Runtime's and OpenVINO's graphs
    expected = {"onnx", "eager"} | ({"openvino"} if importlib.util.find_spec("openvino") else set())
    assert set(auto["candidates"]) == expected and summary["infer_path"] in expected
    assert auto["reference_path"] == "eager" and "bf16" in auto["pruned"] and "int8" in auto["pruned"]


@pytest.mark.parametrize("edit, key, message", [
    (lambda m: m["io"].update(output="mask"), "io.output", "io.output must be 'recon'"),
    # the graph gives errors: an export that says it reconstructs is refused, not mis-scored
    (lambda m: m["io"].update(output="recon"), "io.output", "is not an output of model.onnx"),
    (lambda m: m["io"].update(map="map"), "io.map", "io.map 'map' is not an output"),
    (lambda m: m.pop("io"), "io", "io must be a dict"),
    # a member named by its run directory would have the export read a directory outside it
    (lambda m: m["model"].update(name="fused", members=["/elsewhere/run"]), "model.members[0]",
     "must hold its model config"),
])
def test_a_crafted_io_field_is_refused_naming_its_key(feature_gauss, tmp_path, edit, key, message):
    crafted = tmp_path / "export"
    shutil.copytree(feature_gauss[1], crafted)
    meta = json.loads((crafted / "export.json").read_text())
    edit(meta)
    (crafted / "export.json").write_text(json.dumps(meta))
    with pytest.raises(AnomalyzooError, match=message) as err:
        load_deployed(crafted).predictor("eager")
    assert err.value.key == key and str(err.value.path) == str(crafted / "export.json")


def test_a_reconstructor_config_under_an_errors_graph_is_refused(feature_gauss, tmp_path):
    """io.output says errors, the model config builds an autoencoder: the torch path refuses
    it before any weight is loaded into it."""
    from omegaconf import OmegaConf

    crafted = tmp_path / "export"
    shutil.copytree(feature_gauss[1], crafted)
    meta = json.loads((crafted / "export.json").read_text())
    tiny_ae = compose_cfg(["model=tiny_ae", "model.input_size=32"]).model
    meta.update(model=OmegaConf.to_container(tiny_ae, resolve=True))
    (crafted / "export.json").write_text(json.dumps(meta))
    with pytest.raises(AnomalyzooError, match="is not a FrameScorer") as err:
        load_deployed(crafted).predictor("eager")
    assert err.value.key == "io.output"


def test_int8_is_refused_for_a_frame_scorer_with_one_line(feature_gauss, tmp_path):
    trained, export = feature_gauss
    with pytest.raises(AnomalyzooError, match="int8 would clip its errors") as err:
        load_deployed(export).predictor("int8")
    assert err.value.key == "infer.path" and "\n" not in str(err.value)
    with pytest.raises(AnomalyzooError, match="int8 would clip its errors") as err:
        run(compose_cfg(["task=export", f"from_run={trained}", f"run_dir={tmp_path / 'x'}",
                         "export.int8=true"]))
    assert err.value.key == "export.int8" and not (tmp_path / "x").exists()
    for path in ("channels_last", "compile"):  # reconstruction layouts: not a scorer's paths
        with pytest.raises(AnomalyzooError, match="directly runs on eager, onnx, openvino"):
            load_deployed(export).predictor(path)


def test_the_dashboard_shows_a_frame_scorers_map_as_heat_and_no_reconstruction():
    """FrameScorerView hands the map over grey (full heat at the threshold); the board then
    shows input and heat only, and for a model without a map the input alone."""
    amap = torch.tensor([[[0.0, 1.0], [2.0, 4.0]]])

    def score(x, with_map):
        return torch.ones(len(x)), amap.expand(len(x), -1, -1) if with_map else None

    view = FrameScorerView(Predictor("eager", {ERROR: None}, score_frames=score, has_map=True), 4, 2.0)
    scored = view.images(np.zeros((1, 4, 4, 3), np.uint8))
    assert scored.errors[ERROR].tolist() == [1.0] and tuple(scored.recon.shape) == (1, 3, 4, 4)
    assert scored.recon.min() == 0.0 and scored.recon.max() == 1.0  # 4 / 2 clipped at full heat
    image = np.zeros((4, 4, 3), np.uint8)
    grey = (scored.recon[0].permute(1, 2, 0) * 255).to(torch.uint8).numpy()
    for view_name, kinds in (("anomaly_map", {"input", "heat"}), (None, {"input"}),
                             ("reconstruction", {"input", "recon", "heat"})):
        board = LiveBoard()
        board.inbox.extend([("started", {"view": view_name}), ("thumb", 0, 3, image, grey)])
        board.drain()
        assert set(board.thumb) - {"frame", "source"} == kinds, view_name
