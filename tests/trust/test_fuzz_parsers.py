"""Property-based fuzzing of everything that parses user files: anomalies.csv, the
Cholec80 phase / tool files and the folder source; and of the files a run, an export or
a stream leaves for others to read, as their consumers read them: export.json, errors.npz
(re-scoring), stream.jsonl, events.csv and scores.csv (the replay dashboard). Random bytes,
truncation, huge numbers, unicode, NaN and random JSON trees may only ever end in success
or one AnomalyzooError line."""
from __future__ import annotations

import io
import json
import math
import shutil
import tempfile
from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from anomalyzoo.dashboard.replay import snapshot_of
from anomalyzoo.data import annotations, build_splits
from anomalyzoo.data.sources.folder import IMAGE_EXTENSIONS
from anomalyzoo.deploy.export_meta import check_threshold, read_export_meta
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.report.evaluate import evaluate, write_evaluation
from anomalyzoo.runs.errors_store import ErrorStore
from anomalyzoo.runs.stream_files import CLOSED_BY, EVENT_FIELDS
from anomalyzoo.decision.thresholds import policy_from_state
from anomalyzoo.vocabulary import NORMAL
from conftest import compose_cfg
from data_fixtures import data_cfg

FUZZ = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
# the run, export and stream files: a consumer per example is slower than a parser
FUZZ_FILES = settings(max_examples=50, deadline=None, suppress_health_check=[HealthCheck.too_slow])

NUMBERS = st.one_of(st.integers(-3, 60), st.integers(), st.sampled_from([2**63, 2**64, 10**30])).map(str)
ODD_NUMBERS = st.sampled_from(["", " 3 ", "+4", "1e3", "0x10", "1_0", "\u0663", "3.0", "nan", "-0", "9" * 5000])
WORDS = st.sampled_from(["v1", "v2", "smoke", "bleeding", NORMAL, '"q,r"', '"', "\x00", "\ufeff", "\u2028"])
CELLS = st.one_of(NUMBERS, ODD_NUMBERS, WORDS, st.text(max_size=6))
NEWLINES = st.sampled_from(["\n", "\r\n", "\r"])


def often(common: st.SearchStrategy, rare: st.SearchStrategy, times: int = 3) -> st.SearchStrategy:
    """``common`` ``times`` times as often as ``rare``, so most examples get past the
    first check and reach the later ones."""
    # one_of() would collapse repeated branches, so draw the choice explicitly
    return st.integers(0, times).flatmap(lambda i: rare if i == times else common)


def document(header: str, odd_headers: list[str], row: st.SearchStrategy[str],
             sep: str) -> st.SearchStrategy[bytes]:
    """A header (maybe with a BOM) and rows, maybe cut anywhere; or random bytes."""
    rows = st.lists(often(row, st.lists(CELLS, max_size=9).map(sep.join), times=12), max_size=6)
    text = st.tuples(often(st.just(header), st.sampled_from(odd_headers), times=7),
                     st.sampled_from(["", "\ufeff"]), rows, NEWLINES).map(
        lambda t: (t[1] + t[3].join([t[0], *t[2]]) + t[3]).encode())
    cut = often(st.none(), st.integers(0, 300), times=5)
    return often(st.builds(lambda data, n: data[:n], text, cut), st.binary(max_size=200), times=7)


ANOMALY_ROWS = often(
    st.tuples(st.sampled_from(["v1", "v2"]), st.integers(0, 40), st.integers(0, 8),
              st.sampled_from(["smoke", "bleeding", " defocus "])).map(
        lambda r: f"{r[0]},{r[1]},{r[1] + r[2]},{r[3]}"),
    st.lists(CELLS, min_size=4, max_size=4).map(",".join))
ANOMALY_FILES = document(",".join(annotations.ANOMALIES_HEADER),
                         ["video,start,end,type", " video , start_frame,end_frame ,type", ""], ANOMALY_ROWS, ",")
PHASE_FILES = document("Frame\tPhase", ["Frame Phase", "Frame", "Phase\tFrame"], often(
    st.tuples(st.integers(0, 3), st.sampled_from(annotations.CHOLEC80_PHASES)).map(
        lambda r: f"{r[0]}\t{r[1]}"),
    st.lists(st.one_of(CELLS, st.sampled_from(annotations.CHOLEC80_PHASES)), max_size=3).map("\t".join)),
    "\t")
TOOL_HEADER = "\t".join(("Frame", *annotations.CHOLEC80_TOOLS))
TOOL_FILES = document(TOOL_HEADER, [TOOL_HEADER.replace("Hook", "Hook2"), "Frame"], often(
    st.tuples(NUMBERS, st.lists(st.sampled_from("01"), min_size=7, max_size=7)).map(
        lambda r: "\t".join([r[0], *r[1]])),
    st.lists(CELLS, min_size=7, max_size=9).map("\t".join)), "\t")


def parse(read, data: bytes):
    """``read`` a file holding ``data``: its result, or the one-line error it raised."""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "labels.txt"
        path.write_bytes(data)
        try:
            return read(path)
        except AnomalyzooError as err:
            assert err.path == str(path) and "\n" not in str(err), str(err)
            return err


@FUZZ
@given(ANOMALY_FILES)
def test_fuzz_anomalies_csv(data):
    spans = parse(annotations.read_anomalies, data)
    if isinstance(spans, AnomalyzooError):
        return
    for s in spans:
        assert 0 <= s.start <= s.end and s.video and s.type not in ("", NORMAL)
    for video in {s.video for s in spans}:
        labels, types = annotations.label_frames(spans, video, np.arange(0, 50, 3))
        assert ((labels == 1) == (types != NORMAL)).all()


@FUZZ
@given(PHASE_FILES)
def test_fuzz_phase_file(data):
    phases = parse(annotations.read_phases, data)
    if not isinstance(phases, AnomalyzooError):
        assert set(phases.tolist()) <= set(annotations.CHOLEC80_PHASES)


@FUZZ
@given(TOOL_FILES)
def test_fuzz_tool_file(data):
    tools = parse(annotations.read_tools, data)
    if not isinstance(tools, AnomalyzooError):
        frames, presence = tools
        assert len(frames) == len(presence) and set(presence.ravel().tolist()) <= {0, 1}


def encoded_image(shape: tuple[int, int, int], dtype: str, ext: str) -> bytes:
    img = np.random.default_rng(0).integers(0, 255, shape).astype(dtype)
    ok, buf = cv2.imencode(ext, img)
    assert ok
    return buf.tobytes()


VALID_IMAGES = st.one_of(
    st.builds(encoded_image, st.tuples(st.integers(1, 40), st.integers(1, 40), st.sampled_from([1, 3, 4])),
              st.sampled_from(["uint8", "uint16"]), st.just(".png")),
    st.builds(encoded_image, st.tuples(st.integers(1, 40), st.integers(1, 40), st.just(3)),
              st.just("uint8"), st.sampled_from([".jpg", ".bmp", ".tiff", ".webp"])))
IMAGES = often(VALID_IMAGES, st.one_of(st.binary(max_size=64),
                                       st.builds(lambda b, n: b[:n], VALID_IMAGES, st.integers(0, 200))))
NAMES = st.text(st.characters(blacklist_categories=["Cs", "Cc"], blacklist_characters="/\\\x00"),
                min_size=1, max_size=8).filter(lambda n: n not in (".", ".."))
FILES = st.lists(st.tuples(NAMES, st.sampled_from([*IMAGE_EXTENSIONS, ".PNG", ".txt"]), IMAGES),
                 min_size=1, max_size=4)
FRACTION = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.sampled_from([0.0, 0.5, 1.0]))


@FUZZ
@given(normal=FILES, anomalous=st.dictionaries(often(NAMES, st.just(NORMAL)), FILES, max_size=2),
       fractions=st.one_of(st.none(), st.fixed_dictionaries(
           {"train": FRACTION, "calib": FRACTION, "test": FRACTION})),
       seed=st.one_of(st.integers(-2, 3), st.integers(0, 2**70)), stride=st.integers(1, 3))
def test_fuzz_folder_source(normal, anomalous, fractions, seed, stride):
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "imgs"
        for folder, files in [("normal", normal)] + [(f"anomalous/{k}", f) for k, f in anomalous.items()]:
            (root / folder).mkdir(parents=True, exist_ok=True)
            for name, ext, content in files:
                (root / folder / f"{name}{ext}").write_bytes(content)
        overrides = {"seed": seed, "stride": stride, "image_size": 8}
        if fractions is not None:
            overrides["split_fractions"] = fractions
        try:
            splits = build_splits(data_cfg("folder", Path(tmp) / "cache", root=str(root), **overrides))
        except AnomalyzooError as err:
            assert "\n" not in err.message, str(err)
            return
        assert len(splits["train"]) >= 1
        for fs in splits.values():
            assert fs.frames.shape[1:] == (8, 8, 3) and ((fs.labels == 1) == (fs.types != NORMAL)).all()


@pytest.mark.parametrize("overrides, key", [  # what the fuzzer found, as plain cases
    ({"split_fractions": {"train": float("nan"), "calib": 0.5, "test": 0.5}}, "data.split_fractions"),
    ({"split_fractions": {"train": 1.0, "tset": 0.5}}, "data.split_fractions"),
    ({"seed": -1}, "data.seed"),
    ({"stride": 1.5}, "data.stride"),
])
def test_bad_folder_settings_name_the_key(tmp_path, overrides, key):
    (tmp_path / "imgs" / "normal").mkdir(parents=True)
    cv2.imwrite(str(tmp_path / "imgs" / "normal" / "a.png"), np.zeros((4, 4, 3), np.uint8))
    with pytest.raises(AnomalyzooError, match=key):
        build_splits(data_cfg("folder", tmp_path / "cache", root=str(tmp_path / "imgs"), **overrides))


# -- files a run, an export or a stream leaves for others --------------------------------------

JSON_LEAVES = st.one_of(
    st.none(), st.booleans(), st.integers(-3, 300), st.sampled_from([2**63, -2**63 - 1, 10**30]),
    st.floats(allow_nan=False, allow_infinity=False), st.text(max_size=8),
    st.sampled_from(["", "../model.onnx", "/etc/passwd", "${oc.env:HOME}", "bf16-mixed", "rmse",
                     "dual", "model.onnx", "nan", "1e999", "\x00"]))
JSON_TREES = st.recursive(JSON_LEAVES, lambda kids: st.one_of(
    st.lists(kids, max_size=4), st.dictionaries(st.text(max_size=6), kids, max_size=4)), max_leaves=12)
# text-level damage JSON values cannot express: constants, deep nesting, cuts
RAW_JSON = st.sampled_from(["NaN", "Infinity", "-Infinity", "1e999", "[" * 5000, '"\\ud800"', "\ud800", "{"])


def key_paths(tree, prefix=()):
    """Every (path of keys/indices) in a JSON tree, the root included."""
    yield prefix
    items = tree.items() if isinstance(tree, dict) else enumerate(tree) if isinstance(tree, list) else ()
    for k, v in items:
        yield from key_paths(v, prefix + (k,))


@st.composite
def mutated(draw, template):
    """``template`` with up to three of its values replaced by random JSON, or deleted."""
    tree = json.loads(json.dumps(template))
    for _ in range(draw(st.integers(1, 3))):
        paths = [p for p in key_paths(tree) if p]
        if not paths:
            break
        path = draw(st.sampled_from(paths))
        parent = tree
        for k in path[:-1]:
            parent = parent[k]
        if isinstance(parent, dict) and draw(st.booleans()):
            del parent[path[-1]]
        else:
            parent[path[-1]] = draw(JSON_TREES)
    return tree


def json_documents(template) -> st.SearchStrategy[bytes]:
    """Mostly ``template`` mutated, sometimes raw damage, random trees, bytes or a cut."""
    text = often(mutated(template).map(json.dumps),
                 st.one_of(JSON_TREES.map(json.dumps),
                           st.tuples(st.just(json.dumps(template)), RAW_JSON, st.integers(0, 400)).map(
                               lambda t: t[0][:t[2]] + t[1] + t[0][t[2]:])), times=4)
    return often(text.map(lambda t: t.encode("utf-8", "surrogatepass")), st.one_of(
        st.binary(max_size=200),
        st.tuples(st.just(json.dumps(template).encode()), st.integers(0, 400)).map(lambda t: t[0][:t[1]])),
        times=6)


def consume(read, *args):
    """``read(*args)``: its result, or the one-line AnomalyzooError it raised; nothing else."""
    try:
        return read(*args)
    except AnomalyzooError as err:
        assert "\n" not in str(err), str(err)
        return err


@FUZZ_FILES
@given(data=st.data())
def test_fuzz_export_json(exported, data):
    template = json.loads((exported / "export.json").read_text())
    document = data.draw(json_documents(template))
    with tempfile.TemporaryDirectory() as tmp:
        (Path(tmp) / "export.json").write_bytes(document)
        meta = consume(read_export_meta, Path(tmp))
    if not isinstance(meta, AnomalyzooError):
        assert isinstance(meta, dict) and isinstance(meta.get("files"), dict)
        # a threshold that passed the reader scores frames as the stream feeds them
        score_frames(meta["threshold"])


def score_frames(state: dict) -> None:
    """A stored policy that loaded scores frames as the stream feeds them, without a crash."""
    score = policy_from_state(state).scorer()
    for error in (0.0, 0.05, 1e3, 0.01, 0.0):
        assert not math.isnan(score(error))


STATE_VALUES = st.one_of(st.sampled_from([0.0, -0.0, -1.0, 0.5, 2.5, 1e20, 10 ** 20, 10 ** 6 + 1, 1, 3,
                                          50, 99.0, None, True, "3", float("nan"), float("inf")]),
                         st.floats(-1e6, 1e6), st.integers(-5, 100))
POLICY_STATES = {  # a valid stored state of each policy, as its state() writes it
    "single": {"high": 0.2}, "dual": {"low": 0.01, "high": 0.2}, "f1_optimal": {"high": 0.2},
    "percentile": {"high": 0.2, "low": 0.01, "high_percentile": 99.0, "low_percentile": 1.0},
    "adaptive": {"median": 0.1, "scale": 0.02, "z_low": -3.0, "z_high": 3.0, "window": 50,
                 "warmup": 10, "low_percentile": 1.0, "high_percentile": 99.0}}


@FUZZ
@given(name=st.sampled_from(sorted(POLICY_STATES)), data=st.data())
def test_fuzz_stored_threshold_states(name, data):
    """metrics.json's and export.json's ``threshold`` with one to three numbers changed: refused
    at load in one line, or it scores (a zero scale divided by zero, a window of 1e20
    overflowed the history, both at the stream's first frame)."""
    state = {"name": name, **POLICY_STATES[name]}
    for key in data.draw(st.lists(st.sampled_from(sorted(state.keys() - {"name"})), min_size=1,
                                  max_size=3)):
        state[key] = data.draw(STATE_VALUES)
    if not isinstance(consume(check_threshold, state, Path("metrics.json")), AnomalyzooError):
        score_frames(state)


@lru_cache(maxsize=1)
def eval_cfg():
    """The config re-scoring evaluates with (no bootstrap: one example, one evaluation)."""
    return compose_cfg(["model=tiny_ae", "bootstrap.resamples=0"])


SPLIT_ARRAYS = {"labels": "int", "types": "str", "videos": "str", "frames": "int", "fps": "float",
                "rmse": "float"}


@st.composite
def split_arrays(draw, split: str):
    """One split's arrays as a run writes them (1 or 2 videos; calib long enough for a band
    more often than not), then, now and then, one or two of them broken: cut short, 2-D,
    text, another dtype, empty, absent, labels other than 0/1, a NaN or infinite error."""
    n = draw(often(st.integers(20, 40), st.integers(1, 19)) if split == "calib" else st.integers(1, 12))
    videos = np.array([draw(st.sampled_from(["v1", "v2"])) for _ in range(n)])
    labels = np.array(draw(st.lists(st.sampled_from([0, 1]), min_size=n, max_size=n)), np.int64)
    if split == "calib":
        labels[:] = 0
    errors = np.array(draw(st.lists(st.floats(0, 200), min_size=n, max_size=n)))
    arrays = {"labels": labels, "types": np.where(labels == 1, "smoke", NORMAL), "videos": videos,
              "frames": np.arange(n, dtype=np.int64) * 2, "fps": np.full(n, 25.0), "rmse": errors}
    broken = draw(often(st.just([]), st.lists(st.sampled_from(sorted(SPLIT_ARRAYS)), min_size=1,
                                              max_size=2), times=2))
    for name in dict.fromkeys(broken):  # each array broken at most once, from its whole form
        a = arrays[name]
        numeric = a.dtype.kind != "U"
        arrays[name] = draw(st.sampled_from([
            a[:-1], a.reshape(1, -1), a.astype(str), a.astype(np.float32) if numeric else a[::-1],
            np.zeros(0), None, a - 3 if numeric else a,
            np.where(np.arange(n) == 0, draw(st.sampled_from([np.nan, np.inf])), a) if numeric else a]))
    return {f"{split}/{k}": v for k, v in arrays.items() if v is not None}


def npz_bytes(arrays: dict) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


ERROR_FILES = often(st.tuples(split_arrays("calib"), split_arrays("test")).map(
    lambda t: npz_bytes({**t[0], **t[1]})), st.one_of(
    st.binary(max_size=300),
    st.tuples(st.tuples(split_arrays("calib"), split_arrays("test")).map(
        lambda t: npz_bytes({**t[0], **t[1]})), st.integers(0, 2000)).map(lambda t: t[0][:t[1]])),
    times=5)


@FUZZ_FILES
@given(ERROR_FILES)
def test_fuzz_errors_npz(data):
    """errors.npz as re-scoring reads it: loaded, then evaluated (threshold fit, metrics) and
    the evaluation written."""
    with tempfile.TemporaryDirectory() as tmp:
        run_dir = Path(tmp)
        (run_dir / "errors.npz").write_bytes(data)
        store = consume(ErrorStore.load, run_dir)
        if isinstance(store, AnomalyzooError):
            return
        result = consume(evaluate, eval_cfg(), store)
        if isinstance(result, AnomalyzooError):
            return
        # and stored, as task=test writes it: scores.csv, metrics.json, report.md, figures
        metrics = consume(write_evaluation, result, run_dir / "out", "fuzz")
    if not isinstance(metrics, AnomalyzooError):
        assert metrics["frames"] == len(store.errors("test", "rmse"))


FRAME = {"frame": 0, "time": 0.0, "error": 1.5, "score": 0.2, "smoothed": 0.2, "label": 1,
         "event": None, "latency_ms": 2.0}
FRAME_LINES = often(mutated(FRAME).map(lambda r: json.dumps(r)),
                    st.one_of(JSON_TREES.map(json.dumps), RAW_JSON, st.text(max_size=20)), times=8)
EVENT_ROW = ["1", "2", "4", "0.08", "0.16", "3", "0.9", "3", "end of stream"]
EVENT_CELLS = st.one_of(CELLS, st.sampled_from([*CLOSED_BY, "nan", "inf", "-1", "1e3"]))
EVENT_LINES = often(st.tuples(st.integers(0, 8), EVENT_CELLS).map(
    lambda t: ",".join(EVENT_ROW[:t[0]] + [t[1]] + EVENT_ROW[t[0] + 1:])),
    st.lists(EVENT_CELLS, max_size=11).map(",".join), times=4)


def lines_file(header: list[str], lines: st.SearchStrategy[str]) -> st.SearchStrategy[bytes]:
    """Lines joined with newlines, maybe cut anywhere; or random bytes."""
    text = st.lists(lines, max_size=8).map(lambda rows: "".join(r + "\n" for r in header + rows))
    cut = often(st.none(), st.integers(0, 600), times=3)
    return often(st.builds(lambda t, n: t.encode("utf-8", "surrogatepass")[:n], text, cut),
                 st.binary(max_size=200), times=8)


def write_stream(directory: Path, frames: bytes, events: bytes) -> Path:
    directory.mkdir()
    (directory / "stream.jsonl").write_bytes(frames)
    (directory / "events.csv").write_bytes(events)
    return directory


def served(snapshot: dict) -> None:
    """What the dashboard's server does with a snapshot: strict JSON, no NaN."""
    json.dumps(snapshot, allow_nan=False)


GOOD_FRAMES = "".join(json.dumps({**FRAME, "frame": i}) + "\n" for i in range(3)).encode()
GOOD_EVENTS = (",".join(EVENT_FIELDS) + "\n" + ",".join(EVENT_ROW) + "\n").encode()


@FUZZ_FILES
@given(lines_file([], FRAME_LINES))
def test_fuzz_stream_jsonl(frames):
    with tempfile.TemporaryDirectory() as tmp:
        snap = consume(snapshot_of, write_stream(Path(tmp) / "s", frames, GOOD_EVENTS))
    if not isinstance(snap, AnomalyzooError):
        served(snap)
        assert all(len(v) == len(snap["points"]["frame"]) for v in snap["points"].values())
        assert all(isinstance(f, int) and f >= 0 for f in snap["points"]["frame"])


@FUZZ_FILES
@given(lines_file([",".join(EVENT_FIELDS)], EVENT_LINES))
def test_fuzz_events_csv(events):
    with tempfile.TemporaryDirectory() as tmp:
        snap = consume(snapshot_of, write_stream(Path(tmp) / "s", GOOD_FRAMES, events))
    if not isinstance(snap, AnomalyzooError):
        served(snap)
        assert all(e["closed_by"] in CLOSED_BY and math.isfinite(e["duration_s"]) for e in snap["events"])


SCORE_HEADER = "video,frame,error,score,label,type,prediction"
SCORE_ROW = ["test_1", "0", "121.7", "0.03", "0", "normal", "1"]
SCORE_LINES = often(st.tuples(st.integers(0, 6), CELLS).map(
    lambda t: ",".join(SCORE_ROW[:t[0]] + [t[1]] + SCORE_ROW[t[0] + 1:])),
    st.lists(CELLS, max_size=9).map(",".join), times=4)


def replayed_with(trained_run: Path, name: str, data: bytes):
    """The replay snapshot of a copy of the run's page files with ``name`` replaced by ``data``."""
    with tempfile.TemporaryDirectory() as tmp:
        run_dir = Path(tmp) / "run"
        run_dir.mkdir()
        for other in ("config.yaml", "metrics.json", "scores.csv"):
            shutil.copy(trained_run / other, run_dir / other)
        (run_dir / name).write_bytes(data)
        return consume(snapshot_of, run_dir)


@FUZZ_FILES
@given(scores=lines_file([SCORE_HEADER], SCORE_LINES))
def test_fuzz_scores_csv(trained_run, scores):
    snap = replayed_with(trained_run, "scores.csv", scores)
    if not isinstance(snap, AnomalyzooError):
        served(snap)
        for video in snap["videos"].values():
            assert len(video["frame"]) == len(video["error"]) == len(video["score"])


SUMMARY = {"source": "clip.mp4", "mode": "realtime", "from": "/nonexistent/run", "fps": 30.0,
           "frames_scored": 3, "frames_dropped": 0, "wall_s": 0.1, "latency_ms_p50": 2.0,
           "completed": False, "stopped_by": "interrupt"}


@FUZZ_FILES
@given(json_documents(SUMMARY))
def test_fuzz_stream_summary_json(summary):
    with tempfile.TemporaryDirectory() as tmp:
        directory = write_stream(Path(tmp) / "s", GOOD_FRAMES, GOOD_EVENTS)
        (directory / "stream_summary.json").write_bytes(summary)
        snap = consume(snapshot_of, directory)
    if not isinstance(snap, AnomalyzooError):
        served(snap)


@FUZZ_FILES
@given(data=st.data())
def test_fuzz_replayed_metrics_json(trained_run, data):
    template = json.loads((trained_run / "metrics.json").read_text())
    metrics = data.draw(json_documents({k: template[k] for k in (
        "auroc", "aupr", "precision", "recall", "f1", "frames", "score", "threshold", "per_type")}))
    snap = replayed_with(trained_run, "metrics.json", metrics)
    if not isinstance(snap, AnomalyzooError):
        served(snap)
