"""Run and export directories are data: a crafted file is refused and never executed,
an unreadable one is one line naming it, and a rerun never mixes checkpoints."""
import contextlib
import io
import json
import os
import shutil
import zipfile
from pathlib import Path

import pytest
import torch
import yaml
from conftest import compose_cfg

from anomalyzoo.deploy.paths import is_graph
from anomalyzoo.tasks import run
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.models.weights import run_state_dict
from anomalyzoo.runs.rundir import RunDir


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


def payload(marker: Path) -> bytes:
    buf = io.BytesIO()
    torch.save(RunsCode(marker), buf)
    return buf.getvalue()


PT2_CRAFTS = ("use_pickle", "sample_inputs")


def craft_pt2(path: Path, marker: Path, kind: str) -> Path:
    """A real torch.export archive of a tiny module, made to run ``touch marker`` when
    torch.export.load opens it: ``use_pickle`` marks a weight as pickled in
    model_weights_config.json and puts the payload in its place; ``sample_inputs`` replaces
    data/sample_inputs/model.pt, which torch retries with weights_only=False."""
    honest = path.with_suffix(".honest.pt2")
    module = torch.nn.Linear(2, 2)
    torch.export.save(torch.export.export(module, (torch.rand(1, 2),)), str(honest))
    crafted = set()
    with zipfile.ZipFile(honest) as src, zipfile.ZipFile(path, "w") as dst:
        for info in src.infolist():
            data = src.read(info.filename)
            if kind == "use_pickle" and info.filename.endswith("data/weights/model_weights_config.json"):
                config = json.loads(data)
                config["config"]["weight"]["use_pickle"] = True
                data = json.dumps(config).encode()
                crafted.add("config")
            elif kind == "use_pickle" and info.filename.endswith("data/weights/weight_0"):
                data = payload(marker)
                crafted.add("weight")
            elif kind == "sample_inputs" and info.filename.endswith("data/sample_inputs/model.pt"):
                data = payload(marker)
                crafted.add("sample_inputs")
            dst.writestr(info, data)
    honest.unlink()
    assert crafted == ({"config", "weight"} if kind == "use_pickle" else {"sample_inputs"})
    return path


@pytest.mark.parametrize("kind", PT2_CRAFTS)
def test_the_crafted_archives_run_code_when_torch_export_load_opens_them(tmp_path, kind):
    """The control for every test below: the crafted archives are live, so that their
    never running under anomalyzoo means something."""
    marker = tmp_path / "pwned"
    archive = craft_pt2(tmp_path / "model.pt2", marker, kind)
    with contextlib.suppress(Exception):  # torch fails after the payload ran
        torch.export.load(str(archive))
    assert marker.exists()


def _v1(export_dir: Path) -> None:
    """What task=export wrote before format_version 2: a model name, model.pt2, no weights."""
    def edit(meta):
        meta.update(format_version=1, model=meta["model"]["name"])
        meta["files"].pop("weights")
        meta["files"]["torch_export"] = "model.pt2"
    _rewrite_meta(export_dir, edit)
    (export_dir / "weights.pt").unlink()


@pytest.fixture
def crafted_exports(exported, tmp_path):
    """-> (make(kind, version, precision) -> a copy of the export with a crafted model.pt2
    that export.json names, marker). Version 2 keeps its honest weights.pt."""
    marker = tmp_path / "pwned"

    def make(kind: str, version: int = 2, precision: str | None = None) -> Path:
        shared = Path(shutil.copytree(exported, tmp_path / f"export-{kind}-v{version}-{precision}"))
        craft_pt2(shared / "model.pt2", marker, kind)
        if version == 1:
            _v1(shared)
        else:
            _rewrite_meta(shared, lambda m: m["files"].update(torch_export="model.pt2"))
        if precision:
            _rewrite_meta(shared, lambda m: m.update(precision=precision))
        return shared

    return make, marker


def _stream(from_dir: Path, path: str, tiny_saras: Path, out: Path) -> dict:
    return run(compose_cfg(["task=stream", f"from_run={from_dir}", f"infer.path={path}",
                            f"source={tiny_saras / 'test' / 'test_1.mp4'}", "stream.console=false",
                            "threads=1", f"run_dir={out}"]))


# every path a CPU runs; cuda* need a GPU. auto on an export whose export.json says 32-true
# ("auto") and bf16-mixed ("auto-bf16"), whatever this CPU trained at
AUTO_PRECISION = {"auto": "32-true", "auto-bf16": "bf16-mixed"}
# the torch.compile paths run only in test_infer_paths.py (compiling takes 10-25 s per path); here
# they are named where they are refused before anything is compiled (weights.pt, a version-1 export)
COMPILED = ["compile", "compile_bf16"]
STREAMED_PATHS = ["eager", "channels_last", "fused", "bf16", "bf16_weights", "onnx", "int8", "openvino",
                  "auto", "auto-bf16"]
CPU_PATHS = STREAMED_PATHS + COMPILED
TORCH_PATHS = ["eager", "channels_last", "fused", "bf16", "bf16_weights", *COMPILED]


@pytest.fixture(autouse=True)
def short_auto_probe(monkeypatch):
    from anomalyzoo.stream import auto_path

    monkeypatch.setattr(auto_path, "PROBE_S", 0.2)


@pytest.mark.parametrize("path", STREAMED_PATHS)
def test_a_crafted_pt2_never_runs_under_any_infer_path(crafted_exports, tiny_saras, tmp_path, path):
    make, marker = crafted_exports
    for kind in PT2_CRAFTS:
        shared = make(kind, precision=AUTO_PRECISION.get(path))
        summary = _stream(shared, path.removesuffix("-bf16"), tiny_saras, tmp_path / f"out-{kind}")
        assert summary["completed"] and summary["frames_scored"] == 30, kind
        assert not marker.exists(), kind


def test_a_crafted_pt2_is_never_loaded_by_the_onnx_path(crafted_exports, tiny_saras, tmp_path):
    """A version-1 export (its network was model.pt2) still streams on ONNX Runtime."""
    make, marker = crafted_exports
    for kind in PT2_CRAFTS:
        summary = _stream(make(kind, version=1), "onnx", tiny_saras, tmp_path / f"out-{kind}")
        assert summary["completed"] and summary["frames_scored"] == 30 and not marker.exists()


@pytest.mark.parametrize("path", TORCH_PATHS)
def test_a_torch_path_on_a_version_1_export_says_to_re_export(crafted_exports, tiny_saras, tmp_path,
                                                               trained_run, path):
    make, marker = crafted_exports
    for kind in PT2_CRAFTS:
        with pytest.raises(AnomalyzooError) as err:
            _stream(make(kind, version=1), path, tiny_saras, tmp_path / f"out-{kind}")
        message = str(err.value)
        assert "\n" not in message and "key 'format_version'" in message
        assert f"re-export it: task=export from_run={trained_run.resolve()}" in message
        assert not marker.exists()


@pytest.mark.parametrize("precision", ["32-true", "bf16-mixed"])
def test_auto_on_a_version_1_export_streams_on_onnx(crafted_exports, tiny_saras, tmp_path, precision):
    make, marker = crafted_exports
    summary = _stream(make("use_pickle", version=1, precision=precision), "auto", tiny_saras,
                      tmp_path / "out")
    assert summary["infer_path"] == "onnx" and summary["frames_scored"] == 30
    assert list(summary["infer_auto"]["candidates"]) == ["onnx"]
    assert "version-1 export" in summary["infer_auto"]["pruned"]["eager"]
    assert not marker.exists()


@pytest.mark.parametrize("path", CPU_PATHS)
def test_a_crafted_weights_file_is_refused_by_every_torch_path(exported, tiny_saras, tmp_path, path):
    """weights.pt with a pickle that calls os.system: torch paths (and auto, which measures
    them) refuse it with one line; the ONNX and OpenVINO paths never read it."""
    shared = Path(shutil.copytree(exported, tmp_path / "export"))
    marker = tmp_path / "pwned"
    craft(shared / "weights.pt", marker)
    if path in AUTO_PRECISION:
        _rewrite_meta(shared, lambda m: m.update(precision=AUTO_PRECISION[path]))
    if is_graph(path):
        assert _stream(shared, path, tiny_saras, tmp_path / "out")["frames_scored"] == 30
    else:
        with pytest.raises(AnomalyzooError) as err:
            _stream(shared, path.removesuffix("-bf16"), tiny_saras, tmp_path / "out")
        assert str(err.value).startswith(f"{shared / 'weights.pt'}: refused to load, it may be "
                                         f"crafted: ") and "posix.system" in str(err.value)
        assert "\n" not in str(err.value)
    assert not marker.exists()


@pytest.mark.parametrize("edit,message", [
    (lambda m: m["model"]["encoder"].update(width=16), "weights.pt: the state dict does not fit "
     "the model config of export.json .*of another shape"),
    (lambda m: m["model"]["encoder"].update(depth=3), "weights.pt: the state dict does not fit"),
    (lambda m: m["model"]["encoder"].update(bogus=1), "export.json, key 'model': the model config "
     "does not build a network: TypeError"),
    (lambda m: m["model"].update(skip="sideways"), "export.json, key 'model': .*skip style 'sideways'"),
])
def test_a_model_config_that_does_not_fit_its_weights_is_one_line(exported, tmp_path, edit, message):
    from anomalyzoo.deploy.model import load_deployed

    shared = Path(shutil.copytree(exported, tmp_path / "export"))
    _rewrite_meta(shared, edit)
    model = load_deployed(shared)
    assert model.predictor("onnx").path == "onnx"  # the ONNX paths need no weights
    with pytest.raises(AnomalyzooError, match=message) as err:
        model.predictor("eager")
    assert "\n" not in str(err.value)


def test_the_generator_hands_off_json_in_a_private_directory(tmp_path, monkeypatch):
    """The synthetic generator's children: JSON both ways (no pickle to plant), the results in
    a fresh directory only this user can enter, and the same results as rendering in-process."""
    import subprocess

    from anomalyzoo.data.progress import Progress
    from anomalyzoo.data.synthetic import writer
    from anomalyzoo.data.synthetic.anomalies import Span

    jobs = [writer.VideoJob(f"clip_{i}", f"train/clip_{i}.mp4", (0, 5, i), "cholec80", (48, 32),
                            25.0, 6, (Span("smoke", 2, 4),) if i else (), 1.0) for i in range(2)]
    handoffs = []

    class Tap:
        """A child's stdin, read on its way: what the parent hands off."""

        def __init__(self, pipe):
            self.pipe = pipe

        def write(self, data: bytes) -> int:
            sent = json.loads(data)  # not a pickle: JSON parses it
            private = Path(sent["results"]).parent
            handoffs.append((private, private.stat().st_mode & 0o777))
            return self.pipe.write(data)

        def __getattr__(self, name):
            return getattr(self.pipe, name)

    class Spied(subprocess.Popen):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            self.stdin = Tap(self.stdin)

    monkeypatch.setattr(writer.subprocess, "Popen", Spied)
    with Progress(sum(job.n_frames for job in jobs), "frame", "test") as bar:
        in_children = writer.render_all(jobs, tmp_path / "children", 2, bar)
    in_process = [writer.render_job(job, str(tmp_path / "here")) for job in jobs]
    assert in_children == in_process and in_process[1].phases and in_process[1].tools
    assert len(handoffs) == 2 and len({p for p, _ in handoffs}) == 2
    for private, mode in handoffs:
        assert mode == 0o700 and not private.is_relative_to(tmp_path) and not private.exists()


ADAPTIVE = {"name": "adaptive", "median": 0.1, "scale": 0.02, "z_low": None, "z_high": 3.0,
            "window": 50, "warmup": 10, "low_percentile": None, "high_percentile": 99.0}


def _rewrite_meta(export_dir: Path, edit) -> None:
    meta_path = export_dir / "export.json"
    meta = json.loads(meta_path.read_text())
    edit(meta)
    # NaN and Infinity are no JSON; an overflowing number (1e999) would read as an infinity,
    # so the reader refuses it too
    meta_path.write_text(json.dumps(meta).replace("Infinity", "1e999"))


@pytest.mark.parametrize("edit,message", [
    (lambda m: m["files"].update(onnx="/etc/passwd"), "files.onnx.*file name inside"),
    (lambda m: m["files"].update(onnx="../model.onnx"), "files.onnx.*file name inside"),
    (lambda m: m.update(format_version=99), "format_version 99 is not supported"),
    (lambda m: m["threshold"].update(high=float("inf")), "export.json: .*1e999 is out of the finite float range"),
    (lambda m: m["threshold"].update(low=1e9, high=1.0), "low 1000000000.0 is above high 1.0"),
    (lambda m: m["threshold"].update(low=-2e9, high=-1e9), "high -1000000000.0 is negative"),
    (lambda m: m.clear(), "format_version None"),
    (lambda m: m["preprocessing"].update(image_size="big"), "preprocessing.image_size"),
    (lambda m: m.update(format_version=True), "format_version True is not supported"),
    (lambda m: m.pop("model"), "key 'model': model must be a dict, got None"),
])
def test_export_json_is_validated(exported, tmp_path, edit, message):
    shared = Path(shutil.copytree(exported, tmp_path / "export"))
    _rewrite_meta(shared, edit)
    from anomalyzoo.deploy.model import load_deployed

    with pytest.raises(AnomalyzooError, match=message) as err:
        load_deployed(shared)
    assert "export.json" in str(err.value)


@pytest.mark.parametrize("edit,message", [
    # the probe that asked for 2.6 EiB: a frame buffer of a crafted size
    (lambda m: m["preprocessing"].update(image_size=2 ** 31), r"key 'preprocessing.image_size': "
     r"got 2147483648; allowed: an integer in \[1, 4096\]"),
    (lambda m: m["preprocessing"].update(image_size=0), "key 'preprocessing.image_size': got 0"),
    (lambda m: m["preprocessing"].update(image_size=True), "key 'preprocessing.image_size': got True"),
    (lambda m: m["preprocessing"].update(image_size=64), "key 'model.input_size': model.input_size "
     "32 is not preprocessing.image_size 64"),
    (lambda m: (m["preprocessing"].update(image_size=64), m["model"].update(input_size=64)),
     r"key 'preprocessing.image_size': preprocessing.image_size 64 does not fit the input of "
     r"model.onnx: \[\('images', \['batch', 3, 32, 32\]\)\]"),
    (lambda m: m["preprocessing"].update(stride=0), "key 'preprocessing.stride': got 0; allowed: "
     r"an integer in \[1, 1000000\]"),
    (lambda m: m["preprocessing"].update(stride=10 ** 9), "key 'preprocessing.stride': got 1000000000"),
    (lambda m: m["preprocessing"].update(stride=2.5), "key 'preprocessing.stride': got 2.5"),
    (lambda m: m["model"].update(name="nope"), "key 'model.name': unknown model 'nope'; available: "
     ".*tiny_ae"),
    (lambda m: m["model"]["encoder"].update(name="${oc.env:HOME}"), "key 'model.encoder.name': "
     "holds an interpolation"),
    (lambda m: m["model"]["encoder"].update(width=-3), "key 'model.encoder.width': got -3"),
    (lambda m: m["model"].update(input_size=2 ** 40), "key 'model.input_size'"),
    (lambda m: m.update(score={"name": "patch_max", "patch": 0}), "key 'score.patch': got 0"),
    (lambda m: m["threshold"].update(high_percentile=float("inf")),
     "export.json: .*1e999 is out of the finite float range"),
    # build_score resolved the score config: HOME leaked into kwargs, ${nope} was a traceback
    (lambda m: m.update(score={"name": "rmse", "x": "${oc.env:HOME}"}),
     "key 'score.x': holds an interpolation"),
    (lambda m: m.update(score={"name": "rmse", "x": "${nope}"}), "key 'score.x': holds an interpolation"),
    (lambda m: m["threshold"].update(fitted_from="${oc.env:HOME}"),
     "key 'threshold.fitted_from': holds an interpolation"),
    # each policy checks its own numbers at load: these crashed the stream at its first frame
    (lambda m: m.update(threshold=dict(ADAPTIVE, scale=0.0)),
     "key 'threshold.scale': stored scale must be a finite positive number, got 0.0"),
    (lambda m: m.update(threshold=dict(ADAPTIVE, window=1e20)),
     r"key 'threshold.window': must be an integer in \[1, 1000000\], got 1e\+20"),
    (lambda m: m.update(threshold=dict(ADAPTIVE, z_low=3.0)), "key 'threshold.z_low': stored z_low 3"),
    (lambda m: m.update(threshold={"name": "single", "high": None}), "key 'threshold.high': stored high"),
])
def test_export_json_numbers_are_in_range(exported, tmp_path, edit, message):
    from anomalyzoo.deploy.model import load_deployed

    shared = Path(shutil.copytree(exported, tmp_path / "export"))
    _rewrite_meta(shared, edit)
    with pytest.raises(AnomalyzooError, match=message) as err:
        load_deployed(shared)
    assert str(err.value).startswith(str(shared / "export.json")) and "\n" not in str(err.value)


def test_the_export_ranges_docs_list_are_the_codes():
    from anomalyzoo.deploy.export_meta import EXPORT_RANGES

    docs = (Path(__file__).resolve().parents[2] / "docs" / "reliability.md").read_text()
    assert EXPORT_RANGES
    for r in EXPORT_RANGES:
        assert f"`{r.key}`: {r.describe()}" in docs, r.key


def test_invalid_export_json_is_one_line(exported, tmp_path):
    from anomalyzoo.deploy.model import load_deployed

    shared = Path(shutil.copytree(exported, tmp_path / "export"))
    (shared / "export.json").write_text("{not json")
    with pytest.raises(AnomalyzooError, match="export.json: corrupt export.json"):
        load_deployed(shared)


def _without_model(text: str) -> str:
    saved = yaml.safe_load(text)
    del saved["model"]
    return yaml.safe_dump(saved)


@pytest.mark.parametrize("name,content,message", [
    ("metrics.json", "{trunc", "corrupt metrics.json"),
    ("errors.npz", "not a zip", "errors.npz.*cannot read"),
    ("config.yaml", "a: [unclosed", "cannot parse the run's config"),
    ("config.yaml", "", r"config.yaml: the run's config is empty"),
    ("config.yaml", "42\n", "config.yaml: cannot parse the run's config"),
    ("config.yaml", _without_model, r"config.yaml, key 'model': the run's config has no 'model' group"),
    ("config.yaml", lambda text: text.replace("high_percentile: 99.0", "high_percentile: 150.0"),
     r"config.yaml, key 'threshold.high_percentile': got 150.0; allowed"),
    ("config.yaml", lambda text: text.replace("name: tiny_ae", "name: ${oc.env:HOME}"),
     r"config.yaml, key 'model.name': holds an interpolation"),
], ids=["metrics", "errors", "config-unparsable", "config-empty", "config-scalar",
        "config-no-model", "config-out-of-range", "config-interpolation"])
def test_corrupt_run_files_are_one_line_errors(shared_run, tmp_path, name, content, message):
    """Each one line naming the file: a stored config that parses but lacks what task=test,
    export and the stream read never reaches them as an omegaconf traceback."""
    path = shared_run / name
    path.write_text(content(path.read_text()) if callable(content) else content)
    with pytest.raises(AnomalyzooError, match=message) as err:
        run(compose_cfg(["task=test", f"from_run={shared_run}", f"run_dir={tmp_path / 'out'}"]))
    assert err.value.path == str(path) and "\n" not in str(err.value)


def test_a_truncated_best_checkpoint_falls_back_to_last(shared_run, caplog):
    best = shared_run / "checkpoints" / "best.ckpt"
    best.write_bytes(best.read_bytes()[:100])
    state = run_state_dict(RunDir.open(shared_run))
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


def test_lightning_s_resume_load_refuses_a_pickle_even_when_torch_is_told_to_unpickle(
        tmp_path, monkeypatch):
    """trainer.fit(ckpt_path=last) loads through the checkpoint plugin with weights_only=None,
    which TORCH_FORCE_NO_WEIGHTS_ONLY_LOAD=1 would make a full unpickle."""
    from anomalyzoo.engine.checkpointing import AtomicCheckpointIO

    marker = tmp_path / "pwned"
    craft(tmp_path / "last.ckpt", marker)
    monkeypatch.setenv("TORCH_FORCE_NO_WEIGHTS_ONLY_LOAD", "1")
    with pytest.raises(AnomalyzooError, match="refused to load, it may be crafted"):
        AtomicCheckpointIO().load_checkpoint(tmp_path / "last.ckpt", weights_only=None)
    assert not marker.exists()


def test_re_evaluations_naming_each_other_are_one_line_not_a_recursion(trained_run, tmp_path):
    saved = yaml.safe_load((trained_run / "config.yaml").read_text())
    a, b = tmp_path / "a", tmp_path / "b"
    for here, there in ((a, b), (b, a), (tmp_path / "self", tmp_path / "self")):
        here.mkdir(exist_ok=True)
        (here / "config.yaml").write_text(yaml.safe_dump({**saved, "task": "test",
                                                          "from_run": str(there)}))
    for here in (a, tmp_path / "self"):
        with pytest.raises(AnomalyzooError, match="errors.npz"):
            RunDir(here).errors()


def _moved(trained_run, tmp_path, **data) -> Path:
    """A copy of the trained run whose config.yaml names other ``data`` paths."""
    moved = Path(shutil.copytree(trained_run, tmp_path / "moved"))
    saved = yaml.safe_load((moved / "config.yaml").read_text())
    saved["data"].update({k: str(v) for k, v in data.items()})
    (moved / "config.yaml").write_text(yaml.safe_dump(saved))
    return moved


def test_a_failed_re_evaluation_leaves_no_run_so_the_corrected_retry_goes_ahead(trained_run,
                                                                                 tmp_path):
    moved = _moved(trained_run, tmp_path, root=tmp_path / "gone")
    out = tmp_path / "out"
    with pytest.raises(AnomalyzooError, match="gone"):  # patch_max is not stored: re-scored
        run(compose_cfg(["task=test", f"from_run={moved}", f"run_dir={out}", "score=patch_max",
                         "score.patch=4"]))
    assert sorted(p.name for p in out.iterdir()) == [".anomalyzoo.lock"]
    metrics = run(compose_cfg(["task=test", f"from_run={moved}", f"run_dir={out}"]))
    assert "auroc" in metrics and (out / "config.yaml").is_file()


def test_re_scoring_a_shared_run_caches_frames_where_the_command_says(trained_run, tiny_saras,
                                                                       tmp_path):
    elsewhere = tmp_path / "elsewhere"
    moved = _moved(trained_run, tmp_path, cache_dir=elsewhere)
    run(compose_cfg(["task=test", f"from_run={moved}", f"run_dir={tmp_path / 'out'}",
                     "score=patch_max", "score.patch=4", f"data.cache_dir={tmp_path / 'mine'}"]))
    assert not elsewhere.exists() and (tmp_path / "mine").is_dir()
