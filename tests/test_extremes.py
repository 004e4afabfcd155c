"""Every number at its extremes (issue 36, Deliver 2): 0, -1 and a huge value in every numeric
setting of every composed config and in every ranged key.

Each value is either refused in one line by the checks that run before any work (the range
table, the machine check, the threshold's and the network's builders, on the meta device), or
accepted; an accepted value is then shown harmless where that is cheap: its network builds
and fits the machine, its score stays finite on flat and textured frames, its threshold fits
and predicts, its thread and worker counts stay within the cores. The table is the composed
configs themselves, not a list of keys known to have failed.
"""
from __future__ import annotations

import fnmatch
import functools
from collections import Counter

import numpy as np
import pytest
import torch
from conftest import (compose_cfg, config_leaves, every_choice, number_like,
                      refusals_of_every_task)
from omegaconf import OmegaConf

from anomalyzoo import ranges
from anomalyzoo.engine import memory_check
from anomalyzoo.engine.datamodule import FrameDataModule, capped_workers
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.hardware import cores
from anomalyzoo.models.zoo import build_network
from anomalyzoo.scores import build_score
from anomalyzoo.thresholds import build_threshold

HUGE = (10 ** 12, 1e300)
EXTREMES = (0, -1, *HUGE)


def _settings(cfg, default: dict | None) -> list[str]:
    """The keys to try in one composed config: those of the group it chose (or, for the
    default config, every key) and those the choice changed, numeric-like or ranged."""
    plain = OmegaConf.to_container(cfg, resolve=False)
    keys = []
    for key, value in config_leaves(plain):
        if not (number_like(value) or ranges.covered(key) == "range"):
            continue
        if default is not None and default.get(key, object()) == value:
            continue  # another option's config holds it at the same value: tried there
        keys.append(key)
    return keys


@pytest.fixture(scope="module")
def table():
    """(overrides, composed config, its keys): the default config with every key, then one
    per option of every group with the keys that option sets."""
    base = compose_cfg([])
    default = dict(config_leaves(OmegaConf.to_container(base, resolve=False)))
    rows = [([], base, _settings(base, None))]
    for overrides in every_choice():
        cfg = compose_cfg(overrides)
        rows.append((overrides, cfg, _settings(cfg, default)))
    return rows


@pytest.fixture
def cached_network_size(monkeypatch):
    """memory_check's meta build, memoised by the model config: the same model is built once
    for the hundreds of cases that change another key (the result is the same)."""
    real = memory_check.network_size

    @functools.lru_cache(maxsize=None)
    def by_text(text: str):
        return real(OmegaConf.create(text))

    monkeypatch.setattr(memory_check, "network_size",
                        lambda model_cfg: by_text(OmegaConf.to_yaml(model_cfg, resolve=True)))


def _set(cfg, key: str, value):
    current = OmegaConf.select(cfg, key, throw_on_resolution_failure=False)
    if isinstance(current, (list, tuple)) or OmegaConf.is_list(current):
        value = [value] * max(1, len(current))  # a list of numbers: each set to the extreme
    OmegaConf.update(cfg, key, value, merge=False)


def _checks_before_work(cfg) -> None:
    """What every task runs before any work (engine/tasks.run and fit's own check)."""
    ranges.check_ranges(cfg)
    memory_check.check_machine(cfg)
    build_threshold(cfg.threshold)


def _names(err: AnomalyzooError, key: str) -> bool:
    """The refusal names the key set, or a key of a rule it broke whose message shows it."""
    return err.key is not None and (err.key == key or f"{key}=" in str(err))


def _harmless(cfg, key: str) -> None:
    """What can be shown cheaply of a value every check accepted."""
    group = key.split(".")[0]
    if group == "model" and str(cfg.task) == "fit" and cfg.model.name not in \
            memory_check.BUILT_FROM_RUNS:
        # the meta build itself, which the check gives up on (and lets pass) for an exception
        # other than ours: here any exception escaped the checks (test_the_weights_estimate_...
        # holds network_size to the real network)
        _, held = memory_check.network_size(cfg.model)
        assert held <= memory_check.machine_memory(), f"{key}: {held} bytes accepted"
    if group == "score":
        fn = build_score(cfg.score)
        rng = torch.Generator().manual_seed(0)
        textured = torch.rand(2, 3, 16, 16, generator=rng)
        for recon, target in ((textured, textured.flip(0)), (torch.zeros_like(textured),) * 2):
            assert torch.isfinite(fn(recon, target)).all(), f"{key}: non-finite score"
    if group == "threshold":
        policy = build_threshold(cfg.threshold)
        if not policy.uses_labels:
            errors = np.linspace(1.0, 2.0, 200)
            try:
                policy.fit(errors)
            except AnomalyzooError as err:  # a calibration the policy cannot use: one line
                assert "\n" not in str(err)
            else:
                assert len(policy.predict(errors)) == len(errors)
    if key == "threads":
        assert cfg.threads is None or 1 <= cfg.threads <= cores()
    if key == "data.num_workers":
        assert 0 <= capped_workers(int(cfg.data.num_workers)) <= cores()
    if key == "bootstrap.resamples":
        from anomalyzoo.report.bootstrap import Bootstrap

        counts = Bootstrap.from_cfg(cfg.bootstrap).counts(3)
        assert counts.shape == (cfg.bootstrap.resamples, 3)


def test_every_setting_at_an_extreme_is_one_line_or_harmless(table, cached_network_size):
    outcomes: Counter = Counter()
    tried = set()
    for overrides, cfg, keys in table:
        plain = dict(config_leaves(OmegaConf.to_container(cfg, resolve=False)))
        for key in keys:
            if ranges.covered(key) == "exempt":
                continue  # a path, the generator's own parameters, Hydra's: EXEMPT says why
            tried.add(key)
            for value in EXTREMES:
                _set(cfg, key, value)
                case = f"{' '.join(overrides) or 'defaults'} {key}={value!r}"
                try:
                    _checks_before_work(cfg)
                except AnomalyzooError as err:
                    assert "\n" not in str(err), case
                    assert _names(err, key), f"{case}: the refusal names another key: {err}"
                    outcomes["refused"] += 1
                else:
                    _harmless(cfg, key)
                    outcomes["accepted"] += 1
                finally:  # check_machine may cap threads: undo that too
                    for k in (key, "threads"):
                        OmegaConf.update(cfg, k, plain[k], merge=False)
    assert outcomes["refused"] and outcomes["accepted"], outcomes
    untried = [r.key for r in ranges.RANGES if not fnmatch.filter(tried, r.key)]
    assert not untried, f"ranged keys no composed config let the table try: {untried}"


@pytest.mark.parametrize("overrides, key, estimate", [
    (["model=memae", "model.memory.slots=1000000", "model.encoder.latent_channels=4096"], None,
     "weights, their gradients"),
    (["model.batch_size=100000000"], "model.batch_size", "one batch"),
    (["stream.batch_size=100000000"], "stream.batch_size", "one batch and its queue"),
    (["model=patchcore", "model.backbone=efficientnet_lite0_random",
      "model.coreset_size=1000000000"], "model.coreset_size", "fitted statistics"),
])
def test_a_size_beyond_the_machine_is_refused_with_its_estimate(overrides, key, estimate):
    cfg = compose_cfg(overrides)
    ranges.check_ranges(cfg)  # inside every range: only the machine is too small
    if key is None and memory_check.network_size(cfg.model)[1] * memory_check.TRAINED_COPIES \
            <= memory_check.machine_memory():
        pytest.skip("this machine holds a million slots of 4096 channels, trained")
    with pytest.raises(AnomalyzooError) as err:
        memory_check.check_machine(cfg)
    text = str(err.value)
    have = memory_check.gib(memory_check.machine_memory())
    assert estimate in text and f"this machine has {have}" in text and "\n" not in text
    need = float(text.split("would need ~", 1)[1].split(" GiB", 1)[0].replace(",", ""))
    assert need * 2 ** 30 > memory_check.machine_memory()
    if key is not None:
        assert err.value.key == key and f"{key}=" in text
    else:  # the network: the key named is one whose reduction shrinks it most
        assert err.value.key in ("model.memory.slots", "model.encoder.latent_channels")
    # the same sizes at the shipped value pass
    memory_check.check_machine(compose_cfg([o for o in overrides if o.startswith("model=")
                                            or "backbone" in o]))


def test_the_weights_estimate_is_the_built_network_s():
    cfg = compose_cfg(["model=resae"])
    params, held = memory_check.network_size(cfg.model)
    real = build_network(cfg.model)
    assert params == sum(p.numel() for p in real.parameters())
    assert held == sum(t.numel() * t.element_size()
                       for t in [*real.parameters(), *real.buffers()])


def test_threads_above_the_cores_are_capped_with_a_warning(caplog):
    cfg = compose_cfg(["threads=100000"])
    with caplog.at_level("WARNING"):
        memory_check.check_machine(cfg)
    assert cfg.threads == cores() and "threads=100000" in caplog.text
    cfg = compose_cfg(["threads=1"])
    memory_check.check_machine(cfg)
    assert cfg.threads == 1


def test_num_workers_above_the_cores_are_capped_with_a_warning(caplog):
    with caplog.at_level("WARNING"):
        assert capped_workers(1000) == cores()
    assert "data.num_workers=1000" in caplog.text
    assert capped_workers(0) == 0 and capped_workers(cores()) == cores()
    # the data module, whose loaders start the workers, keeps the capped count
    assert FrameDataModule({}, batch_size=1, num_workers=1000).num_workers == cores()


@pytest.mark.parametrize("override, key", [
    ("stream.batch_size=100000000", "stream.batch_size"),
    ("model.batch_size=100000000", "model.batch_size"),
])
def test_a_size_beyond_the_machine_stops_every_task_before_any_work(tmp_path, override, key):
    for task, err in refusals_of_every_task(tmp_path, [override]).items():
        assert err.key == key and "would need" in str(err), (task, str(err))
