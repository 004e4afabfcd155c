"""infer.path=openvino / openvino_bf16: eager's reconstructions, the test stage's errors in the
stream at both forced precisions, the refusals, and what the measuring auto makes of them."""
import json
import sys

import numpy as np
import pytest
import torch
from helpers.streams import (BF16_REL_TOLERANCE, assert_stream_matches_stage, read_jsonl,
                             run_precision, stage_rows, stream_run)

from anomalyzoo.config import compose
from anomalyzoo.deploy.model import load_deployed
from anomalyzoo.deploy.onnx import export_onnx
from anomalyzoo.deploy.paths import INFER_PATHS, Artifacts
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.hardware import NATIVE_BF16_ENV, cpu_has_bf16
from anomalyzoo.models.zoo import build_network
from anomalyzoo.stream import auto_path
from anomalyzoo.stream.auto_path import candidates

openvino = pytest.importorskip("openvino")
NATIVE_BF16 = pytest.mark.skipif(not cpu_has_bf16(), reason="no native bf16 (AVX512-BF16/AMX): "
                                                           "openvino_bf16 is refused on this CPU")
# the stream's batches against the test stage's, both fp32: float rounding of other kernels
FP32_REL_TOLERANCE = 1e-5
NOT_INSTALLED = "openvino is not installed (pip install anomalyzoo[openvino])"


@pytest.fixture(scope="module")
def tiny_net() -> torch.nn.Module:
    torch.manual_seed(0)
    return build_network(compose(["model=tiny_ae"]).model).eval()


@pytest.fixture(scope="module")
def tiny_onnx(tiny_net, tmp_path_factory):
    """tiny_net's fp32 ONNX file, exported once for the module (seconds each time)."""
    return export_onnx(tiny_net, 32, tmp_path_factory.mktemp("tiny_onnx") / "model.onnx")


@pytest.mark.parametrize("path, tolerance", [("openvino", 1e-5),
                                             pytest.param("openvino_bf16", 2e-2, marks=NATIVE_BF16)])
def test_openvino_reconstructs_as_eager_at_batch_1_and_16_compiled_once(tiny_net, tiny_onnx,
                                                                        monkeypatch, path, tolerance):
    compiled = []

    class CountingCore(openvino.Core):
        def compile_model(self, *args, **kwargs):
            compiled.append(args)
            return super().compile_model(*args, **kwargs)

    monkeypatch.setattr(openvino, "Core", CountingCore)
    art = Artifacts(tiny_net, 32, threads=1, onnx_file=tiny_onnx)
    reconstruct, eager = INFER_PATHS.get(path)(art), INFER_PATHS.get("eager")(art)
    for batch in (1, 16, 1):
        x = torch.rand(batch, 3, 32, 32, generator=torch.Generator().manual_seed(batch))
        recon = reconstruct(x)
        assert recon.dtype == torch.float32 and recon.shape == (batch, 3, 32, 32)
        assert float((recon - eager(x)).abs().max()) <= tolerance, (path, batch)
    assert len(compiled) == 1  # the dynamic batch: one compiled model for every batch size


def test_openvino_int8_runs_the_int8_paths_quantized_model(tiny_net, tiny_onnx, tmp_path):
    """OpenVINO on the int8 path's own QDQ file (one calibration, two runtimes): its int8
    kernels give ONNX Runtime's reconstructions up to the rounding of requantisation."""
    calib = np.random.default_rng(0).integers(0, 256, (16, 32, 32, 3), np.uint8)
    art = Artifacts(tiny_net, 32, threads=1, onnx_file=tiny_onnx, calib_images=calib,
                    workdir=tmp_path)
    ov, ort = INFER_PATHS.get("openvino_int8")(art), INFER_PATHS.get("int8")(art)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model_int8.onnx"]  # quantized once
    x = torch.rand(16, 3, 32, 32, generator=torch.Generator().manual_seed(0))
    got, want = ov(x), ort(x)
    assert got.shape == want.shape and got.dtype == torch.float32
    # a requantisation step is 1/255 of the output's range: a few of them at most
    assert float((got - want).abs().max()) <= 0.05 and float((got - want).abs().mean()) <= 5e-3
    paths, pruned = candidates("32-true", True, True, have_openvino=True)
    assert "openvino_int8" not in paths and "run's precision" in pruned["openvino_int8"]


def test_openvino_bf16_is_refused_without_native_bf16(tiny_net, tmp_path, monkeypatch):
    monkeypatch.setenv(NATIVE_BF16_ENV, "0")  # as a CPU without AMX / AVX512-BF16 decides
    with pytest.raises(AnomalyzooError) as err:
        INFER_PATHS.get("openvino_bf16")(Artifacts(tiny_net, 32, workdir=tmp_path))
    assert err.value.key == "infer.path" and "\n" not in str(err.value)
    assert "native bf16" in str(err.value) and "infer.path=openvino" in str(err.value)
    assert not list(tmp_path.iterdir())  # refused before exporting anything


@pytest.mark.parametrize("path", ["openvino", "openvino_bf16"])
def test_without_openvino_either_path_says_what_to_install(tiny_net, tmp_path, monkeypatch, path):
    monkeypatch.setitem(sys.modules, "openvino", None)  # `import openvino` fails
    monkeypatch.setenv(NATIVE_BF16_ENV, "1")  # past the bf16 check on either CPU kind
    with pytest.raises(AnomalyzooError) as err:
        INFER_PATHS.get(path)(Artifacts(tiny_net, 32, workdir=tmp_path))
    assert err.value.key == "infer.path" and "\n" not in str(err.value)
    assert "pip install anomalyzoo[openvino]" in str(err.value)


def test_auto_measures_openvino_in_its_precisions_family_and_prunes_it_with_a_reason():
    paths, pruned = candidates("32-true", True, True, have_openvino=True)
    assert "openvino" in paths and "openvino_bf16" in pruned and "openvino_bf16" not in paths
    paths, pruned = candidates("bf16-mixed", True, True, have_openvino=True)
    assert "openvino_bf16" in paths and "run's precision" in pruned["openvino"]
    paths, pruned = candidates("bf16-mixed", False, True, have_openvino=True)
    assert paths == ["bf16"]
    assert pruned["openvino_bf16"] == "no native bf16 on this CPU: skipped, not parity-tested"
    for precision, path in (("32-true", "openvino"), ("bf16-mixed", "openvino_bf16")):
        paths, pruned = candidates(precision, True, True, have_openvino=False)
        assert path not in paths and pruned[path] == NOT_INSTALLED
    # a FrameScorer's errors graph runs on OpenVINO in its run's precision family (bf16 only
    # for one whose features run in bf16); a version-1 export on ONNX Runtime only
    paths, pruned = candidates("32-true", True, True, have_openvino=True, scores_frames=True)
    assert "openvino" in paths and "openvino_bf16" in pruned
    paths, pruned = candidates("bf16-mixed", True, True, have_openvino=True, scores_frames=True,
                               bf16_features=True)
    assert paths == ["openvino_bf16", "bf16"] and "run's precision" in pruned["openvino"]
    paths, pruned = candidates("bf16-mixed", True, True, have_openvino=True, scores_frames=True)
    assert "openvino" in paths and "exact values" in pruned["openvino_bf16"]
    paths, pruned = candidates("32-true", True, True, have_openvino=True, onnx_only=True)
    assert {"openvino", "openvino_bf16"} <= set(pruned) and "openvino" not in paths


def _openvino_fastest(monkeypatch, path: str) -> None:
    """auto's families narrowed to their references and openvino's paths (a build and an ONNX
    export fewer each), and the probe's timings faked with ``path`` the fastest: the choice
    is tested here, not the speed."""
    monkeypatch.setattr(auto_path, "FP32_PATHS", ("openvino", "eager"))
    monkeypatch.setattr(auto_path, "BF16_PATHS", ("bf16", "openvino_bf16"))
    monkeypatch.setattr(auto_path, "measure", lambda predict, *a: {
        "fps": 1000.0 if predict.path == path else 100.0, "model_fps": 100.0, "p50_ms": 1.0,
        "p90_ms": 2.0, "frames": 10, "dropped": 0})


@pytest.mark.parametrize("native", ["0", "1"])
def test_the_stream_on_openvino_gives_the_test_stages_errors(run_at_precision, tiny_saras, tmp_path,
                                                            monkeypatch, native):
    """fp32 run -> openvino, bf16-mixed run -> openvino_bf16, chosen by auto as the fastest
    path that agrees with the test stage's (eager, bf16 autocast) within PARITY_REL_TOL, its
    deviation in stream_summary.json; the stream's errors and labels are the test stage's.
    Without native bf16, openvino_bf16 is pruned and the bf16 run streams on bf16. Both CPU
    kinds are decided here whatever this one is (tiny frames: emulated bf16 is quick)."""
    monkeypatch.setenv(NATIVE_BF16_ENV, native)
    monkeypatch.setenv("ANOMALYZOO_CACHE", str(tmp_path / "cache"))
    bf16 = run_precision(run_at_precision) == "bf16-mixed"
    path = "openvino_bf16" if bf16 else "openvino"
    _openvino_fastest(monkeypatch, path)
    summary = stream_run(run_at_precision, tiny_saras / "test" / "test_1.mp4", tmp_path / "stream",
                         "stream.smoothing=none", "infer.path=auto")
    auto = summary["infer_auto"]
    if bf16 and not cpu_has_bf16():
        assert auto["pruned"][path].endswith("not parity-tested") and summary["infer_path"] == "bf16"
    else:
        deviation = auto["parity_rel_deviation"][path]
        print(f"{path} vs {auto['reference_path']}: {deviation:.2e} relative")  # for the record
        assert deviation <= auto_path.PARITY_REL_TOL and summary["infer_path"] == path
    rows, expected = read_jsonl(tmp_path / "stream" / "stream.jsonl"), stage_rows(run_at_precision, "test_1")
    threshold = json.loads((run_at_precision / "metrics.json").read_text())["threshold"]
    tolerance = BF16_REL_TOLERANCE if bf16 else FP32_REL_TOLERANCE
    assert_stream_matches_stage(rows, expected, tolerance, threshold)
    errors = np.array([r["error"] for r in rows])
    stage = np.array([float(e["error"]) for e in expected])
    assert np.max(np.abs(errors - stage) / np.abs(stage)) <= tolerance, summary["infer_path"]


@pytest.mark.parametrize("native", ["0", "1"])  # either CPU kind, whatever this one is
def test_auto_without_the_openvino_package_prunes_its_paths(run_at_precision, tmp_path, monkeypatch,
                                                            native):
    monkeypatch.setenv(NATIVE_BF16_ENV, native)
    monkeypatch.setenv("ANOMALYZOO_CACHE", str(tmp_path / "cache"))
    model = load_deployed(run_at_precision)
    path = "openvino_bf16" if model.precision == "bf16-mixed" else "openvino"
    _openvino_fastest(monkeypatch, path)
    find_spec = auto_path.importlib.util.find_spec
    monkeypatch.setattr(auto_path.importlib.util, "find_spec",
                        lambda name: None if name == "openvino" else find_spec(name))
    choice, _, info = auto_path.auto_path(model, threads=1, batch_size=4, realtime=False, pace=25.0,
                                          budget_ms=40.0, queue_size=8, frame_size=(64, 48))
    assert choice == model.reference_path and list(info["candidates"]) == [choice]
    if path == "openvino" or cpu_has_bf16():
        assert info["pruned"][path] == NOT_INSTALLED


def test_auto_says_so_when_the_test_stages_path_cannot_run_here(run_at_precision, tmp_path,
                                                                monkeypatch):
    """A run evaluated on openvino_bf16, streamed on a CPU without native bf16: auto has no
    reference to check a path against, and says which path and why, with the key to set."""
    monkeypatch.setenv("ANOMALYZOO_CACHE", str(tmp_path / "cache"))
    monkeypatch.setenv(NATIVE_BF16_ENV, "0")
    model = load_deployed(run_at_precision)
    monkeypatch.setattr(type(model), "reference_path", property(lambda self: "openvino_bf16"))
    with pytest.raises(AnomalyzooError, match=r"test stage ran on infer.path=openvino_bf16, which "
                                              r"cannot run here \(.*native bf16") as err:
        auto_path.auto_path(model, threads=1, batch_size=4, realtime=False, pace=25.0,
                            budget_ms=40.0, queue_size=8, frame_size=(64, 48))
    assert err.value.key == "infer.path"
