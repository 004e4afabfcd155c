"""infer.path=auto measures: rule prunes, the pure choice on fake timings, the cache, the summary."""
import json

import pytest

from anomalyzoo.deploy.model import ERROR
from anomalyzoo.deploy.paths import INFER_PATHS, is_int8
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.stream import auto_path
from anomalyzoo.stream.auto_path import BF16_PATHS, FP32_PATHS, candidates, choose


def timing(fps, p90, model_fps=None):
    return {"fps": fps, "p90_ms": p90, "model_fps": model_fps if model_fps is not None else fps}


def test_the_fastest_path_within_the_latency_budget_wins():
    measured = {"bf16": timing(50, 236), "onnx": timing(90, 7.4), "int8": timing(96, 60)}
    assert choose(measured, 40.0)[0] == "onnx"   # int8 is faster but misses the budget
    assert choose(measured, None)[0] == "int8"   # offline: no budget
    path, why = choose(measured, 5.0)            # nothing fits: the lowest p90
    assert path == "onnx" and "lowest p90" in why


def test_a_draw_in_fps_goes_to_the_path_with_less_model_time():
    # all capped by the decoder near 137 fps: the one that leaves the cores freer wins
    measured = {"eager": timing(136, 20, model_fps=150), "onnx": timing(134, 20, model_fps=400)}
    assert choose(measured, None)[0] == "onnx"
    assert choose({"eager": timing(100, 20, 150), "onnx": timing(134, 20, 140)}, None)[0] == "onnx"
    with pytest.raises(AnomalyzooError, match="infer.path"):
        choose({}, 40.0)


def test_a_path_that_disagrees_with_the_test_stage_is_passed_over():
    measured = {"bf16": timing(100, 10), "bf16_weights": timing(200, 10)}
    asked = []

    def agrees(path):
        asked.append(path)
        return False

    assert auto_path.pick(measured, 40.0, "fps", "bf16", agrees)[0] == "bf16" and asked == ["bf16_weights"]
    assert auto_path.pick(measured, 40.0, "fps", "bf16", lambda p: True)[0] == "bf16_weights"
    assert auto_path.pick({}, 40.0, "fps", "eager", agrees)[0] == "eager"
    assert auto_path.deviation(auto_path.np.array([1.0, 2.02]), auto_path.np.array([1.0, 2.0])) == \
        pytest.approx(0.01)


def test_rules_prune_but_keep_the_runs_precision():
    paths, pruned = candidates("32-true", native_bf16=True, have_onnxruntime=True, have_openvino=True)
    assert set(paths) == set(FP32_PATHS) and "openvino" in paths
    assert {"bf16", "bf16_weights", "openvino_bf16", "int8", "compile", "compile_bf16"} <= set(pruned)
    paths, pruned = candidates("bf16-mixed", native_bf16=True, have_onnxruntime=True, have_openvino=True)
    assert set(paths) == set(BF16_PATHS) and "onnx" in pruned and "openvino" in pruned
    paths, pruned = candidates("bf16-mixed", native_bf16=False, have_onnxruntime=True, have_openvino=True)
    assert paths == ["bf16"] and "native bf16" in pruned["bf16_weights"]  # the test stage's path
    assert "not parity-tested" in pruned["openvino_bf16"]
    paths, pruned = candidates("32-true", native_bf16=False, have_onnxruntime=False)
    assert "onnx" not in paths and "not installed" in pruned["onnx"]
    assert "openvino" not in paths and "pip install anomalyzoo[openvino]" in pruned["openvino"]
    for precision in ("32-true", "bf16-mixed"):  # a version-1 export: ONNX Runtime only
        paths, pruned = candidates(precision, native_bf16=True, have_onnxruntime=True, onnx_only=True,
                                   have_openvino=True)
        assert paths == ["onnx"] and "version-1 export" in pruned["eager"] and "int8" in pruned
        int8 = {p for p in INFER_PATHS.list() if is_int8(p)}
        assert set(pruned) == (set(FP32_PATHS + BF16_PATHS + ("compile", "compile_bf16")) | int8) - {"onnx"}
    with pytest.raises(AnomalyzooError, match="ONNX Runtime only"):
        candidates("32-true", native_bf16=True, have_onnxruntime=False, onnx_only=True)


def test_the_cache_round_trips_and_a_corrupt_file_is_ignored_with_a_warning(tmp_path, monkeypatch,
                                                                            caplog):
    monkeypatch.setenv("ANOMALYZOO_CACHE", str(tmp_path))
    file = auto_path.cache_path()
    assert file.parent == tmp_path and auto_path.read_cache(file) == {}
    auto_path.write_cache(file, "k1", {"choice": "onnx"})
    auto_path.write_cache(file, "k2", {"choice": "eager"})
    assert auto_path.read_cache(file) == {"k1": {"choice": "onnx"}, "k2": {"choice": "eager"}}
    for corrupt in (b"{not json", b"[1, 2]", b"\xff\xfe"):  # cut, not an object, not UTF-8
        file.write_bytes(corrupt)
        caplog.clear()
        assert auto_path.read_cache(file) == {}
        assert "ignoring the corrupt infer.path=auto cache" in caplog.text
    auto_path.write_cache(file, "k3", {"choice": "fused"})  # a corrupt file is replaced
    assert auto_path.read_cache(file) == {"k3": {"choice": "fused"}}


def test_the_key_names_the_machine_and_the_workload():
    key = auto_path.cache_key("resae", 128, "32-true", "offline", 16, 1, (854, 480), 2)
    assert auto_path.cpu_model() in key and "torch " in key and "resae 128px" in key
    assert key != auto_path.cache_key("resae", 128, "32-true", "realtime", 1, 1, (854, 480), 2)
    # the probe's reader preprocesses as the model does: version 1 costs 3x more per frame
    assert key != auto_path.cache_key("resae", 128, "32-true", "offline", 16, 1, (854, 480), 1)
    # version 3's probe prepares PyAV's YUV frames: entries timed on its BGR path are not reused
    v3 = auto_path.cache_key("resae", 128, "32-true", "offline", 16, 1, (854, 480), 3)
    assert v3.endswith("preprocessing v3 from YUV") and key.endswith("preprocessing v2")


def test_stream_summary_explains_a_measured_choice_then_a_cached_one(run_at_precision, tiny_saras,
                                                                     tmp_path, monkeypatch):
    from helpers.streams import read_jsonl, stream_run

    monkeypatch.setenv("ANOMALYZOO_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(auto_path, "PROBE_S", 0.3)
    video = tiny_saras / "test" / "test_2.mp4"
    first = stream_run(run_at_precision, video, tmp_path / "a", "infer.path=auto")
    auto = first["infer_auto"]
    bf16 = json.loads((run_at_precision / "metrics.json").read_text())["params"]["precision"] == "bf16-mixed"
    assert auto["cache"] == "fresh probe" and first["infer_path"] == auto["choice"]
    assert auto["choice"] in (BF16_PATHS if bf16 else FP32_PATHS) and auto["why"]
    assert set(auto["candidates"]) | set(auto["pruned"]) >= {"eager", "bf16", "int8", "compile"}
    for m in auto["candidates"].values():
        assert m["fps"] > 0 and m["model_fps"] > 0 and m["p90_ms"] >= m["p50_ms"] > 0
    cached = json.loads((tmp_path / "cache" / "infer_auto.json").read_text())[auto["key"]]
    assert cached["candidates"] == auto["candidates"] and auto["reference_path"] in auto["candidates"]
    second = stream_run(run_at_precision, video, tmp_path / "b", "infer.path=auto")
    assert second["infer_auto"]["cache"] == "hit" and second["infer_path"] == auto["choice"]
    assert len(read_jsonl(tmp_path / "b" / "stream.jsonl")) == second["frames_scored"] > 0
    on_disk = json.loads((tmp_path / "b" / "stream_summary.json").read_text())
    assert on_disk["infer_auto"]["choice"] == auto["choice"]


def test_auto_on_a_version_1_export_never_builds_a_torch_path(exported, tmp_path, monkeypatch):
    import dataclasses

    from anomalyzoo.deploy.model import load_deployed

    monkeypatch.setenv("ANOMALYZOO_CACHE", str(tmp_path))
    monkeypatch.setattr(auto_path, "PROBE_S", 0.2)
    model = dataclasses.replace(load_deployed(exported), precision="32-true")

    def refuse():
        raise AssertionError("a torch path was built")

    v1 = dataclasses.replace(model, artifacts=dataclasses.replace(model.artifacts, load_net=refuse,
                                                                  onnx_only=True))
    kw = dict(threads=1, batch_size=4, realtime=False, pace=25.0, budget_ms=40.0, queue_size=8,
              frame_size=(64, 48))
    path, predict, info = auto_path.auto_path(v1, **kw)
    assert path == "onnx" and list(info["candidates"]) == ["onnx"] and info["cache"] == "fresh probe"
    assert "version-1 export" in info["pruned"]["eager"]
    scored = predict(auto_path.torch.rand(2, 3, model.image_size, model.image_size))
    assert predict.path == "onnx" and scored.errors[ERROR].shape == (2,) and scored.recon.shape[0] == 2
    # a version-2 export (torch paths load weights.pt, weights_only) measures them all; the
    # version-1 entry under the same key probed other candidates, so it is no hit
    path, _, info = auto_path.auto_path(model, **kw)
    # openvino among them where the package is installed (the dev extra)
    expected = set(FP32_PATHS) - (set() if auto_path._installed("openvino") else {"openvino"})
    assert info["cache"] == "fresh probe" and set(info["candidates"]) == expected
    assert auto_path.auto_path(v1, **kw)[2]["cache"] == "fresh probe"  # and back
    assert auto_path.auto_path(v1, **kw)[2]["cache"] == "hit"


def _version_1(exported):
    """The export as a version-1 one at fp32: only ONNX Runtime runs it, quick to probe."""
    import dataclasses

    from anomalyzoo.deploy.model import load_deployed

    model = dataclasses.replace(load_deployed(exported), precision="32-true")
    return dataclasses.replace(model, artifacts=dataclasses.replace(model.artifacts, onnx_only=True))


AUTO_KW = dict(threads=1, batch_size=4, realtime=False, pace=25.0, budget_ms=40.0, queue_size=8,
               frame_size=(64, 48))


def test_an_unwritable_cache_is_a_warning_not_a_stop(exported, tmp_path, monkeypatch, caplog):
    (tmp_path / "a_file").write_text("")
    monkeypatch.setenv("ANOMALYZOO_CACHE", str(tmp_path / "a_file" / "cache"))  # mkdir fails
    monkeypatch.setattr(auto_path, "PROBE_S", 0.2)
    path, _, info = auto_path.auto_path(_version_1(exported), **AUTO_KW)
    assert path == "onnx" and info["cache"] == "fresh probe"
    assert "cannot write the infer.path=auto cache" in caplog.text


def test_a_cached_entry_chooses_among_this_runs_candidates_only(exported, tmp_path, monkeypatch):
    monkeypatch.setenv("ANOMALYZOO_CACHE", str(tmp_path))
    model = _version_1(exported)
    key = auto_path.cache_key(model.model_name, model.image_size, model.precision, "offline", 4, 1,
                              (64, 48), model.preprocess_version)
    # an edited entry: the right paths, but a pruned path (int8) listed as the fastest
    auto_path.write_cache(auto_path.cache_path(), key, {
        "paths": ["onnx"], "candidates": {"onnx": timing(10, 5), "int8": timing(1000, 1)}})
    path, _, info = auto_path.auto_path(model, **AUTO_KW)
    assert info["cache"] == "hit" and path == "onnx" and list(info["candidates"]) == ["onnx"]
