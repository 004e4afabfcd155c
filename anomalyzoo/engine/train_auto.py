"""``trainer.precision=auto``, ``fast.channels_last=auto`` and ``threads: null`` of a training run
on a CPU: chosen by measurement, not by rule.

Why measure: which configuration trains fastest depends on the load. On a quiet CPU with
AMX, bf16 trains faster than fp32; beside one busy process the same bf16 step with two
OpenMP threads loses most of its speed (every parallel region waits at its barrier for the
preempted thread) and with one thread keeps nearly all of it (benchmarks/train_throughput.py
and benchmarks/train_profile.py; docs/benchmarks.md, "Training throughput"). A rule that
picks bf16 on AMX picks the configuration that degrades most on the shared machines where
sweeps run.

The probe: per candidate, a copy of the run's own network (built afresh from the run's seed,
the global RNG left as it was), its loss and Adam, on one batch of the run's own training
frames: ``WARMUP`` + ``STEPS`` plain steps (forward, loss, backward, step), the timed ones
round-robin over the candidates (a slow phase of a shared machine lands on all alike), each
timed by its median step.
Candidates, each setting that is ``auto``:

- precision: ``32-true`` and ``bf16-mixed`` (fp32 master weights, bf16 autocast); bf16 only
  where the CPU has native bf16 (emulated bf16 is far slower than fp32: never probed). Not
  ``bf16-true``: its weights and Adam state are bf16, so an update smaller than half a bf16
  step of the weight (lr 1e-3 against a weight of 0.5 is one) is lost, a drift that a probe's
  few steps cannot see;
- layout: NCHW and channels-last;
- intra-op threads (``threads: null`` only): all of this process's threads, and, when other
  processes keep cores busy, that many fewer.

Quality: a candidate whose loss, at any probe step, differs from the fp32 candidate's by
more than ``DIVERGENCE_TOL`` (relative; both start from the same weights and see the same
batch) is never chosen, nor is one whose loss is not finite. Chosen: the fastest; an fp32
candidate within ``TIE`` of it wins (exact, and as fast within the probe's noise).

The timings are cached in ``$ANOMALYZOO_CACHE`` (else ``~/.cache/anomalyzoo``)/``train_auto.json``
per CPU model, core count, torch version, model config, loss, batch size, settings and
**load bucket**: the number of cores other processes keep busy, measured over
``LOAD_WINDOW_S`` as the run starts (not the 1-minute load average, which a minute later still
counts this command's own data generation). A run in another bucket probes again. The choice
is written to the run directory (``training_choice.json``) before training, so a resumed run
keeps it, and into ``metrics.json`` ``params`` (precision, channels_last, train_threads) and
``training_choice`` (every candidate's measurement).
"""
from __future__ import annotations

import contextlib
import json
import logging
import os
import statistics
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf

from anomalyzoo.data.clips import last_frame
from anomalyzoo.runs import probe_cache
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.hardware import PRECISION_ALIASES, cores, cpu_has_bf16, resolve_channels_last
from anomalyzoo.losses import build_loss
from anomalyzoo.models.zoo import build_network
from anomalyzoo.runs.reading import read_json_object
from anomalyzoo.runs.writing import write_json

log = logging.getLogger(__name__)

CACHE_FILE = "train_auto.json"
WHAT = "training precision=auto"
WARMUP, STEPS = 1, 3  # per candidate: the first step builds oneDNN's kernels
DIVERGENCE_TOL = 0.05  # relative loss difference from fp32's at any probe step
TIE = 0.95             # fps this close to the fastest is within the probe's noise
LOAD_WINDOW_S = 0.3
PRECISION_CANDIDATES = ("32-true", "bf16-mixed")


@dataclass(frozen=True)
class TrainingChoice:
    """How a run trains: Lightning's precision, the layout and the intra-op threads."""
    precision: str
    channels_last: bool
    threads: int
    how: str  # "fixed", "probed", "cached" or "resumed"
    why: str

    def label(self) -> str:
        return candidate_label(self.precision, self.channels_last, self.threads)


def candidate_label(precision: str, channels_last: bool, threads: int) -> str:
    return f"{precision}{' channels-last' if channels_last else ''}, {threads} thread{'s' * (threads > 1)}"


def busy_cores_elsewhere(seconds: float = LOAD_WINDOW_S) -> float:
    """Cores other processes keep busy now: the machine's busy CPU time over ``seconds``
    (/proc/stat) less this process's own, per second. 0.0 where /proc/stat is unreadable."""
    def sample():
        try:
            fields = Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]
        except OSError:
            return None
        ticks = [int(f) for f in fields]
        busy = sum(ticks) - ticks[3] - (ticks[4] if len(ticks) > 4 else 0)  # not idle, not iowait
        return busy / os.sysconf("SC_CLK_TCK"), time.process_time(), time.perf_counter()

    first = sample()
    time.sleep(seconds)
    last = sample()
    if first is None or last is None:
        return 0.0
    machine, own, wall = (b - a for a, b in zip(first, last))
    return max(0.0, (machine - own) / wall)


def load_bucket(busy_elsewhere: float) -> int:
    """The cache's load bucket: whole cores other processes keep busy (0 = quiet)."""
    return min(cores(), int(round(busy_elsewhere)))


def candidates(precision: str, channels_last, threads: int, busy: int, native_bf16: bool
               ) -> list[tuple[str, bool, int]]:
    """(precision, channels_last, threads) to probe for the run's settings."""
    precisions = PRECISION_CANDIDATES if precision == "auto" else (precision,)
    # emulated bf16 is never worth a probe (docs/benchmarks.md, "Training throughput": a CPU
    # without native bf16)
    if not native_bf16:
        precisions = tuple(p for p in precisions if not p.startswith("bf16")) or precisions
    layouts = (False, True) if channels_last == "auto" else (resolve_channels_last(channels_last),)
    counts = sorted({threads, max(1, threads - busy)}, reverse=True)
    return [(p, cl, t) for p in precisions for cl in layouts for t in counts]


def probe_batch(frames, batch_size: int) -> torch.Tensor:
    """One batch of the run's training frames, spread over the whole split."""
    n = len(frames)
    idx = np.linspace(0, n - 1, min(batch_size, n)).astype(int)
    return torch.stack([frames[int(i)]["image"] for i in idx])


def plain_step(net: torch.nn.Module, loss_fn, lr: float, precision: str, channels_last: bool,
               weight_decay: float = 0.0):
    """The plain training step over ``net`` (moved to ``precision``'s dtype and the layout):
    forward, loss, backward, Adam step, nothing else. ``step(images) -> loss`` runs one."""
    net = net.to(memory_format=torch.channels_last) if channels_last else net
    if precision == "bf16-true":  # what Lightning's bf16-true does: bf16 weights
        net = net.to(torch.bfloat16)
    net.train()
    optim = torch.optim.Adam(net.parameters(), lr=lr, weight_decay=weight_decay)
    dtype = next(net.parameters()).dtype
    autocast = precision == "bf16-mixed"

    def step(images: torch.Tensor) -> torch.Tensor:
        x = images.to(dtype)
        x = x.contiguous(memory_format=torch.channels_last) if channels_last else x
        with torch.autocast("cpu", dtype=torch.bfloat16) if autocast else contextlib.nullcontext():
            recon, aux = net.reconstruct(x)
            loss = loss_fn(recon, last_frame(x)) + sum(aux.values())
        optim.zero_grad(set_to_none=True)
        loss.backward()
        optim.step()
        return loss.detach()

    return step


@contextlib.contextmanager
def intra_op_threads(n: int):
    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def candidate_step(cfg: DictConfig, precision: str, channels_last: bool, seed: int):
    """A fresh copy of the run's network (the run's seed; the global RNG left as it was) and
    its plain step at ``precision`` and the layout."""
    with torch.random.fork_rng():
        torch.manual_seed(seed)
        net = build_network(cfg.model)
    optim = cfg.model.optim
    return plain_step(net, build_loss(cfg.loss), float(optim.lr), precision, channels_last,
                      float(optim.get("weight_decay", 0.0)))


def choose(rows: dict[str, dict]) -> tuple[str, str]:
    """The fastest eligible candidate; an fp32 one within TIE of it wins. -> (label, why)."""
    eligible = {k: r for k, r in rows.items() if r["eligible"]}
    top = max(r["fps"] for r in eligible.values())
    fastest = max(eligible, key=lambda k: eligible[k]["fps"])
    exact = [k for k, r in eligible.items() if r["precision"] == "32-true" and r["fps"] >= TIE * top]
    label = max(exact, key=lambda k: eligible[k]["fps"]) if exact else fastest
    why = f"the fastest ({eligible[label]['fps']:.1f} frames/s) of {len(eligible)} measured"
    if label != fastest:
        why = (f"fp32 at {eligible[label]['fps']:.1f} frames/s, within {100 * (1 - TIE):.0f} % "
               f"of the fastest ({fastest}, {top:.1f}) of {len(eligible)} measured")
    return label, why


def probe(cfg: DictConfig, batch: torch.Tensor, cands: list[tuple[str, bool, int]], seed: int
          ) -> dict[str, dict]:
    """Every candidate measured: {label: {precision, channels_last, threads, fps, divergence,
    losses, eligible, why}}. Each candidate trains its own copy of the network from the same
    weights on the same batch; after a warm-up step each, the timed steps go round-robin (one
    step of every candidate per round), so a slow phase of a shared machine, which lasts
    seconds, lands on every candidate alike. fps: the batch over the median timed step."""
    order = sorted(cands, key=lambda c: c[0] != "32-true")  # fp32 first: the reference curve
    steps, losses, times, rows = {}, {}, {}, {}
    for precision, cl, threads in order:
        label = candidate_label(precision, cl, threads)
        try:
            step = candidate_step(cfg, precision, cl, seed)
            with intra_op_threads(threads):
                losses[label] = [float(step(batch)) for _ in range(WARMUP)]
        except Exception as exc:  # noqa: BLE001 - a configuration this model cannot train in
            rows[label] = {"precision": precision, "channels_last": cl, "threads": threads,
                           "fps": 0.0, "divergence": None, "eligible": False,
                           "why": f"failed: {type(exc).__name__}: "
                                  f"{str(exc).splitlines()[0] if str(exc) else ''}"}
            continue
        steps[label], times[label] = (step, threads), []
    for _ in range(STEPS):
        for label, (step, threads) in steps.items():
            with intra_op_threads(threads):
                t = time.perf_counter()
                loss = step(batch)
                times[label].append(time.perf_counter() - t)
            losses[label].append(float(loss))
    reference = next((np.asarray(losses[candidate_label(*c)]) for c in order
                      if c[0] == "32-true" and candidate_label(*c) in steps), None)
    # fp32 itself diverging is the run's own problem (its learning rate, say), not a
    # precision's: nothing is refused, and training stops with its own error
    judged = reference is not None and bool(np.all(np.isfinite(reference)))
    for precision, cl, threads in order:
        label = candidate_label(precision, cl, threads)
        if label not in steps:
            continue
        curve = np.asarray(losses[label])
        finite = bool(np.all(np.isfinite(curve)))
        divergence = (float(np.max(np.abs(curve - reference) / np.maximum(np.abs(reference), 1e-12)))
                      if judged and finite else None)
        why = ""
        if not finite and judged:
            why = "its loss is not finite"
        elif divergence is not None and divergence > DIVERGENCE_TOL:
            why = (f"its loss differs from fp32's by up to {100 * divergence:.1f} % "
                   f"(more than {100 * DIVERGENCE_TOL:g} %)")
        rows[label] = {
            "precision": precision, "channels_last": cl, "threads": threads,
            "fps": len(batch) / statistics.median(times[label]), "divergence": divergence,
            "losses": [v if np.isfinite(v) else None for v in curve.tolist()],  # JSON has no NaN
            "eligible": not why, "why": why}
    return rows


def cache_key(cfg: DictConfig, threads: int, bucket: int) -> str:
    """What the measured ranking depends on: the machine, the network, the workload, the load."""
    model = json.dumps(OmegaConf.to_container(cfg.model, resolve=True), sort_keys=True)
    return (f"{probe_cache.cpu_model()} | {cores()} cores | torch {torch.__version__} | "
            f"native bf16 {cpu_has_bf16()} | model {model} | loss {cfg.loss.name} | "
            f"precision {cfg.trainer.precision} | channels_last {cfg.fast.channels_last} | "
            f"{threads} threads | {bucket} cores busy elsewhere")


def _settings(cfg: DictConfig) -> tuple[str, object]:
    precision = str(cfg.trainer.precision)
    return PRECISION_ALIASES.get(precision, precision), cfg.fast.channels_last


def choose_training(cfg: DictConfig, frames, *, rule_precision: str, seed: int,
                    on_cpu: bool) -> tuple[TrainingChoice, dict]:
    """The run's training configuration and what records it (``metrics.json`` ``training_choice``).
    ``rule_precision``: hardware.resolve_precision's answer, kept off the CPU (CUDA's own rule)."""
    precision, channels_last = _settings(cfg)
    fixed_threads = bool(cfg.get("threads"))
    threads = int(cfg.threads) if fixed_threads else torch.get_num_threads()
    if not on_cpu or (precision != "auto" and channels_last != "auto" and fixed_threads):
        return TrainingChoice(rule_precision, resolve_channels_last(channels_last), threads,
                              "fixed", "as configured"), {"how": "fixed"}
    t0 = time.perf_counter()
    # threads given: only that count; else this process's threads, fewer beside busy cores
    elsewhere = 0.0 if fixed_threads else busy_cores_elsewhere()
    bucket = load_bucket(elsewhere)
    cands = candidates(precision, channels_last, threads, bucket, cpu_has_bf16())
    if len(cands) == 1:  # nothing to choose between: no probe
        p, cl, t = cands[0]
        return TrainingChoice(p, cl, t, "fixed", "the only candidate"), {
            "how": "fixed", "busy_cores_elsewhere": elsewhere, "load_bucket": bucket}
    key = cache_key(cfg, threads, bucket)
    file = probe_cache.cache_path(CACHE_FILE)
    cached = probe_cache.read_cache(file, WHAT).get(key)
    labels = [candidate_label(*c) for c in cands]
    hit = (isinstance(cached, dict) and isinstance(cached.get("candidates"), dict)
           and sorted(cached["candidates"]) == sorted(labels)
           and all(isinstance(r, dict) and {"fps", "eligible", "precision", "channels_last", "threads"}
                   <= set(r) for r in cached["candidates"].values()))
    if hit:
        rows = cached["candidates"]
    else:
        rows = probe(cfg, probe_batch(frames, int(cfg.model.batch_size)), cands, seed)
        cached = {"candidates": rows, "key": key, "probe_s": time.perf_counter() - t0,
                  "measured_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
        if any(r["eligible"] for r in rows.values()):
            probe_cache.write_cache(file, key, cached, WHAT)
    if not any(r["eligible"] for r in rows.values()):
        raise AnomalyzooError("no training configuration could be measured for precision=auto: "
                              + "; ".join(f"{k}: {r['why']}" for k, r in rows.items()),
                              key="trainer.precision")
    label, why = choose(rows)
    row = rows[label]
    choice = TrainingChoice(str(row["precision"]), bool(row["channels_last"]), int(row["threads"]),
                            "cached" if hit else "probed", why)
    log.info("training: %s, %s (%d cores busy elsewhere; timings %s %s)", label, why, bucket,
             "cached in" if hit else "measured now, cached in", file)
    return choice, {"how": choice.how, "choice": label, "why": why, "busy_cores_elsewhere": elsewhere,
                    "load_bucket": bucket, "candidates": rows, "key": key, "cache_file": str(file),
                    "measured_at": cached.get("measured_at"), "probe_s": cached.get("probe_s"),
                    "auto_s": time.perf_counter() - t0}


def save_choice(path: Path, choice: TrainingChoice) -> None:
    write_json(path, asdict(choice))


def load_choice(path: Path) -> TrainingChoice | None:
    """The choice a run made before it was interrupted; None if it wrote none."""
    if not path.is_file():
        return None
    saved = read_json_object(path, "the run's training choice")
    try:
        return TrainingChoice(str(saved["precision"]), bool(saved["channels_last"]),
                              int(saved["threads"]), "resumed",
                              f"the choice this run made first ({saved.get('how', '?')})")
    except (KeyError, TypeError, ValueError) as exc:
        raise AnomalyzooError(f"not a training choice ({exc})", path=path) from None
