"""Paths a plugin file registers with their declarations (deploy/paths.InferPath) take part in
infer.path=auto wherever a declaration fits: measured, chosen only when their errors agree with
the test stage's path, run by name, and recorded like a built-in."""
import json
import sys
import textwrap

import numpy as np
import pytest
from helpers.streams import assert_stream_matches_stage, read_jsonl, run_precision, stage_rows, stream_run

from anomalyzoo import registry
from anomalyzoo.deploy.paths import FP32, INFER_PATHS, TORCH, Artifacts, InferPath, eager
from anomalyzoo.deploy.scorer_paths import scorer_path
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.stream import auto_path

AGREES, DISAGREES, BF16_COPY = "eager_copy", "eager_off", "bf16_copy"
MODULE = "anomalyzoo_plugins.infer_path_plugin"
# a plugin file as a user drops it into a directory of $ANOMALYZOO_PLUGINS
PLUGIN = textwrap.dedent(f'''
    from anomalyzoo.deploy.paths import BF16, FP32, INFER_PATHS, TORCH, InferPath, bf16, eager

    BUILT = []  # the Artifacts each path was built from

    def eager_copy(art):
        BUILT.append(art)
        return eager(art)

    def eager_off(art):
        """eager's reconstruction times 1.01: errors that disagree with eager's."""
        BUILT.append(art)
        reconstruct = eager(art)
        return lambda x: reconstruct(x) * 1.01

    INFER_PATHS.register({AGREES!r})(InferPath(eager_copy, FP32, TORCH))
    INFER_PATHS.register({DISAGREES!r})(InferPath(eager_off, FP32, TORCH))
    INFER_PATHS.register({BF16_COPY!r})(InferPath(bf16, BF16, TORCH))
''')


@pytest.fixture
def plugin(tmp_path, monkeypatch):
    """The plugin file loaded by plugin discovery (registry.load_all, as every command does);
    its paths and module are gone after the test. -> the plugin's module."""
    monkeypatch.setattr(INFER_PATHS, "_items", dict(INFER_PATHS._items))
    monkeypatch.setattr(registry, "_loaded", False)
    (tmp_path / "plugins").mkdir()
    (tmp_path / "plugins" / "infer_path_plugin.py").write_text(PLUGIN)
    monkeypatch.setenv("ANOMALYZOO_PLUGINS", str(tmp_path / "plugins"))
    registry.load_all()
    yield sys.modules[MODULE]
    sys.modules.pop(MODULE, None)


def test_plugin_paths_are_candidates_where_their_declarations_fit(plugin):
    paths, pruned = auto_path.candidates("32-true", True, True, have_openvino=True)
    assert paths == ["onnx", "openvino", "channels_last", "fused", "eager", AGREES, DISAGREES]
    paths, pruned = auto_path.candidates("bf16-mixed", True, True, have_openvino=True)
    assert paths[-1] == BF16_COPY and "not the run's precision" in pruned[AGREES]
    assert "emulated" in auto_path.candidates("bf16-mixed", False, True)[1][BF16_COPY]
    # a FrameScorer runs on the paths declared frame_scorer; a version-1 export on ONNX only
    paths, pruned = auto_path.candidates("32-true", True, True, scores_frames=True, have_openvino=True)
    assert paths == ["onnx", "openvino", "eager"] and "scores frames" in pruned[AGREES]
    assert "version-1" in auto_path.candidates("32-true", True, True, onnx_only=True)[1][AGREES]
    member = type("Member", (), {"scores_frames": False, "reads_focus": False, "net": None})()
    assert {AGREES, DISAGREES, BF16_COPY} <= set(auto_path.member_candidates(member, True, True, True)[0])


def test_a_declaration_that_cannot_hold_is_one_line(plugin):
    with pytest.raises(AnomalyzooError, match="must be registered as an InferPath"):
        INFER_PATHS.register("undeclared")(lambda art: None)
    # one reference per precision and device: the test stage runs it
    with pytest.raises(AnomalyzooError, match=r"^inference path 'eager2' is declared the reference "
                                              r"of fp32 on cpu, which 'eager' already is") as error:
        INFER_PATHS.register("eager2")(InferPath(eager, FP32, TORCH, reference=True))
    assert "\n" not in str(error.value) and "eager2" not in INFER_PATHS
    # a FrameScorer's graph runs through its library's runner: a library with none is refused
    INFER_PATHS.register("trt")(InferPath(eager, FP32, "tensorrt", frame_scorer=True))
    with pytest.raises(AnomalyzooError, match=r"key 'infer.path'.*'trt' is declared frame_scorer on "
                                              r"library 'tensorrt', which has no FrameScorer runner"):
        scorer_path(Artifacts(None, 32), "trt", "cpu", "colorhist")


def test_auto_chooses_an_agreeing_plugin_path_and_never_a_disagreeing_one_named_it_runs(
        plugin, run_at_precision, tiny_saras, tmp_path, monkeypatch):
    """Faked timings make the disagreeing plugin path the fastest and the agreeing one second
    (the choice is tested, not the speed); ONNX Runtime and OpenVINO count as missing (a build
    and an export fewer). An fp32 run prunes the disagreeing path for parity and streams on the
    agreeing one; a bf16 run prunes both (another precision). Named, a plugin path runs at
    either precision, its errors eager's, which the fp32 test stage ran."""
    monkeypatch.setenv("ANOMALYZOO_CACHE", str(tmp_path / "cache"))
    find_spec = auto_path.importlib.util.find_spec
    monkeypatch.setattr(auto_path.importlib.util, "find_spec",
                        lambda name: None if name in ("onnxruntime", "openvino") else find_spec(name))
    fps = {DISAGREES: 2000.0, AGREES: 1000.0}
    monkeypatch.setattr(auto_path, "measure", lambda predict, *a: {
        "fps": fps.get(predict.path, 100.0), "model_fps": 100.0, "p50_ms": 1.0, "p90_ms": 2.0,
        "frames": 10, "dropped": 0})
    video = tiny_saras / "test" / "test_1.mp4"
    summary = stream_run(run_at_precision, video, tmp_path / "auto", "infer.path=auto")
    auto = summary["infer_auto"]
    on_disk = json.loads((tmp_path / "auto" / "stream_summary.json").read_text())
    assert on_disk["infer_path"] == summary["infer_path"] == auto["choice"]
    fp32 = run_precision(run_at_precision) == "32-true"
    if fp32:
        assert auto["choice"] == AGREES and {AGREES, DISAGREES} <= set(auto["candidates"])
        assert auto["parity_rel_deviation"][AGREES] == 0.0  # eager's own errors
        assert auto["parity_rel_deviation"][DISAGREES] > auto_path.PARITY_REL_TOL
        assert auto["pruned"][DISAGREES].startswith("its errors differ from the test stage's "
                                                    "path (eager) by up to")
        cached = json.loads((tmp_path / "cache" / "infer_auto.json").read_text())[auto["key"]]
        assert {AGREES, DISAGREES} <= set(cached["paths"]) and summary["frames_scored"] > 0
    else:
        for path in (AGREES, DISAGREES):
            assert "not the run's precision" in auto["pruned"][path]
            assert path not in auto["candidates"]
        assert auto["choice"] != AGREES and not plugin.BUILT
    plugin.BUILT.clear()
    named = stream_run(run_at_precision, video, tmp_path / "named", "infer.path=" + AGREES,
                       "stream.smoothing=none")
    assert named["infer_path"] == AGREES and len(plugin.BUILT) == 1 and named["infer_auto"] is None
    rows = read_jsonl(tmp_path / "named" / "stream.jsonl")
    if fp32:  # the test stage's own errors and labels
        threshold = json.loads((run_at_precision / "metrics.json").read_text())["threshold"]
        assert_stream_matches_stage(rows, stage_rows(run_at_precision, "test_1"), 1e-5, threshold)
    assert len(rows) == named["frames_scored"] > 0 and np.isfinite([r["error"] for r in rows]).all()
