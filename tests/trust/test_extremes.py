"""Every number at its extremes (issue 36, Deliver 2): 0, -1 and a huge value in every numeric
setting of every composed config and in every ranged key.

Each value is either refused in one line by the checks that run before any work (the range
table, the machine check, the threshold's and the network's builders, on the meta device, and
for a fit the Trainer's own checks), or accepted inside its range; an accepted value is then
shown harmless where that is cheap: its network builds on the meta device, its score and loss
stay finite, its threshold fits and predicts, the stream's smoothing and events step through
errors, its reader's queue is bounded but not preallocated, thread and worker counts stay
within the cores, seeds within Lightning's. What no cheap step shows is listed in NOT_SHOWN,
with why, and harm the checks still let through in KNOWN_HARM. The table is the composed
configs themselves and the +trainer.* keys with ranges, not a list of keys known to have
failed.
"""
from __future__ import annotations

import copy
import fnmatch
import functools
import tracemalloc
from collections import Counter

import numpy as np
import pytest
import torch
from conftest import (compose_cfg, config_leaves, number_like, refusals_of_every_task,
                      scene_images, write_with_pyav)
from lightning.fabric.utilities.seed import max_seed_value, min_seed_value
from omegaconf import OmegaConf, open_dict

from anomalyzoo import ranges
from anomalyzoo.data.frameset import FrameSet
from anomalyzoo.data.preprocess import checked_version
from anomalyzoo.engine import build, memory_check
from anomalyzoo.engine.build import TRAINER_RANGES
from anomalyzoo.engine.datamodule import FrameDataModule, capped_workers
from anomalyzoo.engine.fit import _check_training_config
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.hardware import FLOAT32, cores
from anomalyzoo.losses import build_loss
from anomalyzoo.models.zoo import build_network
from anomalyzoo.report.bootstrap import CI_METRICS, FPR_LEVELS, Bootstrap, fpr_key, intervals
from anomalyzoo.scores import build_score
from anomalyzoo.stream.source import End
from anomalyzoo.stream.sources import MultiSource
from anomalyzoo.stream.task import _batch_size, _budget, _detectors
from anomalyzoo.decision.thresholds import build_threshold
from anomalyzoo.ranges import RUN_MODEL_TASKS
from anomalyzoo.tasks import run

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


# the Trainer keys a user adds with +trainer.*, absent from every composed config
ADDED = "+trainer.*"


@pytest.fixture(scope="module")
def table(every_config):
    """(overrides, composed config, its keys): the default config with every key, then one
    per option of every group with the keys that option sets (a copy of conftest's
    every_config: the test sets values in place), then the default config with the
    +trainer.* keys build.TRAINER_RANGES holds."""
    base = compose_cfg([])
    default = dict(config_leaves(OmegaConf.to_container(base, resolve=False)))
    rows = [([], base, _settings(base, None))]
    for overrides, composed in every_config:
        cfg = copy.deepcopy(composed)
        rows.append((overrides, cfg, _settings(cfg, default)))
    rows.append(([ADDED], compose_cfg([]), [r.key for r in TRAINER_RANGES]))
    return rows


@pytest.fixture
def cached_checks(monkeypatch):
    """memory_check's meta build and build.check_trainer, memoised by the config they read:
    the same model (or Trainer) is built once for the hundreds of cases that change another
    key (the result is the same; a refusal is raised again)."""
    real_size, real_trainer = memory_check.network_size, build.check_trainer

    @functools.lru_cache(maxsize=None)
    def size_by_text(text: str):
        return real_size(OmegaConf.create(text))

    @functools.lru_cache(maxsize=None)
    def trainer_by_text(text: str):
        try:
            return real_trainer(OmegaConf.create({"trainer": OmegaConf.create(text)})), None
        except AnomalyzooError as err:
            return None, err

    def check_trainer(cfg):
        why, err = trainer_by_text(OmegaConf.to_yaml(cfg.trainer, resolve=True))
        if err is not None:
            raise err
        return why

    monkeypatch.setattr(memory_check, "network_size",
                        lambda model_cfg: size_by_text(OmegaConf.to_yaml(model_cfg, resolve=True)))
    monkeypatch.setattr(build, "check_trainer", check_trainer)


_ABSENT = object()


def _set(cfg, key: str, value):
    current = OmegaConf.select(cfg, key, throw_on_resolution_failure=False)
    if isinstance(current, (list, tuple)) or OmegaConf.is_list(current):
        value = [value] * max(1, len(current))  # a list of numbers: each set to the extreme
    OmegaConf.update(cfg, key, value, merge=False, force_add=True)  # force: a +trainer.* key


def _restore(cfg, key: str, value) -> None:
    if value is not _ABSENT:
        OmegaConf.update(cfg, key, value, merge=False)
        return
    parent, _, leaf = key.rpartition(".")
    with open_dict(cfg):  # a key the table added (+trainer.*): gone again
        del OmegaConf.select(cfg, parent)[leaf]


def _checks_before_work(cfg) -> None:
    """What a task runs before any work: the dispatcher's (anomalyzoo/tasks.run) range and
    machine checks (the rules tied to model.* left to the run's own model on a task that loads
    one), the threshold's builder, and for task=fit its own check after run's (engine/fit.fit
    calls _check_training_config: the ranges again, the threshold, infer.path and the Trainer)."""
    ranges.check_ranges(cfg, own_model=str(cfg.task) not in RUN_MODEL_TASKS)
    memory_check.check_machine(cfg)
    build_threshold(cfg.threshold)
    if str(cfg.task) == "fit":
        _check_training_config(cfg)


def _names(err: AnomalyzooError, key: str) -> bool:
    """The refusal names the key set, or a key of a rule it broke whose message shows it."""
    return err.key is not None and (err.key == key or f"{key}=" in str(err))


# Accepted values that no cheap step can show harmless, each with why: the test fails for an
# accepted key that is neither shown (_harmless) nor here, and for an entry here that no case
# needs, so neither side grows unseen.
NOT_SHOWN = {
    "model.epochs": "a fit's length is what was asked; only a fit shows it (Ctrl-C, resume)",
    "trainer.max_epochs": "model.epochs by interpolation: a fit's length",
    "trainer.log_every_n_steps": "how often a fit logs; only a fit shows it",
    "trainer.num_nodes": "a fit waits for that many nodes to join its DDP rendezvous; no "
                         "single-machine test can show it",
    "trainer.num_sanity_val_steps": "validation batches before the fit; only a fit shows it",
    "trainer.accumulate_grad_batches": "Lightning steps at each epoch's end too; only a fit "
                                       "shows it",
    "trainer.check_val_every_n_epoch": "how often a fit validates; only a fit shows it",
    "trainer.val_check_interval": "an int above the training batches is Lightning's ValueError "
                                  "in the fit, after the data is read: the count is not known "
                                  "before",
    "trainer.gradient_clip_val": "clipping during a fit; only a fit shows it",
    "data.calib_videos": "a split of decoded videos: the data tests split a tiny dataset",
    "data.split_fractions.*": "a split of decoded videos: the data tests split a tiny dataset",
    "stream.dashboard_port": "binding a port is the dashboard's test, not a cheap step",
}


# Accepted values whose show fails: harm the checks let through, for a fix outside this test
# (ranges.py). The test expects the harm, so the entry goes when a fix refuses the value.
KNOWN_HARM: dict[tuple[str, float], str] = {}


def _pattern(table: dict, key: str) -> str | None:
    return next((p for p in table if fnmatch.fnmatchcase(key, p)), None)


def _harm(key: str, value) -> tuple | None:
    return next((k for k in KNOWN_HARM if fnmatch.fnmatchcase(key, k[0]) and value == k[1]),
                None)


@pytest.fixture(scope="module")
def tiny_video(tmp_path_factory):
    return write_with_pyav(tmp_path_factory.mktemp("extremes") / "clip.mp4",
                           scene_images("saras", 4), (32, 32))


def _show_model(cfg, key, video) -> bool:
    if str(cfg.task) != "fit" or cfg.model.name in memory_check.BUILT_FROM_RUNS \
            or key in memory_check.NOT_NETWORK:
        return False
    # the meta build itself, which the check gives up on (and lets pass) for an exception
    # other than ours: here such an exception fails the test (test_the_weights_estimate_...
    # holds network_size to the real network; its size within the machine is the check's)
    memory_check.network_size(cfg.model)
    return True


def _show_score(cfg, key, video) -> bool:
    fn = build_score(cfg.score)
    rng = torch.Generator().manual_seed(0)
    textured = torch.rand(2, 3, 16, 16, generator=rng)
    for recon, target in ((textured, textured.flip(0)), (torch.zeros_like(textured),) * 2):
        assert torch.isfinite(fn(recon, target)).all(), f"{key}: non-finite score"
    return True


def _fitted(threshold_cfg, key):
    """The policy of ``threshold_cfg`` fitted on calibration errors, or None for one that
    needs labels or refuses them in one line."""
    policy = build_threshold(threshold_cfg)
    if policy.uses_labels:
        return None
    errors = np.linspace(1.0, 2.0, 200)
    try:
        policy.fit(errors)
    except AnomalyzooError as err:  # a calibration the policy cannot use: one line
        assert "\n" not in str(err), key
        return None
    assert len(policy.predict(errors)) == len(errors)
    return policy


def _show_threshold(cfg, key, video) -> bool:
    _fitted(cfg.threshold, key)
    return True


def _show_loss(cfg, key, video) -> bool:
    rng = torch.Generator().manual_seed(0)
    recon, target = torch.rand(2, 3, 16, 16, generator=rng), torch.rand(2, 3, 16, 16, generator=rng)
    assert torch.isfinite(build_loss(cfg.loss)(recon, target)).all(), f"{key}: non-finite loss"
    return True


def _show_stream(cfg, key, video) -> bool:
    sc = cfg.stream
    if key in ("stream.alpha", "stream.window", "stream.open_frames", "stream.close_frames"):
        # the stream's own wiring of smoother and events (per source and joint), stepped over
        # normal then anomalous errors
        policy = _fitted(cfg.threshold, key)
        assert policy is not None, "the default threshold fits on unlabelled errors"
        for sources, mode in ((1, "per_source"), (2, "joint")):
            detectors, joint = _detectors(sc, policy, sources, False, mode, lambda: {0, 1})
            for det in detectors:
                for i, error in enumerate([1.5] * 20 + [50.0] * 20):
                    step = det.step(i, i / 25, error)
                    assert np.isfinite(step.smoothed) and step.label in (0, 1), key
                det.finish()
                assert det.events <= 40
        return True
    if key == "stream.batch_size":
        assert all(_batch_size(sc.batch_size, mode) >= 1 for mode in ("offline", "realtime"))
        return True
    if key == "stream.latency_budget_ms":
        assert _budget(sc.latency_budget_ms) > 0
        return True
    if key in ("stream.queue_size", "stream.pace_fps"):
        # the queue is bounded, not preallocated: a reader of this queue size and pace holds
        # no more than its frames, which it reads and batches to the end
        tracemalloc.start()
        try:
            reader = MultiSource([str(video)], 32, realtime=key == "stream.pace_fps",
                                 queue_size=sc.queue_size, pace_fps=sc.pace_fps)
            _, peak = tracemalloc.get_traced_memory()
        finally:
            tracemalloc.stop()
        assert peak < 2 ** 20, f"{key}: {peak} bytes to open a reader"
        assert reader.queue.maxsize == int(sc.queue_size) + 1
        reader.start()
        try:
            items = list(reader.batches(4))
        finally:
            reader.stop()
        assert isinstance(items[-1], End) and items[-1].error is None, items[-1]
        assert 1 <= sum(len(b) for b in items[:-1]) <= 4
        return True
    return False


def _show_data(cfg, key, video) -> bool:
    if key == "data.num_workers":
        assert 0 <= capped_workers(int(cfg.data.num_workers)) <= cores()
        dm = FrameDataModule({}, batch_size=1, num_workers=int(cfg.data.num_workers))
        assert dm.num_workers <= cores()
        return True
    if key == "data.preprocess_version":
        assert checked_version(cfg.data.preprocess_version) == cfg.data.preprocess_version
        return True
    if key == "data.seed":
        return _show_seed(cfg.data.seed)
    if key == "data.image_size":  # model.input_size by interpolation, held equal by a rule
        return _show_model(cfg, "model.input_size", video)
    return False


def _show_seed(seed) -> bool:
    # Lightning's seed_everything replaces a seed outside its bounds by a random one
    assert min_seed_value <= seed <= max_seed_value
    np.random.default_rng(seed)
    torch.Generator().manual_seed(seed)
    return True


def _show_fast(cfg, key, video) -> bool:
    if key != "fast.val_stride":
        return False
    n = 5
    frames = FrameSet(np.zeros((n, 8, 8, 3), np.uint8), np.zeros(n, np.int64),
                      np.array(["normal"] * n), np.array(["v"] * n), np.arange(n))
    dm = FrameDataModule({"train": frames, "calib": frames}, batch_size=2,
                         val_stride=int(cfg.fast.val_stride))
    assert 1 <= len(dm.val_dataloader().dataset) <= n  # validation keeps a frame
    return True


def _show_bootstrap(cfg, key, video) -> bool:
    boot = Bootstrap.from_cfg(cfg.bootstrap)
    if key == "bootstrap.resamples":
        assert boot.counts(3).shape == (cfg.bootstrap.resamples, 3)
    elif key == "bootstrap.seed":
        return _show_seed(cfg.bootstrap.seed)
    elif key == "bootstrap.level":
        rng = np.random.default_rng(0)
        names = [*CI_METRICS, *(f"tpr@{fpr_key(lv)}" for lv in FPR_LEVELS)]
        ci = intervals({m: rng.random(50) for m in names}, boot.level)
        assert all(lo <= hi and np.isfinite([lo, hi]).all()
                   for lo, hi in (ci[f"{m}_ci"] for m in CI_METRICS))
    else:
        return False
    return True


def _show_top(cfg, key, video) -> bool:
    if key == "threads":
        assert cfg.threads is None or 1 <= cfg.threads <= cores()
        return True
    if key == "seed":
        return _show_seed(cfg.seed)
    return False


SHOWS = {"model": _show_model, "score": _show_score, "threshold": _show_threshold,
         "loss": _show_loss, "stream": _show_stream, "data": _show_data, "fast": _show_fast,
         "bootstrap": _show_bootstrap, "trainer": lambda cfg, key, video: False}


def _range(cfg, key: str):
    """The range that holds ``key`` in ``cfg`` (ranges.RANGES, or build.TRAINER_RANGES for an
    added +trainer.* key), or None."""
    return next((r for r in (*ranges.RANGES, *TRAINER_RANGES)
                 if fnmatch.fnmatchcase(key, r.key) and r.applies(cfg)), None)


def _harmless(cfg, key: str, video) -> bool:
    """Show cheaply that a value every check accepted does no harm -> whether it was shown."""
    group = key.split(".")[0]
    return SHOWS.get(group, _show_top)(cfg, key, video)


def test_every_setting_at_an_extreme_is_one_line_or_harmless(table, cached_checks, tiny_video):
    outcomes: Counter = Counter()
    tried, shown, unshown, harmed = set(), set(), set(), set()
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
                    outcomes["accepted"] += 1
                    rng = _range(cfg, key)  # a check left out lets the range's own misses in
                    assert rng is None or rng.ok(OmegaConf.select(cfg, key)), \
                        f"{case}: outside {rng.key}'s range, yet accepted"
                    harm = _harm(key, value)
                    if harm is not None:
                        with pytest.raises(AssertionError):
                            _harmless(cfg, key, tiny_video)
                        harmed.add(harm)
                    else:
                        (shown if _harmless(cfg, key, tiny_video) else unshown).add(key)
                finally:  # check_machine may cap threads: undo that too
                    for k in (key, "threads"):
                        _restore(cfg, k, plain.get(k, _ABSENT))
    assert outcomes["refused"] and outcomes["accepted"], outcomes
    untried = [r.key for r in (*ranges.RANGES, *TRAINER_RANGES)
               if not fnmatch.filter(tried, r.key)]
    assert not untried, f"ranged keys no composed config let the table try: {untried}"
    neither = sorted(k for k in unshown - shown if _pattern(NOT_SHOWN, k) is None)
    assert not neither, f"accepted values neither shown harmless nor in NOT_SHOWN: {neither}"
    unused = set(NOT_SHOWN) - {_pattern(NOT_SHOWN, k) for k in unshown - shown}
    assert not unused, f"NOT_SHOWN entries no case needs (remove them): {unused}"
    assert harmed == set(KNOWN_HARM), f"KNOWN_HARM entries no case needs: {set(KNOWN_HARM)}"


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


@pytest.mark.parametrize("override, key, fit_only", [
    ("stream.batch_size=1000000000000", "stream.batch_size", False),
    # within the machine at the smallest frame a run can have: only the run's own size tells
    ("stream.batch_size=100000000", "stream.batch_size", True),
    # the command's default model: a task that loads a run sizes its batches by the run's
    ("model.batch_size=100000000", "model.batch_size", True),
])
def test_a_size_beyond_the_machine_stops_every_task_before_any_work(tmp_path, override, key,
                                                                    fit_only):
    for task, err in refusals_of_every_task(tmp_path, [override]).items():
        if fit_only and task in RUN_MODEL_TASKS:  # the next check's refusal: no run to load
            assert err.key == "from_run", (task, str(err))
        else:
            assert err.key == key and "would need" in str(err), (task, str(err))


def _per_frame(size: int) -> int:
    """stream.batch_size's bytes per frame, as memory_check counts them: the float32 input and
    output, and two uint8 frames queued."""
    return size * size * 3 * FLOAT32 * 2 + 2 * size * size * 3


def test_a_stream_batch_is_sized_by_the_run_s_model_not_the_command_s():
    cfg = compose_cfg([])
    default = int(cfg.model.input_size)
    small = default // 2
    # needs about twice the machine at the default size, half of it at half that size
    batch = memory_check.machine_memory() // (2 * _per_frame(small))
    assert batch * _per_frame(default) > memory_check.machine_memory()
    cfg.stream.batch_size = batch
    with pytest.raises(AnomalyzooError) as err:  # against the command's model, as at fit
        memory_check.check_machine(cfg)
    assert err.value.key == "stream.batch_size" and f"of {default} px frames" in str(err.value)
    memory_check.check_machine(OmegaConf.merge(cfg, {"model": {"input_size": small}}))
    for task in RUN_MODEL_TASKS:  # the run's own size is not known before the run loads
        cfg.task, cfg.stream.batch_size = task, batch
        memory_check.check_machine(cfg)
        cfg.stream.batch_size = 10 ** 12
        with pytest.raises(AnomalyzooError) as err:  # beyond the machine at any size: refused
            memory_check.check_machine(cfg)
        assert err.value.key == "stream.batch_size" and "even of 1 px frames" in str(err.value)


def test_the_stream_checks_its_batch_at_the_run_s_own_frame_size(trained_run, tiny_saras,
                                                                  tmp_path):
    """A batch that the run-model tasks' early bound (1 px frames) lets through, but that the
    run's own 32 px frames would not fit: refused once the run is loaded, before any source
    opens or run_dir is claimed."""
    size = 32
    batch = 2 * memory_check.machine_memory() // _per_frame(size)
    out = tmp_path / "stream"
    with pytest.raises(AnomalyzooError) as err:
        run(compose_cfg(["task=stream", f"from_run={trained_run}", f"run_dir={out}",
                         f"source={tiny_saras / 'test' / 'test_1.mp4'}", "infer.path=eager",
                         f"stream.batch_size={batch}"]))
    assert err.value.key == "stream.batch_size" and f"of {size} px frames" in str(err.value)
    assert not out.exists()
