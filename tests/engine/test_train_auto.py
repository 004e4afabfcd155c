"""Training's precision=auto measures (engine/train_auto.py): the candidates each CPU kind
probes, the choice on fake timings, the loss-curve check, the cache per load bucket, what
metrics.json records, and a resume keeping its run's choice."""
import json
import subprocess
import sys

import pytest
import torch

from anomalyzoo.engine import train_auto
# imported before conftest's quiet_load_bucket replaces it for every other test
from anomalyzoo.engine.train_auto import busy_cores_elsewhere, candidates, choose, choose_training
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.hardware import NATIVE_BF16_ENV
from conftest import compose_cfg, rank_bf16_first, train_tiny


def row(precision, fps, eligible=True, channels_last=True, threads=2):
    return {"precision": precision, "channels_last": channels_last, "threads": threads,
            "fps": fps, "eligible": eligible, "why": "" if eligible else "diverged"}


def test_each_cpu_kind_probes_its_own_candidates():
    both = candidates("auto", "auto", 2, 0, native_bf16=True)
    assert {(p, cl) for p, cl, _ in both} == {("32-true", False), ("32-true", True),
                                             ("bf16-mixed", False), ("bf16-mixed", True)}
    assert {t for *_, t in both} == {2}  # quiet: all threads only
    # without native bf16, bf16 is never probed (emulated: over 100x slower)
    assert {p for p, *_ in candidates("auto", "auto", 2, 0, native_bf16=False)} == {"32-true"}
    # other processes keep a core busy: one thread fewer is a candidate too
    assert {t for *_, t in candidates("auto", True, 2, 1, native_bf16=True)} == {2, 1}
    assert {t for *_, t in candidates("auto", True, 1, 2, native_bf16=True)} == {1}
    # a fixed setting is kept; a fixed bf16 stays bf16 even where it is emulated
    assert candidates("bf16-mixed", False, 2, 0, native_bf16=False) == [("bf16-mixed", False, 2)]


def test_the_fastest_eligible_wins_and_fp32_takes_a_draw():
    rows = {"a": row("bf16-mixed", 300), "b": row("32-true", 200), "c": row("bf16-mixed", 900, False)}
    assert choose(rows)[0] == "a"  # c diverged: never chosen, however fast
    label, why = choose({"a": row("bf16-mixed", 300), "b": row("32-true", 290)})
    assert label == "b" and "within 5 %" in why  # within the probe's noise: the exact one


@pytest.fixture
def pinned_load(monkeypatch):
    """The load bucket as the test says, whatever else runs on the machine."""
    def pin(cores_busy: float):
        monkeypatch.setattr(train_auto, "busy_cores_elsewhere", lambda seconds=0.0: cores_busy)
    return pin


def _frames(n=8, size=32):
    return [{"image": torch.rand(3, size, size)} for _ in range(n)]


def test_a_probe_is_cached_per_load_bucket_and_refuses_a_diverging_loss(tmp_path, monkeypatch,
                                                                        pinned_load):
    monkeypatch.setenv("ANOMALYZOO_CACHE", str(tmp_path))
    monkeypatch.setenv(NATIVE_BF16_ENV, "0")  # fp32 NCHW and channels-last: quick on any CPU
    cfg = compose_cfg(["model=tiny_ae", "model.batch_size=8", "threads=null"])
    pinned_load(0.0)
    torch_threads = torch.get_num_threads()
    choice, record = choose_training(cfg, _frames(), rule_precision="32-true", seed=0, on_cpu=True)
    assert record["how"] == "probed" and choice.precision == "32-true"
    assert set(record["candidates"]) == {f"32-true, {torch_threads} thread{'s' * (torch_threads > 1)}",
                                         f"32-true channels-last, {torch_threads} thread{'s' * (torch_threads > 1)}"}
    for r in record["candidates"].values():
        assert r["fps"] > 0 and len(r["losses"]) == train_auto.WARMUP + train_auto.STEPS
        assert r["divergence"] < 1e-3  # two fp32 layouts: the same maths in another order
    again, record2 = choose_training(cfg, _frames(), rule_precision="32-true", seed=0, on_cpu=True)
    assert record2["how"] == "cached" and again.label() == choice.label()
    pinned_load(1.2)  # another bucket: measured again, under its own key
    _, record3 = choose_training(cfg, _frames(), rule_precision="32-true", seed=0, on_cpu=True)
    assert record3["how"] == "probed" and record3["key"] != record["key"]
    assert len(json.loads((tmp_path / train_auto.CACHE_FILE).read_text())) == 2
    # no tolerance at all: only the reference curve itself passes
    monkeypatch.setattr(train_auto, "DIVERGENCE_TOL", -1.0)
    pinned_load(2.0)
    with pytest.raises(AnomalyzooError, match="no training configuration.*differs from fp32's"):
        choose_training(cfg, _frames(), rule_precision="32-true", seed=0, on_cpu=True)


def test_the_probe_leaves_the_run_rng_and_threads_as_they_were(tmp_path, monkeypatch, pinned_load):
    monkeypatch.setenv("ANOMALYZOO_CACHE", str(tmp_path))
    monkeypatch.setenv(NATIVE_BF16_ENV, "0")
    pinned_load(1.0)
    cfg = compose_cfg(["model=tiny_ae", "model.batch_size=8", "threads=null"])
    torch.manual_seed(123)
    expected = torch.rand(4)
    threads, frames = torch.get_num_threads(), _frames()
    torch.manual_seed(123)
    choose_training(cfg, frames, rule_precision="32-true", seed=0, on_cpu=True)
    assert torch.equal(torch.rand(4), expected) and torch.get_num_threads() == threads


def test_nothing_is_probed_where_nothing_is_auto_or_off_the_cpu(tmp_path, monkeypatch, pinned_load):
    monkeypatch.setenv("ANOMALYZOO_CACHE", str(tmp_path))
    pinned_load(0.0)
    fixed = compose_cfg(["model=tiny_ae", "trainer.precision=32-true", "fast.channels_last=false",
                         "threads=1"])
    choice, record = choose_training(fixed, _frames(), rule_precision="32-true", seed=0, on_cpu=True)
    assert (choice.precision, choice.channels_last, choice.threads, record["how"]) == \
        ("32-true", False, 1, "fixed")
    gpu = compose_cfg(["model=tiny_ae"])
    choice, record = choose_training(gpu, _frames(), rule_precision="bf16-mixed", seed=0, on_cpu=False)
    assert choice.precision == "bf16-mixed" and record["how"] == "fixed"
    assert not (tmp_path / train_auto.CACHE_FILE).exists()


def test_busy_cores_elsewhere_sees_a_busy_process():
    spin = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        import time
        time.sleep(0.3)  # started and spinning
        assert busy_cores_elsewhere(0.5) >= 0.3
    finally:
        spin.kill()
        spin.wait()


@pytest.mark.parametrize("native", ["0", "1"])
def test_a_fit_records_its_choice_and_a_resume_keeps_it(tiny_saras, tmp_path, monkeypatch,
                                                        pinned_load, native):
    """On both CPU kinds: the choice is in metrics.json params and training_choice; bf16 is
    a candidate only with native bf16; a resumed run trains as its first part chose."""
    monkeypatch.setenv(NATIVE_BF16_ENV, native)
    pinned_load(0.0)
    run = train_tiny(tiny_saras, tmp_path, "threads=null")
    metrics = json.loads((run / "metrics.json").read_text())
    params, record = metrics["params"], metrics["training_choice"]
    assert record["how"] in ("probed", "cached")  # an earlier tiny_ae fit may have probed
    chosen = record["candidates"][record["choice"]]
    assert (params["precision"], params["channels_last"], params["train_threads"]) == \
        (chosen["precision"], chosen["channels_last"], chosen["threads"])
    assert any(r["precision"] == "bf16-mixed" for r in record["candidates"].values()) == (native == "1")
    saved = json.loads((run / "training_choice.json").read_text())
    assert saved["precision"] == params["precision"]
    # the resume finds another bucket, yet keeps the first part's choice
    pinned_load(2.0)
    train_tiny(tiny_saras, tmp_path, "threads=null", "trainer.max_epochs=2", "resume=true")
    resumed = json.loads((run / "metrics.json").read_text())
    assert resumed["training_choice"]["how"] == "resumed"
    assert resumed["params"]["precision"] == params["precision"]
    assert resumed["params"]["channels_last"] == params["channels_last"]


@pytest.mark.parametrize("native", ["0", "1"])
def test_what_follows_the_choice_holds_on_either_cpu_kind(tiny_saras, tmp_path, monkeypatch,
                                                          pinned_load, native):
    """At tiny size fp32 usually wins the probe, so the probe is made to rank bf16 first: with
    native bf16 the fit then trains, tests and records bf16-mixed (the bf16 inference path);
    without it bf16 is never a candidate and the run stays fp32 on eager, whatever the timings."""
    monkeypatch.setenv(NATIVE_BF16_ENV, native)
    monkeypatch.setenv("ANOMALYZOO_CACHE", str(tmp_path / "probe_cache"))  # probed, not cached
    pinned_load(0.0)
    rank_bf16_first(monkeypatch)
    run = train_tiny(tiny_saras, tmp_path, "threads=null")
    metrics = json.loads((run / "metrics.json").read_text())
    params = metrics["params"]
    if native == "1":
        assert (params["precision"], params["infer_path"]) == ("bf16-mixed", "bf16")
    else:
        assert (params["precision"], params["infer_path"]) == ("32-true", "eager")
        assert all(r["precision"] == "32-true" for r in metrics["training_choice"]["candidates"].values())
    assert metrics["training_choice"]["how"] == "probed"
    assert json.loads((run / "training_choice.json").read_text())["precision"] == params["precision"]
