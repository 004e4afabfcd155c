"""No silent wrong answers, and one line with exit 2 for every user mistake (issue 19, items 4-5).

The range table (anomalyzoo/ranges.py), the input-size agreement, evaluation that cannot be
computed, the calibration size each threshold policy needs, a damaged errors.npz, and Hydra's
composition errors on the real command line.
"""
from __future__ import annotations

import fnmatch
import json
import logging
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import compose_cfg, config_leaves, number_like, refusals_of_every_task
from data_fixtures import write_saras
from helpers.cli import anomalyzoo_in_process
from omegaconf import OmegaConf

from anomalyzoo import ranges
from anomalyzoo.config import CONF_DIR
from anomalyzoo.__main__ import check_command_line
from anomalyzoo.data import build_splits
from anomalyzoo.data.annotations import AnomalySpan, label_frames, read_anomalies
from anomalyzoo.tasks import run
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.report.evaluate import evaluate, evaluation_title, write_evaluation
from anomalyzoo.report.metrics import summary_line
from anomalyzoo.runs.errors_store import ErrorStore
from anomalyzoo.scores import build_score
from anomalyzoo.decision.thresholds import (AdaptiveBand, DualThreshold, F1OptimalThreshold, MAX_FLOOR_FPR,
                                   PercentileThreshold, SingleThreshold, WARN_FLOOR_FPR)

ROOT = Path(__file__).resolve().parents[2]
CONF = Path(CONF_DIR)


# ---------------------------------------------------------------- the range table

def _nested(key: str, value, group_name: str | None) -> dict:
    """``{"threshold": {"name": "single", "value": v}}`` for ``threshold.value``."""
    parts = key.replace("*", "w").split(".")
    cfg: dict = {}
    node = cfg
    for part in parts[:-1]:
        node = node.setdefault(part, {})
    node[parts[-1]] = value
    if len(parts) > 1 and group_name is not None:
        cfg[parts[0]]["name"] = group_name
    return cfg


def _good(r: ranges.Range):
    if r.low is not None and r.high is not None:
        v = (r.low + r.high) / 2
    elif r.low is not None:
        v = r.low + (1 if r.kind is int else 0.5)
    else:
        v = 1
    v = int(v) if r.kind is int else float(v)
    return [v] if r.each else v


def _bad(r: ranges.Range) -> list:
    numbers = [float("nan"), float("inf")]
    if r.kind is int:
        numbers.append((r.low or 0) + 0.5)
    if r.low is not None:
        numbers.append(r.low if r.low_open else r.low - 1)
    if r.high is not None:
        numbers.append(r.high if r.high_open else r.high + 1)
    bad = ["abc", True, *([None] if None not in r.also else [])]
    if r.each:
        return bad + [[], _good(r)[0]] + [[n] for n in numbers]
    return bad + numbers


@pytest.mark.parametrize("r", ranges.RANGES, ids=lambda r: f"{r.key}:{'|'.join(r.when)}")
def test_every_range_refuses_a_value_outside_it(r):
    name = r.when[0] if r.when else "any"
    ranges.check_ranges(_nested(r.key, _good(r), name))  # a value inside passes
    for extra in r.also:
        ranges.check_ranges(_nested(r.key, extra, name))
    for value in _bad(r):
        with pytest.raises(AnomalyzooError) as err:
            ranges.check_ranges(_nested(r.key, value, name))
        key = r.key.replace("*", "w")
        assert err.value.key == key and r.describe() in str(err.value), value
        assert "\n" not in str(err.value)
    if r.when:  # another policy's key of the same name is not held to this range
        assert not r.applies(_nested(r.key, _bad(r)[-1], "another_" + name))


@pytest.mark.parametrize("overrides, key", [
    (["data.image_size=32"], "data.image_size"),
    (["score=patch_max", "score.patch=100"], "score.patch"),
    (["threshold=dual", "threshold.low_percentile=60", "threshold.high_percentile=40"],
     "threshold.low_percentile"),
    (["threshold=dual", "threshold.low_percentile=50", "threshold.high_percentile=50"],
     "threshold.low_percentile"),
    (["threshold=dual", "threshold.low=65", "threshold.high=48"], "threshold.low"),
    (["threshold=percentile", "threshold.low=99", "threshold.high=1"], "threshold.low"),
    (["threshold=adaptive", "threshold.warmup=20", "threshold.window=10"], "threshold.warmup"),
    (["model=resae", "model.encoder.depth=3", "model.decoder.skip_levels=3"],
     "model.decoder.skip_levels"),
])
def test_every_relation_refuses_a_value_that_breaks_it(overrides, key):
    with pytest.raises(AnomalyzooError) as err:
        ranges.check_ranges(compose_cfg(overrides))
    assert err.value.key == key and "\n" not in str(err.value)
    for other in overrides:  # each value it names is shown
        k, v = other.split("=")
        if "." in k:
            assert f"{k}={v}" in str(err.value)


def test_the_shipped_configs_are_inside_every_range(every_config):
    for _, cfg in every_config:
        ranges.check_ranges(cfg)


@pytest.mark.parametrize("override, key", [
    ("stream.queue_size=0", "stream.queue_size"),        # was an unbounded realtime queue
    ("threshold.value=-5", "threshold.value"),           # flagged every frame
    ("model.optim.lr=abc", "model.optim.lr"),
    ("model.optim.lr=-0.001", "model.optim.lr"),
    ("model.optim.lr=0", "model.optim.lr"),
    ("stream.dashboard_port=70000", "stream.dashboard_port"),
    ("stream.alpha=1.5", "stream.alpha"),
    ("bootstrap.level=1.0", "bootstrap.level"),
    ("threads=0", "threads"),
    ("seed=-1", "seed"),
    ("data.num_workers=-1", "data.num_workers"),
    ("data.calib_videos=-1", "data.calib_videos"),
])
def test_a_value_outside_its_range_stops_every_task_before_any_work(tmp_path, override, key):
    for err in refusals_of_every_task(tmp_path, ["threshold=single", override]).values():
        assert err.key == key, str(err)


def test_input_size_and_image_size_must_agree_before_any_data_is_read(tmp_path):
    cfg = compose_cfg(["model=tiny_ae", "data.image_size=48", f"data.root={tmp_path / 'missing'}",
                       f"run_dir={tmp_path / 'run'}"])
    with pytest.raises(AnomalyzooError) as err:
        run(cfg)
    text = str(err.value)
    assert err.value.key == "data.image_size" and "model.input_size=32" in text
    assert "data.image_size=48" in text and "\n" not in text
    assert not (tmp_path / "run").exists()
    # the shipped default follows the model: every model's size is accepted
    ranges.check_ranges(compose_cfg(["model=tiny_ae"]))
    ranges.check_ranges(compose_cfg(["model=resae", "model.input_size=96"]))


def test_the_score_unit_is_the_scores_module_s():
    from anomalyzoo.scores import GREY

    assert ranges.GREY_LEVELS == GREY  # ranges.py imports no torch, so it keeps its own copy


def test_docs_show_the_generated_ranges_table():
    text = (ROOT / "docs" / "reliability.md").read_text()
    section = text.split("## Ranges and silent wrong answers", 1)[1].split("\n## ", 1)[0]
    begin, end = "<!-- ranges:begin -->\n", "\n<!-- ranges:end -->"
    assert begin in section and end in section, "markers missing under the Ranges heading"
    shown = section.split(begin, 1)[1].split(end, 1)[0]
    assert shown == ranges.markdown_table(), (
        "docs/reliability.md's ranges table differs from anomalyzoo/ranges.py; paste "
        "python -c 'from anomalyzoo.ranges import markdown_table; print(markdown_table())'")


def test_every_numeric_option_is_ranged_or_exempt(every_config):
    seen: set[str] = set()
    uncovered = set()
    for overrides, composed in every_config:
        cfg = OmegaConf.to_container(composed, resolve=False)
        for key, value in config_leaves(cfg):
            seen.add(key)
            if number_like(value) and ranges.covered(key) is None:
                uncovered.add(f"{key} ({overrides[0]})")
    for path in sorted((CONF / "hydra").rglob("*.yaml")):  # Hydra's own: hydra.launcher.*
        for key, value in config_leaves(OmegaConf.to_container(OmegaConf.load(path))):
            if number_like(value) and ranges.covered(f"hydra.launcher.{key}") is None:
                uncovered.add(f"hydra.launcher.{key} ({path.name})")
    assert not uncovered, (f"numeric settings with no range in anomalyzoo/ranges.py RANGES "
                           f"and no reason in EXEMPT: {sorted(uncovered)}")
    dead = [r.key for r in ranges.RANGES if not fnmatch.filter(seen, r.key)]
    assert not dead, f"ranges for keys no config has (a renamed option?): {dead}"


def test_a_stored_score_setting_outside_its_range_is_refused_when_built():
    # a run's config.yaml or an export.json reaches build_score without passing tasks.run
    for node, key in (({"name": "patch_max", "patch": 0}, "score.patch"),
                      ({"name": "detail_ratio", "eps": -1.0}, "score.eps")):
        with pytest.raises(AnomalyzooError) as err:
            build_score(OmegaConf.create(node))
        assert err.value.key == key
    assert build_score(OmegaConf.create({"name": "patch_max", "patch": 4})).keywords == {"patch": 4}


# ---------------------------------------------------------------- calibration size

@pytest.mark.parametrize("policy, need", [
    (SingleThreshold(), 3), (SingleThreshold(value=50.0), 0),
    (DualThreshold(), 7), (DualThreshold(low=0.5, high=60.0), 0), (DualThreshold(low=0.5), 3),
    (PercentileThreshold(), 3), (PercentileThreshold(low=1.0), 7),
    (AdaptiveBand(window=5, warmup=2), 7),
    (AdaptiveBand(window=5, warmup=2, low_percentile=None), 3),
    (F1OptimalThreshold(), 0),
], ids=lambda p: type(p).__name__ if not isinstance(p, int) else str(p))
def test_each_policy_states_the_calibration_size_it_needs(policy, need):
    assert policy.min_calibration_frames() == need
    if need:
        with pytest.raises(AnomalyzooError, match=f"has {need - 1} frames.*needs at least {need},"):
            policy.fit(np.linspace(1.0, 2.0, need - 1))
    if not policy.uses_labels:
        policy.fit(np.linspace(1.0, 2.0, max(need, 1)))  # the minimum itself is enough


def test_a_dual_band_on_two_calibration_frames_is_refused_with_the_minimum():
    with pytest.raises(AnomalyzooError) as err:
        DualThreshold().fit(np.array([40.0, 60.0]))
    assert "has 2 frames" in str(err.value) and "at least 7" in str(err.value)
    assert err.value.key == "data" and "\n" not in str(err.value)
    # the rule: n frames put at least 2 / (n + 1) of normal frames outside a two-sided band
    need = DualThreshold().min_calibration_frames()
    assert 2 / need > MAX_FLOOR_FPR >= 2 / (need + 1)
    rng = np.random.default_rng(0)

    def flagged(n: int) -> float:
        return float(np.mean([DualThreshold().fit(rng.normal(size=n)).predict(
            rng.normal(size=2000)).mean() for _ in range(100)]))

    assert flagged(need) >= 2 / (need + 1) - 0.02 and flagged(400) < WARN_FLOOR_FPR


def test_a_small_calibration_split_is_a_warning_in_metrics(tmp_path, caplog):
    with caplog.at_level(logging.WARNING):
        metrics = evaluate(_eval_cfg(), _store(np.r_[np.zeros(30), np.ones(10)], calib=10)
                           ).metrics  # threshold=single: refused below 3, warned below 19
    assert len(metrics["warnings"]) == 1 and "has 10 frames" in metrics["warnings"][0]
    assert "below 19" in caplog.text


def test_a_calibration_split_below_the_policy_s_minimum_stops_fit_before_training(
        tiny_saras, tmp_path, monkeypatch):
    import lightning as L

    def never(*args, **kwargs):
        raise AssertionError("trained on a calibration split the threshold refuses")

    monkeypatch.setattr(L.Trainer, "fit", never)
    run_dir = tmp_path / "run"
    # a 40-frame calibration clip at stride 8 is 5 frames; a dual band needs 7
    with pytest.raises(AnomalyzooError, match="has 5 frames; threshold=dual.*needs at least 7") as err:
        run(compose_cfg(["model=tiny_ae", "threshold=dual", f"data.root={tiny_saras}",
                         "data.stride=8", "data.calib_videos=1", f"data.cache_dir={tmp_path / 'cache'}",
                         f"run_dir={run_dir}", "trainer.max_epochs=1",
                         "trainer.enable_progress_bar=false"]))
    assert err.value.key == "data" and "\n" not in str(err.value)
    assert not (run_dir / "checkpoints").exists() and not (run_dir / "metrics.json").exists()
    # no config.yaml either: the mended command may be retried into the same run_dir
    assert not (run_dir / "config.yaml").exists()
    from anomalyzoo.runs.owner import claim_run_dir, owns_run_dir
    assert owns_run_dir(lambda cfg: claim_run_dir(run_dir, "fit"))(None) == run_dir


# ---------------------------------------------------------------- evaluation that cannot be computed

def _store(test_labels, calib=30) -> ErrorStore:
    rng = np.random.default_rng(0)
    labels = np.asarray(test_labels, dtype=np.int64)
    store = ErrorStore()
    for split, lab in (("calib", np.zeros(calib, np.int64)), ("test", labels)):
        n = len(lab)
        store.arrays.update({
            f"{split}/labels": lab, f"{split}/types": np.where(lab == 1, "smoke", "normal"),
            f"{split}/videos": np.array(["v1"] * (n // 2) + ["v2"] * (n - n // 2)),
            f"{split}/frames": np.arange(n, dtype=np.int64) * 2, f"{split}/fps": np.full(n, 25.0),
            f"{split}/rmse": rng.normal(50, 2, n) + 10 * lab})
    return store


def _eval_cfg():
    return compose_cfg(["threshold=single", "score=rmse", "bootstrap.resamples=0"])


def test_a_test_set_with_no_anomalous_frame_warns_and_records_it(tmp_path, caplog):
    with caplog.at_level(logging.WARNING):
        cfg = _eval_cfg()
        metrics = write_evaluation(evaluate(cfg, _store(np.zeros(40))), tmp_path,
                                   evaluation_title(cfg))
    assert metrics["auroc"] is None and metrics["aupr"] is None
    assert len(metrics["warnings"]) == 1 and "no anomalous frame" in metrics["warnings"][0]
    assert "no anomalous frame" in caplog.text
    on_disk = json.loads((tmp_path / "metrics.json").read_text())
    assert on_disk["warnings"] == metrics["warnings"]
    # a test set with both classes warns of nothing
    assert evaluate(_eval_cfg(), _store(np.r_[np.zeros(30), np.ones(10)])).metrics["warnings"] == []


def test_a_test_set_with_no_normal_frame_reports_aupr_as_na_and_warns(tmp_path, caplog):
    with caplog.at_level(logging.WARNING):
        metrics = evaluate(_eval_cfg(), _store(np.ones(40))).metrics
    assert metrics["auroc"] is None
    assert metrics["aupr"] is None  # was a "perfect" 1.0: every threshold is precise
    assert any("no normal frame" in w for w in metrics["warnings"])
    assert "no normal frame" in caplog.text
    assert summary_line(metrics).endswith("warnings=1 (metrics.json)")


def test_an_empty_test_set_is_an_error(tmp_path):
    with pytest.raises(AnomalyzooError, match="no frame left to evaluate"):
        evaluate(_eval_cfg(), _store(np.zeros(0)))


def test_a_header_only_anomalies_csv_warns_naming_the_file(tmp_path, caplog):
    path = tmp_path / "anomalies.csv"
    path.write_text("video,start_frame,end_frame,type\n\n")
    with caplog.at_level(logging.WARNING):
        assert read_anomalies(path) == []
    assert str(path) in caplog.text and "no span" in caplog.text


def test_a_span_shorter_than_the_stride_warns_naming_its_file_and_line(tmp_path, caplog):
    csv = tmp_path / "anomalies.csv"
    kept = np.arange(0, 40, 4)
    spans = [AnomalySpan("v", 5, 6, "smoke", csv, 2), AnomalySpan("v", 8, 9, "bleeding", csv, 3)]
    with caplog.at_level(logging.WARNING):
        labels, _ = label_frames(spans, "v", kept)
    assert labels.sum() == 1  # frame 8 is kept, 5-6 fall between 4 and 8
    assert f"{csv}:2" in caplog.text and "every 4-th" in caplog.text
    assert f"{csv}:3" not in caplog.text


def test_spans_lost_to_the_stride_are_named_when_the_data_is_loaded(tmp_path, caplog):
    root = write_saras(tmp_path / "saras", {"clip_0": 8, "clip_1": 8}, {"test_1": 12},
                       [("test_1", 3, 3, "smoke")])  # one odd frame: stride 2 keeps none
    cfg = compose_cfg(["data=saras", f"data.root={root}", "data.stride=2", "data.calib_videos=1",
                       "model.input_size=16", f"data.cache_dir={tmp_path / 'cache'}"])
    with caplog.at_level(logging.WARNING):
        splits = build_splits(cfg.data)
    assert splits["test"].labels.sum() == 0
    assert f"{root / 'anomalies.csv'}:2" in caplog.text and "smoke span 3-3" in caplog.text


# ---------------------------------------------------------------- damaged errors.npz

def _valid_arrays() -> dict:
    return dict(_store(np.r_[np.zeros(6), np.ones(4)], calib=10).arrays)


@pytest.mark.parametrize("damage, named", [
    (lambda a: a.pop("test/labels"), "'test/labels' is missing"),
    (lambda a: a.pop("calib/frames"), "'calib/frames' is missing"),
    (lambda a: a.update({"test/rmse": a["test/rmse"][:-1]}), "'test/rmse' has shape (9,)"),
    (lambda a: a.update({"calib/videos": a["calib/videos"][:3]}), "'calib/videos' has shape"),
    (lambda a: a["test/rmse"].__setitem__(2, np.nan), "'test/rmse' holds a non-finite error"),
    (lambda a: a.update({"test/rmse": a["test/rmse"].astype(str)}), "'test/rmse' has dtype"),
    (lambda a: a.update({"test/labels": a["test/labels"].astype(float)}), "'test/labels' has dtype"),
    (lambda a: a.update({"test/labels": a["test/labels"] * 2}), "labels other than 0 and 1"),
    (lambda a: [a.pop(k) for k in list(a) if k == "calib/rmse"], "split 'calib' holds no errors"),
    # a percentile of no calibration frames was an IndexError in evaluate
    (lambda a: a.update({k: v[:0] for k, v in a.items() if k.startswith("calib/")}),
     "split 'calib' has no frames"),
])
def test_a_damaged_errors_npz_is_one_line_naming_the_array(tmp_path, damage, named):
    arrays = _valid_arrays()
    ErrorStore(arrays).save(tmp_path)
    assert ErrorStore.load(tmp_path).has("test", "rmse")  # the undamaged file loads
    damage(arrays)
    ErrorStore(arrays).save(tmp_path)
    with pytest.raises(AnomalyzooError) as err:
        ErrorStore.load(tmp_path)
    assert named in str(err.value) and "errors.npz" in str(err.value)
    assert "\n" not in str(err.value)


# ---------------------------------------------------------------- one line, exit 2

@pytest.mark.parametrize("argv, key, shown", [
    (["model=nope"], "model", "available: best, colorhist"),
    (["trainer.max_epoch=3"], "trainer.max_epoch", "did you mean 'trainer.max_epochs'"),
    (["data.strid=2"], "data.strid", "did you mean 'data.stride'"),
    (["hydra/launcher=nope"], "hydra/launcher", "available: basic"),
    (["-m", "model=resae,nope"], "model", "no option 'nope'"),
    (["-m", "seed=0,1", "data.strid=2"], "data.strid", "did you mean 'data.stride'"),
    (["data.stride=[1"], None, "cannot parse the override 'data.stride=[1'"),
    (["model=resae,vae"], None, "Ambiguous value"),
])
def test_a_composition_error_is_one_line_naming_the_key(argv, key, shown):
    with pytest.raises(AnomalyzooError) as err:
        check_command_line(argv)
    assert err.value.key == key and shown in str(err.value) and "\n" not in str(err.value)


def test_valid_command_lines_and_hydra_flags_pass_the_check():
    for argv in (["model=resae", "data.stride=3"], ["-m", "model=resae,vae", "seed=0,1"],
                 ["--help"], ["--cfg", "job", "model=vae"], ["-m", "experiment=zoo"],
                 ["hydra/launcher=local", "-m", "seed=range(0,2)"]):
        check_command_line(argv)


def test_the_cli_prints_one_line_and_exits_2_for_a_hydra_mistake(tmp_path, monkeypatch, capsys):
    # the entry point in this process (a subprocess's own stderr is checked by test_fit_guards'
    # one-line refusals)
    monkeypatch.delenv("HYDRA_FULL_ERROR", raising=False)
    with pytest.raises(SystemExit) as exit_:
        anomalyzoo_in_process(monkeypatch, tmp_path, "model=nope")
    assert exit_.value.code == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: key 'model': no option 'nope'")
    assert "resae" in lines[0] and "tiny_ae" in lines[0]  # plugin models are choices too


@pytest.mark.parametrize("override, key", [
    pytest.param("trainer.accelerator=gpu", "trainer.accelerator",
                 marks=pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has a GPU")),
    ("trainer.accelerator=banana", "trainer.accelerator"),
    ("trainer.precision=banana", "trainer.precision"),
    pytest.param("trainer.precision=16-mixed", "trainer.precision",
                 marks=pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has a GPU")),
    ("score.patch=0", "score.patch"),
    ("model.optim.lr=fast", "model.optim.lr"),
    ("model.optim.lr=-1", "model.optim.lr"),
])
def test_trainer_and_model_mistakes_are_one_line_before_any_data_is_read(tmp_path, override, key):
    extra = ["score=patch_max"] if override.startswith("score.") else []
    cfg = compose_cfg(["model=tiny_ae", f"data.root={tmp_path / 'missing'}",
                       f"run_dir={tmp_path / 'run'}", *extra, override])
    with pytest.raises(AnomalyzooError) as err:
        run(cfg)
    assert err.value.key == key and "\n" not in str(err.value)
    assert not (tmp_path / "run").exists()


def test_lightning_precision_aliases_are_accepted():
    from anomalyzoo.hardware import resolve_precision

    assert resolve_precision("32", "cpu") == "32-true"
    assert resolve_precision("bf16", "cpu") == "bf16-mixed"
