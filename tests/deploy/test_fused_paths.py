"""A fused detector with each member on its own inference path (deploy/member_paths.py):
every path auto would measure here gives the test stage's errors and labels, infer.members
pins members, a bad pin is one line, auto records each member's choice, an export streams
its members alike."""
import json
from dataclasses import replace

import numpy as np
import pytest
from conftest import train_tiny
from helpers.streams import VIDEO, export_run, read_jsonl, stage_of, stream_run

from anomalyzoo.data import build_splits
from anomalyzoo.deploy.model import ERROR, load_deployed
from anomalyzoo.deploy.predictor import compute_errors, predictor
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.hardware import cpu_has_bf16
from anomalyzoo.runs.rundir import RunDir
from anomalyzoo.stream import auto_path

# a tiny_ae at 16 px (the fused 32 px frame area-averaged 2x) beside a colorhist at 32 px
MEMBERS = ("model.members=[{model: tiny_ae, overrides: ['model.input_size=16']}, "
           "{model: colorhist, overrides: ['model.input_size=32']}]")
# z-scores sit around 0: absolute where small. fp32 paths order float sums their own way
# (ONNX Runtime, OpenVINO, oneDNN's NHWC kernels): measured up to 1.3e-6 here, and the files
# round to 1e-6; bf16 keeps 8 mantissa bits: measured 5.3e-3 (bf16), 1.5e-4 (openvino_bf16)
TOLERANCE = {"bf16": 2e-2, "openvino_bf16": 2e-2}
FP32_TOLERANCE = 2e-5


def _paths_auto_measures() -> list[str]:
    fp32 = ["eager", "channels_last", "onnx", "openvino"]
    return fp32 + (["bf16", "openvino_bf16"] if cpu_has_bf16() else [])


def _fused(tiny_saras, tmp, precision):
    return train_tiny(tiny_saras, tmp, "model=fused", "model.input_size=32",
                      f"trainer.precision={precision}", MEMBERS)


@pytest.fixture(scope="module")
def fused_run(tiny_saras, tmp_path_factory):
    return _fused(tiny_saras, tmp_path_factory.mktemp("fused"), "32-true")


@pytest.fixture(scope="module", params=["32-true", "bf16-mixed"])
def fused_at_precision(request, fused_run, tiny_saras, tmp_path_factory):
    """The members trained at each forced precision (bf16 emulated, and tiny, where the CPU
    has no native bf16); the fusion is scored in fp32 either way."""
    if request.param == "32-true":
        return fused_run
    return _fused(tiny_saras, tmp_path_factory.mktemp("fused_bf16"), request.param)


@pytest.fixture(autouse=True)
def short_probe(monkeypatch):
    monkeypatch.setattr(auto_path, "MEMBER_PROBE_S", 0.02)


def _scratch(run):
    """One members' scratch directory per trained run, for every test that scores it (its
    export holds the same weights): each member's ONNX graph is exported once (seconds
    each), not per path or stream."""
    return run.parent / "members_scratch"


@pytest.fixture
def shared_scratch(monkeypatch, fused_run):
    from anomalyzoo.deploy import member_paths

    base = _scratch(fused_run)
    scratch = member_paths.scratch_dirs
    for module in (member_paths, auto_path):
        monkeypatch.setattr(module, "scratch_dirs", lambda fused, given: scratch(fused, given or base))


def _close(got, want, tol):
    return np.abs(np.asarray(got) - np.asarray(want)) <= tol * np.maximum(1.0, np.abs(want))


def test_every_member_path_scores_as_the_test_stage(fused_at_precision):
    """Every path auto would measure here, at either run precision: the fused errors within
    the path's tolerance of scores.csv; the labels equal where the path agrees (fp32)."""
    run = fused_at_precision
    params = json.loads((run / "metrics.json").read_text())["params"]
    assert params["infer_path"] == "eager" and params["member_paths"] == ["eager", "eager"]
    model = load_deployed(run)
    art = replace(model.artifacts, workdir=_scratch(run))  # ONNX graphs: once for onnx, openvino
    test = build_splits(RunDir(run).config().data)["test"]
    test = test.subset(test.videos == VIDEO)
    stage, labels = stage_of(run)
    frames = [int(f) for f in test.frame_index]
    for path in _paths_auto_measures():
        predict = predictor(art, model.precision, path, {ERROR: model.score_fn})
        # tiny_ae runs every path; colorhist its scorer paths, else eager
        want = [path, path if path in ("eager", "onnx", "openvino") else "eager"]
        assert predict.member_paths == want, path
        errors = compute_errors(predict, test)[ERROR]
        expected = np.array([stage[f] for f in frames])
        assert _close(errors, expected, TOLERANCE.get(path, FP32_TOLERANCE)).all(), path
        if path not in TOLERANCE:
            assert list(model.policy.predict(errors)) == [labels[f] for f in frames], path


def test_pinned_members_stream_on_their_paths(fused_run, tiny_saras, tmp_path):
    video = tiny_saras / "test" / f"{VIDEO}.mp4"
    summary = stream_run(fused_run, video, tmp_path / "list", "infer.members=[channels_last,null]",
                         "stream.smoothing=none")
    assert summary["infer_path"] == "members:channels_last,eager"
    assert [(m["model"], m["path"], m["pinned"]) for m in summary["member_paths"]] == \
        [("tiny_ae", "channels_last", True), ("colorhist", "eager", False)]
    # by model name, beside a path the other member cannot run (it falls back to eager)
    summary = stream_run(fused_run, video, tmp_path / "name", "infer.path=channels_last",
                         "infer.members={tiny_ae: fused}", "stream.smoothing=none")
    assert summary["infer_path"] == "members:fused,eager"
    errors, labels = stage_of(fused_run)
    rows = read_jsonl(tmp_path / "name" / "stream.jsonl")
    assert _close([r["error"] for r in rows], [errors[r["frame"]] for r in rows], FP32_TOLERANCE).all()
    assert [r["label"] for r in rows] == [labels[r["frame"]] for r in rows]


@pytest.mark.parametrize("pin,key,message", [
    ("{5: onnx}", "infer.members[5]", "member index 5 is out of range: the fused model has 2"),
    ("[int8,null]", "infer.members[0]", "member 0 (tiny_ae) cannot run on int8; its paths: eager,"),
    ("{colorhist: channels_last}", "infer.members[colorhist]", "member 1 (colorhist) cannot run"),
    ("{focus: onnx}", "infer.members[focus]", "no member is a model 'focus'"),
    ("[onnx]", "infer.members", "one path (or null) per member: the fused model has 2"),
])
def test_a_bad_pin_is_one_line_naming_the_entry(fused_run, tiny_saras, tmp_path, pin, key, message):
    with pytest.raises(AnomalyzooError, match=message.replace("(", r"\(").replace(")", r"\)")) as err:
        stream_run(fused_run, tiny_saras / "test" / f"{VIDEO}.mp4", tmp_path / "out",
                   f"infer.members={pin}")
    assert err.value.key == key and "\n" not in str(err.value)


def test_auto_measures_each_member_and_records_it(fused_run, tiny_saras, tmp_path, shared_scratch):
    summary = stream_run(fused_run, tiny_saras / "test" / f"{VIDEO}.mp4", tmp_path / "auto",
                         "infer.path=auto", "stream.smoothing=none")
    members = summary["member_paths"]
    assert [m["model"] for m in members] == ["tiny_ae", "colorhist"]
    for m in members:
        assert not m["pinned"] and m["path"] in m["candidates"] and "eager" in m["candidates"]
        assert m["parity"]["eager"] == 0.0 and m["parity"][m["path"]] <= auto_path.PARITY_REL_TOL
        assert all(p not in m["candidates"] for p in ("compile", "int8", "openvino_int8"))
        assert set(m["parity"]) | set(m["pruned"]) >= set(m["candidates"])
        bf16 = {p for p in ("bf16", "bf16_weights", "openvino_bf16") if p in m["candidates"]}
        assert bf16 <= set(m["parity"]) and (cpu_has_bf16() or not bf16)
    assert summary["infer_path"] in ({members[0]["path"]} |
                                     {f"members:{members[0]['path']},{members[1]['path']}"})
    assert summary["infer_auto"]["fused_parity_rel_deviation"] >= 0.0
    errors, labels = stage_of(fused_run)
    rows = read_jsonl(tmp_path / "auto" / "stream.jsonl")
    assert [r["label"] for r in rows] == [labels[r["frame"]] for r in rows]
    # cached per member: a second probe reads every member's timings back
    cached = json.loads(auto_path.cache_path().read_text())
    assert any("fused member tiny_ae 16px" in key for key in cached)
    assert any("fused member colorhist 32px" in key for key in cached)


def test_an_export_streams_each_member_on_its_own_graph(fused_run, tiny_saras, tmp_path,
                                                       shared_scratch):
    export = export_run(fused_run, tmp_path / "export")
    summary = stream_run(export, tiny_saras / "test" / f"{VIDEO}.mp4", tmp_path / "onnx",
                         "infer.path=onnx", "stream.smoothing=none")
    assert summary["infer_path"] == "onnx"
    assert [m["path"] for m in summary["member_paths"]] == ["onnx", "onnx"]
    errors, labels = stage_of(fused_run)
    rows = read_jsonl(tmp_path / "onnx" / "stream.jsonl")
    assert sorted(r["frame"] for r in rows) == sorted(errors)
    assert _close([r["error"] for r in rows], [errors[r["frame"]] for r in rows], FP32_TOLERANCE).all()
    assert [r["label"] for r in rows] == [labels[r["frame"]] for r in rows]
    assert (export / "model.onnx").is_file()  # the whole graph stays for other consumers


def test_a_members_timings_are_probed_once_per_machine(fused_run):
    member = load_deployed(fused_run).artifacts.network().members[1]
    built = []

    def build(path):
        built.append(path)
        return lambda x, focus: x.mean((1, 2, 3))

    first = auto_path._member_probe(member, 32, ["eager", "onnx"], build, 4, None, {})
    again = auto_path._member_probe(member, 32, ["eager", "onnx"], build, 4, None, {})
    assert first[1] == "fresh probe" and again == (first[0], "hit") and built == ["eager", "onnx"]
    assert all(ms > 0 for ms in first[0].values())
    # other candidates (another machine's libraries) probe again
    assert auto_path._member_probe(member, 32, ["eager"], build, 4, None, {})[1] == "fresh probe"
