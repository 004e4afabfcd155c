"""A path a plugin registers with its declaration (deploy/paths.InferPath) takes part in
infer.path=auto wherever its declaration fits: measured, chosen and recorded like a built-in."""
import json

import pytest
from helpers.streams import run_precision, stream_run

from anomalyzoo.deploy.paths import BF16, FP32, INFER_PATHS, TORCH, InferPath
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.stream import auto_path

PLUGIN = "eager_copy"


@pytest.fixture
def plugin_path(monkeypatch):
    """``eager_copy`` (fp32 torch, a wrapper of eager) registered as a plugin file registers
    it, gone after the test; -> the list of Artifacts it was built from."""
    monkeypatch.setattr(INFER_PATHS, "_items", dict(INFER_PATHS._items))
    built = []

    def build(art):
        built.append(art)
        return INFER_PATHS.get("eager")(art)

    INFER_PATHS.register(PLUGIN)(InferPath(build, FP32, TORCH))
    return built


def test_a_plugin_path_is_a_candidate_where_its_declaration_fits(plugin_path, monkeypatch):
    paths, pruned = auto_path.candidates("32-true", True, True, have_openvino=True)
    assert paths == ["onnx", "openvino", "channels_last", "fused", "eager", PLUGIN]
    paths, pruned = auto_path.candidates("bf16-mixed", True, True, have_openvino=True)
    assert PLUGIN not in paths and "not the run's precision" in pruned[PLUGIN]
    # a FrameScorer runs on the paths declared frame_scorer; a version-1 export on ONNX only
    paths, pruned = auto_path.candidates("32-true", True, True, scores_frames=True, have_openvino=True)
    assert paths == ["onnx", "openvino", "eager"] and "scores frames" in pruned[PLUGIN]
    assert "version-1" in auto_path.candidates("32-true", True, True, onnx_only=True)[1][PLUGIN]
    member = type("Member", (), {"scores_frames": False, "reads_focus": False, "net": None})()
    assert PLUGIN in auto_path.member_candidates(member, True, True, True)[0]
    # a bf16 plugin path: measured for a bf16 run, emulated (pruned) without native bf16
    INFER_PATHS.register("bf16_copy")(InferPath(INFER_PATHS.get("bf16").build, BF16, TORCH))
    assert auto_path.candidates("bf16-mixed", True, True)[0][-1] == "bf16_copy"
    assert "emulated" in auto_path.candidates("bf16-mixed", False, True)[1]["bf16_copy"]
    with pytest.raises(AnomalyzooError, match="must be registered as an InferPath"):
        INFER_PATHS.register("undeclared")(lambda art: None)


def test_auto_measures_a_plugin_path_chooses_it_and_the_stream_records_it(
        plugin_path, run_at_precision, tiny_saras, tmp_path, monkeypatch):
    """Faked timings make the plugin the fastest (the choice is tested, not the speed); ONNX
    Runtime and OpenVINO count as missing (a build and an export fewer). An fp32 run streams on
    it, its errors the reference's; a bf16 run prunes it (another precision)."""
    monkeypatch.setenv("ANOMALYZOO_CACHE", str(tmp_path / "cache"))
    find_spec = auto_path.importlib.util.find_spec
    monkeypatch.setattr(auto_path.importlib.util, "find_spec",
                        lambda name: None if name in ("onnxruntime", "openvino") else find_spec(name))
    monkeypatch.setattr(auto_path, "measure", lambda predict, *a: {
        "fps": 1000.0 if predict.path == PLUGIN else 100.0, "model_fps": 100.0, "p50_ms": 1.0,
        "p90_ms": 2.0, "frames": 10, "dropped": 0})
    summary = stream_run(run_at_precision, tiny_saras / "test" / "test_1.mp4", tmp_path / "s",
                         "infer.path=auto")
    auto = summary["infer_auto"]
    on_disk = json.loads((tmp_path / "s" / "stream_summary.json").read_text())
    assert on_disk["infer_path"] == summary["infer_path"] == auto["choice"]
    if run_precision(run_at_precision) == "32-true":
        assert auto["choice"] == PLUGIN and PLUGIN in auto["candidates"] and plugin_path
        assert auto["parity_rel_deviation"][PLUGIN] == 0.0  # eager's own errors
        cached = json.loads((tmp_path / "cache" / "infer_auto.json").read_text())[auto["key"]]
        assert PLUGIN in cached["paths"] and summary["frames_scored"] > 0
    else:
        assert "not the run's precision" in auto["pruned"][PLUGIN] and not plugin_path
        assert auto["choice"] != PLUGIN and PLUGIN not in auto["candidates"]
