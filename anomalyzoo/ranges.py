"""Every number a user can set in the config, with its allowed range: one table, checked once.

``check_ranges(cfg)`` runs in ``anomalyzoo.tasks.run`` before any task starts, so a value outside its
range stops the command with one line naming the key, the value and the range, before a frame is
decoded or a weight is trained. A number that only looks wrong later (``threshold.value=-5`` flags
every frame; ``stream.queue_size=0`` became an unbounded queue) is a silent wrong answer, so
every numeric key of every ``conf/`` group and every published plugin config is either in
``RANGES`` or named in ``EXEMPT`` with a reason (tests/config/test_ranges.py holds both lists to the
composed configs). docs/reliability.md shows ``markdown_table()``, checked against it by a test.

Torch-free: it reads a config and nothing else.
"""
from __future__ import annotations

import fnmatch
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Callable

from anomalyzoo.errors import AnomalyzooError

SEED_MAX = 2 ** 32 - 1  # numpy's and Lightning's seeds are unsigned 32-bit
MAX_IMAGE_SIZE = 4096   # a side above this is a typo: one 8192 px RGB frame batch fills a machine
# the models fitted in one epoch of statistics, with no optimiser (models/protocols.FrameScorer)
CLOSED_FORM = ("colorhist", "feature_gauss", "padim", "patchcore", "fused", "motion_gauss", "focus")
# data/preprocess.py's newest version (that module imports torch; a test holds the two equal)
MAX_PREPROCESS_VERSION = 3
MAX_STRIDE = 10 ** 6    # native frames: 11 hours at 25 fps, longer than any recording
# frames/s that data=frames's numbers may count: above any camera's, and a frame time stays
# far above float64's resolution
MAX_FPS = 10 ** 6
MAX_WINDOW = 10 ** 6    # frames of history a threshold policy keeps: 11 hours at 25 fps
# seconds of threshold.adapt_reference_s: a longer reference keeps the calibration threshold for
# most of a surgery, and its errors are held in memory until it ends
MAX_REFERENCE_S = 3600.0
# A file replayed slower than this is no stream: its reader would sit for minutes per frame
# (and a pace near zero overflows the wait). stream/source.py checks it too, for direct callers.
MIN_PACE_FPS = 0.1
# a 95 % percentile interval's bounds are settled long before this; beyond it only time grows
MAX_RESAMPLES = 10 ** 6
GREY_LEVELS = 255.0     # the score's unit (scores.GREY; that module imports torch)
# the tasks whose model is a finished run's (from_run= or run=), not the command's model=
RUN_MODEL_TASKS = ("test", "stream", "export", "dashboard")
RANGE_TEST = "tests/config/test_ranges.py::test_every_range_refuses_a_value_outside_it"
RELATION_TEST = "tests/config/test_ranges.py::test_every_relation_refuses_a_value_that_breaks_it"


@dataclass(frozen=True)
class Range:
    """One numeric setting. ``key`` is dotted; ``*`` stands for one level (``loss.terms.*``)."""

    key: str
    kind: type                        # int or float (float accepts an int; neither accepts a bool)
    low: float | None = None
    high: float | None = None
    low_open: bool = False            # low itself is outside the range
    high_open: bool = False
    also: tuple = ()                  # other accepted settings: None (null), "auto", -1 ...
    lists: bool = False               # a list is accepted as the non-numeric form (calib_videos)
    each: bool = False                # the value is a list of numbers, each in the range
    when: tuple[str, ...] = ()        # only when the key's group is one of these names
    unless: tuple[str, ...] = ()      # not when the key's group is one of these names
    why: str = ""                     # the table's note: what the range protects against

    def applies(self, cfg) -> bool:
        name = _select(cfg, self.key.split(".", 1)[0] + ".name")
        if self.when and name not in self.when:
            return False
        return name not in self.unless

    def describe(self) -> str:
        noun = "an integer" if self.kind is int else "a finite number"
        if self.low is not None and self.high is not None:
            text = (f"{noun} in {'(' if self.low_open else '['}{_num(self.low)}, "
                    f"{_num(self.high)}{')' if self.high_open else ']'}")
        elif self.low is not None:
            text = f"{noun} {'>' if self.low_open else '>='} {_num(self.low)}"
        elif self.high is not None:
            text = f"{noun} {'<' if self.high_open else '<='} {_num(self.high)}"
        else:
            text = noun
        if self.each:
            text = f"a non-empty list, each {text}"
        extras = ["null" if a is None else str(a) for a in self.also]
        if self.lists:
            extras.append("a list")
        return ", or ".join([text, *extras])

    def ok(self, value) -> bool:
        if any(value == a and type(value) is type(a) for a in self.also):
            return True
        if self.lists and _is_list(value):
            return True
        if self.each:
            return (_is_list(value) and len(value) > 0
                    and all(self._number_ok(v) for v in value))
        return self._number_ok(value)

    def _number_ok(self, value) -> bool:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return False  # a string from the command line (model.optim.lr=fast) is no number
        if self.kind is int and not isinstance(value, int):
            return False
        if not math.isfinite(value):
            return False
        if self.low is not None and (value < self.low or (self.low_open and value == self.low)):
            return False
        return not (self.high is not None
                    and (value > self.high or (self.high_open and value == self.high)))


@dataclass(frozen=True)
class Relation:
    """A rule between settings that each lie in their range. Skipped while any of them is unset
    (null) or absent, or when the group of the first key is not in ``when``."""

    keys: tuple[str, ...]
    rule: str                               # the table's text, also the error's
    holds: Callable[..., bool]
    when: tuple[str, ...] = ()
    why: str = ""

    def applies(self, cfg) -> bool:
        return not self.when or _select(cfg, self.keys[0].split(".", 1)[0] + ".name") in self.when


_PERCENT = dict(kind=float, low=0.0, high=100.0)
_BANDS = ("dual", "adaptive")

RANGES: tuple[Range, ...] = (
    # top level (conf/config.yaml)
    Range("seed", int, 0, SEED_MAX, why="seeds python, numpy and torch"),
    Range("threads", int, 1, also=(None,), why="0 was read as 'all cores'"),
    Range("bootstrap.resamples", int, 0, MAX_RESAMPLES,
          why="0 = no intervals; more resamples than this move no percentile, only the clock"),
    Range("bootstrap.seed", int, 0, SEED_MAX),
    Range("bootstrap.level", float, 0.0, 1.0, low_open=True, high_open=True,
          why="an interval's coverage"),
    # model (conf/model/*.yaml and published plugin configs)
    Range("model.input_size", int, 1, MAX_IMAGE_SIZE,
          why="must also divide by 2**model.encoder.depth (checked where the model is built)"),
    Range("model.batch_size", int, 1),
    Range("model.epochs", int, 1, why="0 epochs reported untrained weights"),
    Range("model.optim.lr", float, 0.0, low_open=True, unless=CLOSED_FORM,
          why="a negative or zero rate does not train; " + ", ".join(CLOSED_FORM)
              + " fit in closed form"),
    Range("model.optim.weight_decay", float, 0.0),
    # upper bounds far above any useful net: a crafted export config cannot make the
    # build itself the attack (millions of modules before the weights' shape check)
    Range("model.encoder.width", int, 1, 4096),
    Range("model.encoder.depth", int, 1, 16),
    Range("model.encoder.units", int, 1, 64),
    Range("model.encoder.latent_channels", int, 1, 4096),
    Range("model.decoder.skip_levels", int, 0, 15, also=(None,),
          why="null = depth - 1; at most depth - 1"),
    Range("model.kl_weight", float, 0.0),
    Range("model.memory.slots", int, 1, 10 ** 6, why="Gong et al. used 2000 for video"),
    Range("model.memory.shrink_threshold", float, 0.0, 1.0, high_open=True,
          why="0 disables shrinkage; addressing weights sum to 1"),
    Range("model.memory.temperature", float, 0.0, low_open=True),
    Range("model.memory.entropy_weight", float, 0.0),
    Range("model.bins", int, 1, 256, each=True, when=("colorhist",),
          why="an 8-bit channel has 256 levels: more bins stay empty"),
    Range("model.shrinkage", float, 0.0, 1.0, when=("colorhist",)),
    Range("model.clip.length", int, 1, 64, why="frames per clip, the scored one included "
          "(data/clips.py); each is 3 more input channels"),
    Range("model.clip.stride", int, 1, 10 ** 4, why="cached frames between a clip's frames"),
    Range("model.grid", int, 1, MAX_IMAGE_SIZE, when=("motion_gauss",),
          why="cells per side; must divide model.input_size (checked where the model is built)"),
    Range("model.dims", int, 1, when=("padim",),
          why="at most the tapped layers' channels (checked where the model is built)"),
    Range("model.dims", int, 1, also=(None,), when=("patchcore",),
          why="null = no projection; at most the tapped layers' channels"),
    Range("model.eps", float, 0.0, 10 ** 6, low_open=True, when=("padim",),
          why="0 leaves a position whose features never vary with a singular covariance; "
              "far above every feature's variance each distance rounds to 0"),
    Range("model.blur_sigma", float, 0.0, 64.0, when=("padim",),
          why="grid cells, 0 = no smoothing; a wider blur only flattens the map, and its "
              "padding grows with it"),
    Range("model.coreset_size", int, 1, when=("patchcore",)),
    Range("threshold.budget_per_hour", float, 0.0, low_open=True, when=("budget",),
          why="false alarms per hour of normal video"),
    Range("threshold.open_frames", int, 1, each=True, when=("budget",), why="persistence grid"),
    Range("threshold.close_frames", int, 1, each=True, when=("budget",), why="hysteresis grid"),
    Range("threshold.tail_quantile", float, 0.5, 1.0, high_open=True, when=("budget",)),
    Range("model.patches_per_frame", int, 1, when=("patchcore",)),
    # trainer (conf/trainer/default.yaml; max_epochs follows model.epochs)
    Range("trainer.max_epochs", int, 1),
    Range("trainer.devices", int, 1, also=("auto", -1), lists=True,
          why="-1 = every device; a list names them"),
    Range("trainer.num_nodes", int, 1),
    Range("fast.val_stride", int, 1, why="validation scores every N-th calibration frame"),
    Range("trainer.log_every_n_steps", int, 1),
    Range("trainer.num_sanity_val_steps", int, -1, why="-1 = every validation batch"),
    # data (conf/data/*.yaml; data.synthetic.* is EXEMPT: its generator checks it)
    Range("data.image_size", int, 1, MAX_IMAGE_SIZE),
    Range("data.stride", int, 1, MAX_STRIDE),
    Range("data.preprocess_version", int, 1, MAX_PREPROCESS_VERSION,
          why="how frames are resized (data/preprocess.py); absent in a run's config: 1"),
    Range("data.num_workers", int, 0),
    Range("data.calib_videos", int, 0, lists=True,
          why="N = the last N train clips; below the number of train clips (checked with them)"),
    Range("data.calib_fraction", float, 0.0, 1.0, low_open=True, high_open=True),
    Range("data.split_fractions.*", float, 0.0, 1.0, why="they sum to 1 (checked with the images)"),
    Range("data.seed", int, 0, SEED_MAX),
    Range("data.fps", float, 0.0, MAX_FPS, low_open=True, when=("frames",),
          why="the rate the frame numbers count: a frame's time is its index / fps"),
    # loss, score
    Range("loss.terms.*", float, 0.0, 10 ** 6,
          why="weight of each term of loss=weighted; far above, float32 holds no weighted loss"),
    Range("score.patch", int, 1, when=("patch_max",)),
    Range("score.eps", float, 1e-3, GREY_LEVELS, when=("detail_ratio",),
          why="grey levels; keeps a flat frame's ratio finite in float32 (a smaller eps rounds "
              "to 0 there), and above the grey range every ratio is 1"),
    # threshold (conf/threshold/*.yaml): the same key means different things per policy
    Range("threshold.value", float, 0.0, also=(None,), when=("single",),
          why="errors are >= 0: a negative theta flags every frame"),
    Range("threshold.percentile", when=("single",), **_PERCENT),
    Range("threshold.low", float, 0.0, also=(None,), when=("dual",),
          why="explicit theta_low; null = fit"),
    Range("threshold.high", float, 0.0, also=(None,), when=("dual",),
          why="explicit theta_high; a negative one flags every frame"),
    Range("threshold.low_percentile", when=("dual",), **_PERCENT),
    Range("threshold.low_percentile", also=(None,), when=("adaptive",),
          why="null = one-sided", **_PERCENT),
    Range("threshold.high_percentile", when=_BANDS, **_PERCENT),
    Range("threshold.high", when=("percentile",), **_PERCENT),
    Range("threshold.low", also=(None,), when=("percentile",), why="null = one-sided", **_PERCENT),
    Range("threshold.window", int, 1, MAX_WINDOW, when=("adaptive",)),
    Range("threshold.warmup", int, 1, MAX_WINDOW, when=("adaptive",)),
    Range("threshold.val_videos", int, 1, when=("f1_optimal",)),
    Range("threshold.adapt_reference_s", float, 0.0, MAX_REFERENCE_S, low_open=True, also=(None,),
          why="seconds at each video's start taken as its normal; null = off (threshold=adaptive "
              "takes only null); past an hour the calibration threshold holds for most of a "
              "surgery"),
    # stream (conf/stream/default.yaml)
    Range("stream.stride", int, 1, MAX_STRIDE, also=(None,), why="null = the run's data.stride"),
    Range("stream.batch_size", int, 1, also=("auto",)),
    Range("stream.latency_budget_ms", float, 0.0, low_open=True, also=(None,)),
    Range("stream.queue_size", int, 1, why="0 made the realtime queue unbounded: it never dropped"),
    Range("stream.pace_fps", float, MIN_PACE_FPS, also=(None,),
          why="null = the file's fps; slower, a replay waits minutes per frame"),
    Range("stream.window", int, 1),
    Range("stream.alpha", float, 0.0, 1.0, low_open=True),
    Range("stream.open_frames", int, 1),
    Range("stream.close_frames", int, 1),
    Range("stream.dashboard_port", int, 0, 65535, why="0 = any free port"),
)

RELATIONS: tuple[Relation, ...] = (
    Relation(("data.image_size", "model.input_size"), "must be equal",
             lambda size, input_size: size == input_size,
             why="the test stage scored at one size while export and the stream resized to the "
                 "other; leave data.image_size to follow model.input_size"),
    Relation(("score.patch", "model.input_size"), "patch <= input size", lambda p, s: p <= s,
             when=("patch_max",), why="a larger patch was silently clipped to the frame"),
    Relation(("threshold.low_percentile", "threshold.high_percentile"), "low < high",
             lambda lo, hi: lo < hi, when=_BANDS, why="an empty or zero-width band"),
    Relation(("threshold.low", "threshold.high"), "low < high", lambda lo, hi: lo < hi,
             when=("dual", "percentile"), why="an empty or zero-width band"),
    Relation(("threshold.warmup", "threshold.window"), "warmup <= window", lambda w, n: w <= n,
             when=("adaptive",), why="a history never long enough to be used"),
    Relation(("model.decoder.skip_levels", "model.encoder.depth"), "skip_levels <= depth - 1",
             lambda levels, depth: levels <= depth - 1,
             why="the bottleneck stage is never bypassed: a skip needs a shallower stage"),
)

# Numeric-looking settings with no range here, and why: tests/config/test_ranges.py fails on any
# numeric (or null, or interpolated) key of a composed config that is in neither table.
EXEMPT: dict[str, str] = {
    "data.synthetic.*": "the generator's own parameters: data/synthetic/params.py resolve() "
                        "checks each (type, minimum, maximum) before anything is written",
    "data.root": "a path (null = the synthetic copy)",
    "data.anomalies": "a path (null = no annotations)",
    "data.paths": "a video file, a glob or a list of them",
    "data.timestamps": "a path (null = the frame numbers of the file names)",
    "data.cache_dir": "a path",
    "data.splits.*": "lists of video ids (null = the source's default)",
    "run_dir": "a path",
    "from_run": "a path",
    "source": "a video path or a camera index: the stream's reader checks it when it opens",
    "run": "a path",
    "infer.members": "one inference path per fused member, a list or a mapping (null = each "
                     "member's reference): deploy/member_paths.member_pins checks every entry, "
                     "naming infer.members[...]",
    "hydra.*": "Hydra's own settings (conf/hydra/launcher/): the launcher plugin checks them",
}


def _is_list(value) -> bool:
    return isinstance(value, Sequence) and not isinstance(value, str)  # ListConfig too


def _num(x: float) -> str:
    return f"{x:g}" if isinstance(x, float) else str(x)


_MISSING = object()


def _select(cfg, key: str, default=None):
    """A dotted key of a DictConfig or plain mapping; ``default`` when absent."""
    node: Any = cfg
    for part in key.split("."):
        try:
            if part not in node:
                return default
            node = node[part]
        except TypeError:  # a scalar where the key expects a mapping
            return default
    return node


def _matches(cfg, pattern: str) -> list[tuple[str, Any]]:
    """(key, value) for every key of ``cfg`` that ``pattern`` names (``*`` = one level)."""
    head, star, _ = pattern.partition(".*")
    if not star:
        value = _select(cfg, pattern, _MISSING)
        return [] if value is _MISSING else [(pattern, value)]
    node = _select(cfg, head)
    if not hasattr(node, "items"):
        return []
    return [(f"{head}.{k}", v) for k, v in node.items()]


def check_ranges(cfg, *, own_model: bool = True) -> None:
    """Raise one AnomalyzooError for the first setting outside its range (``RANGES``), then
    for the first broken rule between settings (``RELATIONS``).

    ``own_model=False``: ``cfg.model`` is the command's default, not the model the task runs
    (a task that loads a run's model: test, stream, export, dashboard), so the rules that tie
    a setting to ``model.*`` wait until the run's own config is checked."""
    for r in RANGES:
        if not r.applies(cfg):
            continue
        for key, value in _matches(cfg, r.key):
            if not r.ok(value):
                raise AnomalyzooError(f"got {value!r}; allowed: {r.describe()}", key=key)
    for rel in RELATIONS:
        if not rel.applies(cfg) or (not own_model and any(k.startswith("model.")
                                                          for k in rel.keys)):
            continue
        values = [_select(cfg, k) for k in rel.keys]
        if any(v is None for v in values) or rel.holds(*values):
            continue
        shown = ", ".join(f"{k}={v!r}" for k, v in zip(rel.keys, values))
        note = f" ({rel.why})" if rel.why else ""
        raise AnomalyzooError(f"{shown}: {rel.rule}{note}", key=rel.keys[0])


def covered(key: str) -> str | None:
    """Which table covers a config key: 'range', 'exempt' or None."""
    if any(fnmatch.fnmatchcase(key, r.key) for r in RANGES):
        return "range"
    if any(key == p or fnmatch.fnmatchcase(key, p) for p in EXEMPT):
        return "exempt"
    return None


def _where(group: str, when: tuple[str, ...], unless: tuple[str, ...] = ()) -> str:
    """``threshold=dual \\| adaptive``: the pipe escaped, the text sits in a table cell."""
    if when:
        return f"{group}=" + " \\| ".join(when)
    return f"not {group}=" + " \\| ".join(unless) if unless else "every"


def markdown_table() -> str:
    """The ranges as docs/reliability.md shows them (a test keeps the two identical)."""
    rows = ["| key | allowed | applies to | note | test |", "|---|---|---|---|---|"]
    for r in RANGES:
        where = _where(r.key.split(".")[0], r.when, r.unless)
        rows.append(f"| `{r.key}` | {r.describe()} | {where} | {r.why} | `{RANGE_TEST}` |")
    for rel in RELATIONS:
        keys = " and ".join(f"`{k}`" for k in rel.keys)
        where = _where(rel.keys[0].split(".")[0], rel.when)
        rows.append(f"| {keys} | {rel.rule} | {where} | {rel.why} | `{RELATION_TEST}` |")
    rows += ["", "Not ranged here, and why:", "", "| key | reason |", "|---|---|"]
    rows += [f"| `{k}` | {why} |" for k, why in EXEMPT.items()]
    return "\n".join(rows)
