"""``infer.path=auto`` on a CPU: rules prune the candidate paths, a probe measures the rest.

The candidates are the registered CPU paths (deploy/paths.py, a plugin's included), and
the rules read what each path declares there. They only remove paths that cannot be right
here: those of another precision family than the run was evaluated at (the stream's
labels must equal its test stage; int8 is never another path's precision), bf16 paths
other than the reference on a CPU without native bf16 (emulated; one declared
``native_bf16``, openvino_bf16, would quietly run f32 or emulate it), paths whose library
is missing (onnxruntime, openvino), compiled ones (torch.compile takes longer than the
whole probe; name the path to use it), every path but ``onnx`` (``V1_PATH``) on a version-1
export, which holds no weights a torch path can load safely (re-export it for the others;
openvino too, which no torch path could check), and for a FrameScorer every path but its
scorer paths of the run's precision (the FrameScorer rule, deploy/scorer_paths.py: eager,
onnx, openvino; bf16, openvino_bf16 for one whose features run in bf16 at a bf16
precision). The probe
then runs the stream's own loop (stream/loop.py) on a synthetic decode-like feed
(``SyntheticFeed``: the decode thread runs, as it does in the stream) through every
remaining path for ``PROBE_S`` seconds each,
and ``choose`` takes the fastest whose p90 latency fits ``stream.latency_budget_ms``
(realtime; a recorded file has no latency budget), among the paths whose errors on a
few frames agree with the test stage's path (``pick``: pure bf16 weights can drift
from bf16 autocast on a detail score). The timings are cached per CPU model, core
count, torch version, network, input size, precision, mode, batch size, threads and
source size in ``$ANOMALYZOO_CACHE`` (else ``~/.cache/anomalyzoo``)/``infer_auto.json``,
so the probe runs once per machine and model; the parity check runs every time (it
depends on the weights). ``stream_summary.json`` records it all.

A fused model (models/fused.py) is measured per member instead (``fused_auto_path``): each
member's candidates (``member_candidates``) are timed on member-sized random batches for
``MEMBER_PROBE_S`` each (the model's time alone, cached per member), checked against the
member's eager errors on the check frames, and the fastest agreeing one runs; the composed
fused score is then compared with the all-eager fused score (recorded, not a gate: fused
z-scores sit around 0, where a relative deviation says little).
"""
from __future__ import annotations

import copy
import importlib.util
import logging
import tempfile
import time
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Callable

import cv2
import numpy as np
import torch

from anomalyzoo.data.clips import clip_of
from anomalyzoo.data.preprocess import to_input, uses_pyav
from anomalyzoo.deploy.member_paths import (MembersScorer, member_path_names, member_pins,
                                            member_reference, member_run, member_size,
                                            scratch_dirs)
from anomalyzoo.deploy.model import ERROR
from anomalyzoo.deploy.paths import (BF16, FP32, INFER_PATHS, LIBRARY_PACKAGES, ONNXRUNTIME,
                                     OPENVINO, V1_PATH, InferPath, is_graph, path_threads,
                                     precision_family, require_onnxruntime_for_v1, scorer_family)
from anomalyzoo.deploy.predictor import Predictor, predictor
from anomalyzoo.deploy.scorer_paths import scorer_paths
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.hardware import cores, cpu_has_bf16, stream_threads
from anomalyzoo.runs import probe_cache
from anomalyzoo.models.weights import RefusedCheckpoint
from anomalyzoo.runs.probe_cache import cpu_model
from anomalyzoo.decision.detector import Detector
from anomalyzoo.decision.events import EventTracker
from anomalyzoo.stream.loop import Tally, score_stream
from anomalyzoo.decision.smoothing import build_smoother
from anomalyzoo.stream.source import SyntheticFeed

log = logging.getLogger(__name__)

CACHE_FILE = "infer_auto.json"
WHAT = "infer.path=auto"
PROBE_S = 1.0  # per candidate, after its warm-up
TIE = 0.95     # fps this close to the fastest is within the probe's noise
# a path whose per-frame errors differ from the test stage's path by more than this (relative)
# is not chosen: half the stream's stated bf16 tolerance (2e-3), as the check frames are few
PARITY_REL_TOL = 1e-3


def cpu_paths() -> dict[str, InferPath]:
    """The registered paths a CPU runs (a plugin's included), in registration order."""
    return {n: p for n, p in INFER_PATHS.declared().items() if p.device == "cpu"}


class PathFamily(Sequence):
    """The CPU paths auto measures for a run of a precision ``family`` (all but the compiled),
    read from the declarations at each use: a path a plugin registers after this import joins.
    A tuple in its place (a test's monkeypatch) narrows what auto measures."""

    def __init__(self, family: str):
        self.family = family

    def _names(self) -> tuple[str, ...]:
        return tuple(n for n, p in cpu_paths().items() if p.precision == self.family and not p.compiled)

    def __getitem__(self, index):
        return self._names()[index]

    def __len__(self) -> int:
        return len(self._names())

    def __add__(self, other) -> tuple[str, ...]:
        return self._names() + tuple(other)

    def __radd__(self, other) -> tuple[str, ...]:
        return tuple(other) + self._names()

    def __repr__(self) -> str:
        return f"PathFamily({self.family!r}: {', '.join(self._names())})"


FP32_PATHS, BF16_PATHS = PathFamily(FP32), PathFamily(BF16)


def cache_path() -> Path:
    return probe_cache.cache_path(CACHE_FILE)


def read_cache(path: Path) -> dict:
    return probe_cache.read_cache(path, WHAT)


def write_cache(path: Path, key: str, entry: dict) -> None:
    probe_cache.write_cache(path, key, entry, WHAT)


def cache_key(model_name: str, image_size: int, precision: str, mode: str, batch_size: int,
              threads, frame_size: tuple[int, int], preprocess_version: int) -> str:
    """What the measured ranking depends on: the machine, the network and the workload (the
    probe's reader prepares each frame as the model's version does a video file's, whose
    costs differ (docs/benchmarks.md, "Preprocessing at 720p, 1080p and 4K";
    benchmarks/preprocess_profile.py), and
    version 3 from PyAV's YUV frame, whose entries say so, as entries measured on its BGR
    path before must not be reused)."""
    reader = " from YUV" if uses_pyav(preprocess_version) else ""
    return (f"{cpu_model()} | {cores()} cores | torch {torch.__version__} | {model_name} "
            f"{image_size}px | {precision} | {mode} b{batch_size} | {threads} threads | "
            f"source {frame_size[0]}x{frame_size[1]} preprocessing v{preprocess_version}{reader}")


def _other_precision(precision: str) -> str:
    return f"not the run's precision ({precision}): its labels would not be the test stage's"


def _installed(library: str) -> bool:
    """Whether ``library``'s package is installed (torch always is)."""
    package = LIBRARY_PACKAGES.get(library)
    return package is None or importlib.util.find_spec(package) is not None


NOT_INSTALLED = {ONNXRUNTIME: "onnxruntime is not installed",
                 OPENVINO: "openvino is not installed (pip install anomalyzoo[openvino])"}
COMPILE_TOO_SLOW = "torch.compile takes longer than the probe (name the path to use it)"
EMULATED_BF16 = "no native bf16 on this CPU (emulated, slower than fp32)"
NO_NATIVE_BF16 = "no native bf16 on this CPU: skipped, not parity-tested"


def _prune_missing(keep: list[str], pruned: dict, have: dict[str, bool]) -> None:
    """Of ``keep`` and not yet pruned, prune the paths whose library is not installed."""
    declared = INFER_PATHS.declared()
    pruned.update({p: NOT_INSTALLED[declared[p].library] for p in keep
                   if p not in pruned and not have.get(declared[p].library, True)})


def _prune_here(keep: list[str], pruned: dict, native_bf16: bool, have: dict[str, bool]) -> None:
    """Of ``keep``, prune what this CPU cannot run well: a bf16 path but the reference (the test
    stage's own path, the only one with its labels) without native bf16, then a path whose
    library is not installed."""
    declared = INFER_PATHS.declared()
    if not native_bf16:
        pruned.update({p: NO_NATIVE_BF16 if declared[p].native_bf16 else EMULATED_BF16
                       for p in keep if declared[p].precision == BF16 and not declared[p].reference})
    _prune_missing(keep, pruned, have)


def candidates(precision: str, native_bf16: bool, have_onnxruntime: bool,
               onnx_only: bool = False, scores_frames: bool = False,
               have_openvino: bool = False, bf16_features: bool = False) -> tuple[list[str], dict]:
    """-> (the paths to measure, {pruned path: why}) for a run evaluated at ``precision``,
    read from the paths' declarations (deploy/paths.py), in their registration order;
    ``onnx_only``: a version-1 export, whose network only ONNX Runtime can run;
    ``scores_frames``: a FrameScorer, which runs on its reference path, onnx or openvino
    (``bf16_features``: one whose features run in bf16, deploy/scorer_paths.py);
    ``have_openvino``: whether the openvino package is installed."""
    paths = cpu_paths()
    have = {ONNXRUNTIME: have_onnxruntime, OPENVINO: have_openvino}
    if scores_frames:  # deploy/scorer_paths.py: fp32 graphs, or bf16 features at a bf16 run
        at_bf16 = scorer_family(precision, bf16_features) == BF16
        # the FrameScorer rule's paths, its graphs first, its reference (the test stage's) last
        fp32, bf16 = ([*names[1:], names[0]] for names in map(scorer_paths, (FP32, BF16)))
        keep, other = (bf16, fp32) if at_bf16 else (fp32, bf16)
        why = "a model that scores frames runs on its reference path, onnx or openvino"
        pruned = {p: why for p, d in paths.items() if not d.int8 and p not in fp32 + bf16}
        pruned.update({p: _other_precision(precision) if bf16_features else
                       "its features run in fp32 (exact values)" for p in other})
        pruned.update({p: "int8 would clip a frame scorer's errors to the normal frames' range"
                       for p, d in paths.items() if d.int8})
        _prune_here(keep, pruned, native_bf16, have)
        return [p for p in keep if p not in pruned], pruned
    if onnx_only:
        require_onnxruntime_for_v1(have_onnxruntime)
        why = ("a version-1 export has no weights a torch path can load safely; re-export it "
               "(task=export from_run=<training run>) to measure them")
        if precision_family(precision) == BF16:
            why += f": its fp32 ONNX model runs instead of the run's {precision}"
        pruned = {p: why for p, d in paths.items() if not d.int8 and p != V1_PATH}
        # OpenVINO could run the ONNX file, but the parity check needs a torch path's errors
        pruned.update({p: "a version-1 export has no weights to check OpenVINO's errors "
                          "against; re-export it (task=export from_run=<training run>) to "
                          "measure it" for p, d in paths.items() if d.library == OPENVINO})
        pruned.update({p: _other_precision(precision) for p, d in paths.items() if d.int8})
        return [V1_PATH], pruned
    # a CPU has no fp16 path: an fp16 run measures fp32's (its reference refuses the CPU)
    family = BF16 if precision_family(precision) == BF16 else FP32
    keep = list(BF16_PATHS if family == BF16 else FP32_PATHS)
    pruned = {p: COMPILE_TOO_SLOW if d.compiled else _other_precision(precision)
              for p, d in paths.items() if d.compiled or d.precision != family}
    _prune_here(keep, pruned, native_bf16, have)
    return [p for p in keep if p not in pruned], pruned


def choose(measured: dict[str, dict], budget_ms: float | None, rank: str = "fps") -> tuple[str, str]:
    """The fastest (by ``rank``) of the measured paths whose p90 latency fits ``budget_ms``;
    none fits -> the one with the lowest p90. -> (path, why)."""
    if not measured:
        raise AnomalyzooError("no inference path could be measured for infer.path=auto",
                              key="infer.path")
    fits = {p: m for p, m in measured.items() if budget_ms is None or m["p90_ms"] <= budget_ms}
    if fits:
        top = max(m[rank] for m in fits.values())
        # within TIE of the fastest is a draw (the decoder may cap them all): less model time wins
        best = max((p for p in fits if fits[p][rank] >= TIE * top),
                   key=lambda p: fits[p].get("model_fps", 0.0))
        within = "" if budget_ms is None else f" whose p90 latency fits {budget_ms:g} ms"
        return best, (f"the fastest ({measured[best][rank]:.1f} {rank.replace('_', ' ')}) of "
                      f"{len(fits)} measured path(s){within}")
    best = min(measured, key=lambda p: measured[p]["p90_ms"])
    return best, (f"no path's p90 latency fits {budget_ms:g} ms; the lowest p90 "
                  f"({measured[best]['p90_ms']:.1f} ms)")


def pick(measured: dict[str, dict], budget_ms: float | None, rank: str, reference: str,
         agrees: Callable[[str], bool]) -> tuple[str, str]:
    """``choose`` among the paths whose errors agree with ``reference`` (the test stage's path,
    which always does), asking ``agrees`` only about the paths it would choose."""
    eligible = dict(measured)
    while eligible:
        choice, why = choose(eligible, budget_ms, rank)
        if choice == reference or agrees(choice):
            return choice, why
        del eligible[choice]
    return reference, "the test stage's own path: no measured path agrees with it"


def measure(predict: Predictor, model, frame_size: tuple[int, int], batch_size: int,
            pace: float | None, queue_size: int, seconds: float) -> dict:
    """One path end to end through the stream's own loop (stream/loop.py), beside a decoding
    thread: fps, model fps (frames per second of scoring time), latency p50/p90 in ms."""
    feed = SyntheticFeed(model.image_size, frame_size, seconds, pace=pace, queue_size=queue_size,
                         preprocess_version=model.preprocess_version)
    detector = Detector(model.policy, build_smoother("none", 1, 0.0), EventTracker(1, 1))
    tally = Tally()
    feed.start()
    error = score_stream(feed, predict, detector, batch_size, tally)
    if error is not None:  # the feed, not the path, failed: no path could be measured
        raise error
    return {**tally.timings(), "dropped": feed.dropped}


def check_frames(model, n: int = 8) -> np.ndarray:
    """A few frames to compare paths on: the run's calibration frames when loaded, else
    smooth random pictures (uint8 ``[n, S, S, 3]``; a temporal model's ``[n, S, S, 3*length]``)."""
    calib = model.artifacts.calib_images
    if calib is not None and len(calib):
        return np.asarray(calib[np.linspace(0, len(calib) - 1, min(n, len(calib))).astype(int)])
    size, rng, length = model.image_size, np.random.default_rng(0), model.clip.length
    pictures = [cv2.resize(rng.integers(0, 256, (8, 8, 3), np.uint8), (size, size),
                           interpolation=cv2.INTER_CUBIC) for _ in range(n * length)]
    # a temporal model's clips: ``length`` pictures stacked on the channel axis (data/clips.py)
    return np.stack([np.concatenate(pictures[i * length:(i + 1) * length], axis=-1)
                     for i in range(n)])


def deviation(errors: np.ndarray, reference: np.ndarray) -> float:
    """The largest relative difference of one frame's error between two paths."""
    return float(np.max(np.abs(errors - reference) / np.maximum(np.abs(reference), 1e-9)))


def auto_path(model, *, threads, batch_size: int, realtime: bool, pace: float,
              budget_ms: float | None, queue_size: int,
              frame_size: tuple[int, int]) -> tuple[str, Predictor, dict]:
    """-> (path, its warmed predictor, what the summary records about the choice) for a
    DeployedModel on this CPU. The timings come from the cache, else are measured now and
    cached; the parity check (each path's errors within PARITY_REL_TOL of the test stage's
    path on a few frames) runs every time: it depends on the weights and the score."""
    paths, pruned = candidates(model.precision, cpu_has_bf16(), _installed(ONNXRUNTIME),
                               onnx_only=model.artifacts.onnx_only,
                               scores_frames=model.scores_frames,
                               have_openvino=_installed(OPENVINO),
                               bf16_features=model.bf16_features)
    mode = "realtime" if realtime else "offline"
    budget = budget_ms if realtime else None
    rank = "model_fps" if realtime else "fps"  # realtime fps is the source's pace for every path
    name = model.model_name + (f" clip {model.clip.length}" if model.clip.temporal else "")
    key = cache_key(name, model.image_size, model.precision, mode, batch_size,
                    threads or "default", frame_size, model.preprocess_version)
    file = cache_path()
    frames = check_frames(model)
    predictors: dict[str, Predictor] = {}
    # one scratch directory for every path: a run's ONNX file is exported once for all of
    # ONNX Runtime's and OpenVINO's paths
    workdir = model.artifacts.workdir or Path(tempfile.mkdtemp(prefix="anomalyzoo-auto-"))

    def build(path: str) -> Predictor:
        if path not in predictors:
            # a copy per path: channels_last and the ONNX export convert the module in place;
            # the ONNX paths of an export never load its network
            art = replace(model.artifacts_for(path), threads=path_threads(threads, path),
                          workdir=workdir)
            if art.net is not None or not is_graph(path):
                art = replace(art, net=copy.deepcopy(art.network()))
            predictors[path] = predictor(art, model.precision, path, {ERROR: model.score_fn})
        return predictors[path]

    def errors(path: str) -> np.ndarray:
        return build(path).images(frames).errors[ERROR]

    reference = model.reference_path  # what the test stage ran
    ref_errors: list[np.ndarray] = []
    parity: dict[str, float] = {}

    def agrees(path: str) -> bool:
        if model.artifacts.onnx_only:  # a version-1 export: no torch path to compare with
            return True
        if not ref_errors:
            try:
                ref_errors.append(errors(reference))
            except RefusedCheckpoint:
                raise  # crafted weights stop the stream, as in the probe (timings cached: none ran)
            except AnomalyzooError as exc:  # e.g. openvino_bf16 on a CPU without native bf16
                raise AnomalyzooError(
                    f"the test stage ran on infer.path={reference}, which cannot run here "
                    f"({exc.message}), so auto has nothing to check a path against; name one "
                    f"(infer.path=...), after `task=test from_run=RUN infer.path=...` on it if "
                    f"its labels are to be the test stage's", key="infer.path") from None
        if path not in parity:
            parity[path] = deviation(errors(path), ref_errors[0])
        if parity[path] > PARITY_REL_TOL:
            pruned[path] = (f"its errors differ from the test stage's path ({reference}) by up to "
                            f"{parity[path]:.1e} (relative; more than {PARITY_REL_TOL:g})")
        return parity[path] <= PARITY_REL_TOL

    t0 = time.perf_counter()
    cached = read_cache(file).get(key)
    # an entry that probed other candidates (a version-1 export's ONNX only, under the key of
    # its re-export too) would choose among the wrong paths
    hit = isinstance(cached, dict) and isinstance(cached.get("candidates"), dict) and \
        cached.get("paths") == paths and \
        all(isinstance(m, dict) and rank in m and "p90_ms" in m for m in cached["candidates"].values())
    if hit:
        # only this run's candidates: an edited entry could list a pruned path (int8, another
        # precision), which would then be chosen
        measured = {p: m for p, m in cached["candidates"].items() if p in paths}
    else:
        measured = {}
        for path in paths:
            t = time.perf_counter()
            try:
                predict = build(path)
                predict.warm_up(model.image_size, (1, batch_size))
            except RefusedCheckpoint:
                raise  # crafted weights stop the stream: they do not just lose a candidate
            except Exception as exc:  # noqa: BLE001 - a path that cannot run here is not a candidate
                pruned[path] = f"failed to build: {exc}"
                continue
            setup = time.perf_counter() - t
            result = measure(predict, model, frame_size, batch_size, pace if realtime else None,
                             queue_size, PROBE_S)
            if result["frames"]:
                measured[path] = {**result, "setup_s": setup}
            else:
                pruned[path] = f"scored no frame in {PROBE_S:g} s"
        cached = {"candidates": measured, "paths": paths, "key": key, "probe_s": time.perf_counter() - t0,
                  "measured_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
        write_cache(file, key, cached)
    choice, why = pick(measured, budget, rank, reference, agrees)
    log.info("infer.path=auto: %s, %s (%s; timings %s %s)", choice, why, ", ".join(measured) or "none",
             "cached in" if hit else "measured now, cached in", file)
    return choice, build(choice), {
        "choice": choice, "why": why, "budget_ms": budget, "ranked_by": rank, "candidates": measured,
        "pruned": pruned, "parity_rel_deviation": parity, "reference_path": reference,
        "cache": "hit" if hit else "fresh probe", "cache_file": str(file), "key": key,
        "measured_at": cached.get("measured_at"), "probe_s": cached.get("probe_s"),
        "auto_s": time.perf_counter() - t0}


# ---- a fused model: one path per member (deploy/member_paths.py) ----
MEMBER_PROBE_S = 0.5  # per member and candidate, after its warm-up


def member_candidates(member, native_bf16: bool, have_onnxruntime: bool,
                      have_openvino: bool) -> tuple[list[str], dict]:
    """-> (the paths to measure for one fused member, {pruned path: why}), its reference
    (eager) first, read from the paths' declarations: a Reconstructor member's CPU paths of
    either precision family (bf16 ones on a native bf16 CPU: candidates, kept only when they
    agree with eager), a FrameScorer member's scorer paths, a model=focus member's eager
    only; never a compiled path or int8."""
    names = member_path_names(member)
    declared = INFER_PATHS.declared()
    if member.scores_frames:
        keep, pruned = list(names), {}
    else:
        paths = cpu_paths()
        reference = member_reference("cpu")
        keep = [reference] + [p for p in FP32_PATHS + BF16_PATHS
                              if declared[p].member and p != reference]
        pruned = {p: "torch.compile takes longer than the probe (pin it to use it)"
                  for p, d in paths.items() if d.compiled}
        pruned.update({p: "int8 has no calibration frames of a member's"
                       for p, d in paths.items() if not d.member})
    if not native_bf16:
        pruned.update({p: EMULATED_BF16 for p in keep if declared[p].precision == BF16})
    _prune_missing(keep, pruned, {ONNXRUNTIME: have_onnxruntime, OPENVINO: have_openvino})
    return [p for p in keep if p not in pruned], pruned


def member_cache_key(member, size: int, batch_size: int, threads) -> str:
    """What one member's timings depend on: the machine, the member's network and size, the batch."""
    return (f"{cpu_model()} | {cores()} cores | torch {torch.__version__} | fused member "
            f"{member.model_name} {size}px | b{batch_size} | {threads} threads")


def time_member(run, member, size: int, batch_size: int, seconds: float) -> float:
    """Median ms per frame of ``run`` on random member-sized batches, after a warm-up."""
    g = torch.Generator().manual_seed(0)
    x = torch.rand(batch_size, clip_of(member.net).channels, size, size, generator=g)
    focus = torch.rand(batch_size, generator=g) if member.reads_focus else None
    run(x, focus)  # warm-up: allocation, ONNX Runtime's and OpenVINO's first call
    times: list[float] = []
    end = time.perf_counter() + seconds
    while time.perf_counter() < end or len(times) < 3:
        t = time.perf_counter()
        run(x, focus)
        times.append(time.perf_counter() - t)
    return 1000.0 * float(np.median(times)) / batch_size


def _member_probe(member, size: int, paths: list[str], build, batch_size: int, threads,
                  pruned: dict) -> tuple[dict, str]:
    """-> ({path: ms per frame}, "hit" | "fresh probe") from the cache, else measured now."""
    file = cache_path()
    key = member_cache_key(member, size, batch_size, threads or "default")
    cached = read_cache(file).get(key)
    if isinstance(cached, dict) and cached.get("paths") == paths and \
            isinstance(cached.get("candidates"), dict) and \
            all(isinstance(v, (int, float)) for v in cached["candidates"].values()):
        return {p: float(v) for p, v in cached["candidates"].items() if p in paths}, "hit"
    measured = {}
    for path in paths:
        try:
            run = build(path)
            measured[path] = time_member(run, member, size, batch_size, MEMBER_PROBE_S)
        except RefusedCheckpoint:
            raise
        except Exception as exc:  # noqa: BLE001 - a path that cannot run here is not a candidate
            pruned[path] = f"failed to build: {exc}"
    write_cache(file, key, {"candidates": measured, "paths": paths, "key": key,
                            "measured_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())})
    return measured, "fresh probe"


def fused_auto_path(model, *, threads, batch_size: int, pins=None) -> tuple[str, Predictor, dict]:
    """``auto`` for a fused DeployedModel on a CPU: per member, its candidate paths timed on
    member-sized batches (cached per machine and member), each checked against the member's
    eager errors on ``check_frames`` (PARITY_REL_TOL); the fastest agreeing path wins, a
    pinned member (``infer.members``) keeps its pin. -> (the Predictor's path label, the
    composed Predictor, what the summary records)."""
    t0 = time.perf_counter()
    fused = model.artifacts.network()
    pinned = member_pins(fused, pins)
    torch.set_num_threads(stream_threads(threads))
    x = to_input(check_frames(model))
    focus = torch.ones(len(x), dtype=torch.float64) if fused.reads_focus else None
    dirs = scratch_dirs(fused, model.artifacts.workdir)
    native, have_ort, have_ov = cpu_has_bf16(), _installed(ONNXRUNTIME), _installed(OPENVINO)
    eager = member_reference("cpu")  # every member's reference: the fused test stage's fp32
    runs, records, references = [], [], []
    for i, (member, pin, workdir) in enumerate(zip(fused.members, pinned, dirs)):
        size = member_size(model.image_size, member)
        built: dict = {}

        def build(path: str, member=member, size=size, workdir=workdir, built=built):
            if path not in built:
                built[path] = member_run(member, size, path, threads=path_threads(threads, path),
                                         workdir=workdir)
            return built[path]

        xm = member.member_input(x)
        reference = build(eager)(xm, focus).double().numpy()
        references.append(reference)
        if pin is not None:
            paths, pruned = [pin], {}
        else:
            paths, pruned = member_candidates(member, native, have_ort, have_ov)
        timings, cache = _member_probe(member, size, paths, build, batch_size, threads, pruned)
        parity = {}
        for path in timings:
            try:
                parity[path] = deviation(build(path)(xm, focus).double().numpy(), reference)
            except Exception as exc:  # noqa: BLE001 - a cached path that cannot build now
                pruned[path] = f"failed to build: {exc}"
        agreeing = [p for p in parity if p == eager or parity[p] <= PARITY_REL_TOL]
        for p in parity:
            if p not in agreeing:
                pruned[p] = (f"its errors differ from {eager}'s by up to {parity[p]:.1e} "
                             f"(relative; more than {PARITY_REL_TOL:g})")
        choice = pin if pin is not None else min(agreeing, key=lambda p: timings[p], default=eager)
        runs.append(build(choice))
        records.append({"member": i, "model": member.model_name, "path": choice,
                        "pinned": pin is not None, "candidates": timings, "pruned": pruned,
                        "parity": parity, "cache": cache})
        log.info("member %d %s: %s (%s ms/frame; parity %s) of %s%s", i, member.model_name, choice,
                 f"{timings[choice]:.2f}" if choice in timings else "?",
                 f"{parity.get(choice, 0.0):.0e}", ", ".join(timings) or "none",
                 " (pinned: infer.members)" if pin is not None else "")
    scorer = MembersScorer(fused, runs, [r["path"] for r in records])
    # the all-eager fused score from the members' eager errors measured above, fused alike
    all_eager = scorer.fuse(torch.from_numpy(np.stack(references, 1)))
    fused_deviation = deviation(scorer(x, False, focus)[0].double().numpy(),
                                all_eager.double().numpy())
    log.info("infer.path=auto: %s; the fused score deviates from all-eager's by %.1e (relative, "
             "on %d check frames)", scorer.label, fused_deviation, len(x))
    predict = Predictor(scorer.label, {ERROR: model.score_fn}, score_frames=scorer,
                        clip=model.clip, reads_focus=scorer.reads_focus, member_paths=scorer.paths)
    return scorer.label, predict, {
        "choice": scorer.label, "why": f"per member: the fastest path whose errors agree with {eager}'s",
        "member_paths": records, "fused_parity_rel_deviation": fused_deviation,
        "reference_path": eager, "cache_file": str(cache_path()),
        "auto_s": time.perf_counter() - t0}
