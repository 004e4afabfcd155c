"""Settings that fit their range but not this machine: refused before any work, with the estimate.

``check_ranges`` (anomalyzoo/ranges.py) holds every number to a range that is the same on
every machine. Some settings inside their range still ask for more memory than the machine
has (a million memory slots of 4096 channels, a stream batch of 10**8 frames), or more cores
than it has. ``check_machine(cfg)`` runs in ``anomalyzoo.tasks.run`` right after
``check_ranges``: a size whose estimate exceeds the machine's memory stops the command with
one line naming the key, the estimate and the memory; ``threads`` above the cores is capped,
with a warning (``data.num_workers`` is capped where its loaders are made, engine/datamodule.py).

The estimates are cheap lower bounds: the network is built on torch's ``meta`` device, which
allocates nothing, and batches count only the tensors that must exist at once (the stream
warms up on one full batch). A run they let through may still run out of memory later. One
is a bound of what was asked rather than of what runs: a training batch larger than its
split holds only the split, which is not known before the data is read; such a batch size
is taken for a mistake. A task that runs a stored run's model (test, stream, export,
dashboard) is sized by the run's own config, not the command's ``model.*``: only the stream
batch is estimated there, at the smallest frame any run can have.
"""
from __future__ import annotations

import logging
import warnings

import torch
from omegaconf import DictConfig, OmegaConf, open_dict

from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.hardware import at_most_cores, cores, frame_bytes, gib, machine_memory, stream_batch_bytes
from anomalyzoo.ranges import CLOSED_FORM, RANGES, RUN_MODEL_TASKS

log = logging.getLogger(__name__)

# weights, their gradients and Adam's two moments (engine/system.py): what a fit holds
TRAINED_COPIES = 4
# a model whose network is other runs' (its members are finished runs, built from their files)
BUILT_FROM_RUNS = ("fused",)
# model settings that size the run, not the network: never the cause of a network too large
NOT_NETWORK = ("model.batch_size", "model.epochs")
# the smallest input size a run can have been trained at: its range's low end
_SMALLEST_FRAME = int(next(r.low for r in RANGES if r.key == "model.input_size"))


def network_size(model_cfg) -> tuple[int, int]:
    """(parameters, bytes of parameters and buffers) of the network ``model_cfg`` names,
    built on the meta device: the arithmetic of every layer, and not a byte allocated."""
    from anomalyzoo.models.zoo import build_network

    with torch.device("meta"), warnings.catch_warnings():
        # a pretrained backbone's weights load as no-ops into meta tensors, each with a warning
        warnings.simplefilter("ignore", UserWarning)
        net = build_network(model_cfg)
    params = sum(p.numel() for p in net.parameters())
    held = sum(t.numel() * t.element_size() for t in [*net.parameters(), *net.buffers()])
    return params, held


def _network_bytes(model_cfg, trained: bool) -> tuple[int, int] | None:
    """(parameters, bytes a fit of the network holds), or None when no estimate is made."""
    try:
        params, held = network_size(model_cfg)
    except AnomalyzooError:
        raise  # the builder's own refusal: one line, before any work
    except Exception as exc:  # noqa: BLE001 - the real build names what is wrong; never refuse here
        log.debug("no estimate of model %s on the meta device: %s", model_cfg.get("name"), exc)
        return None
    return params, held * (TRAINED_COPIES if trained else 1)


def _int_leaves(node, prefix: str) -> list[str]:
    keys = []
    for k, v in node.items():
        key = f"{prefix}.{k}"
        if isinstance(v, DictConfig):
            keys += _int_leaves(v, key)
        elif isinstance(v, int) and not isinstance(v, bool):
            keys.append(key)
    return keys


def _largest_cause(model_cfg, trained: bool, need: int) -> str:
    """The model key whose reduction to 1 shrinks the estimate the most: the one to name."""
    best, best_need = "model", need
    for key in (k for k in _int_leaves(model_cfg, "model") if k not in NOT_NETWORK):
        trial = OmegaConf.to_container(model_cfg, resolve=True)
        node = trial
        *parents, leaf = key.split(".")[1:]
        for part in parents:
            node = node[part]
        if node[leaf] <= 1:
            continue
        node[leaf] = 1
        try:  # a trial the builder refuses (input_size 1 at depth 4) names nothing
            smaller = _network_bytes(OmegaConf.create(trial), trained)
        except AnomalyzooError:
            continue
        if smaller is not None and smaller[1] < best_need:
            best, best_need = key, smaller[1]
    return best


def _select(cfg, key: str):
    return OmegaConf.select(cfg, key, default=None)


def estimates(cfg) -> list[tuple[str, object, int, str]]:
    """(key, value, bytes, what for) of every size ``cfg`` sets that can be estimated now."""
    out = []
    model = cfg.get("model")
    task = str(cfg.get("task", "fit"))
    stream_batch = _select(cfg, "stream.batch_size")
    if not isinstance(stream_batch, int) or isinstance(stream_batch, bool):
        stream_batch = None  # auto
    if task in RUN_MODEL_TASKS:
        # the task runs a stored run's model (its config.yaml), not the command's default, so
        # no estimate is sized by the command's model.* (as check_ranges(own_model=False)
        # leaves the rules tied to it): the stream batch is bounded here by the smallest frame
        # a run's model.input_size admits, and at the run's own size by the stream once it has
        # loaded the run (hardware.check_stream_batch)
        if stream_batch is not None:
            out.append(("stream.batch_size", stream_batch,
                        stream_batch_bytes(stream_batch, _SMALLEST_FRAME, 1),
                        f"one batch and its queue even of {_SMALLEST_FRAME} px frames"))
        return out
    trained = model is not None and str(model.get("name")) not in CLOSED_FORM
    if (model is not None and task == "fit"
            and str(model.get("name")) not in BUILT_FROM_RUNS):
        estimate = _network_bytes(model, trained)
        if estimate is not None:
            params, need = estimate
            what = (f"{params:,} weights, their gradients and the optimiser's two moments"
                    if trained else "the fitted statistics")
            key = _largest_cause(model, trained, need) if need > machine_memory() else "model"
            out.append((key, _select(cfg, key), need, what))
    size = int(_select(cfg, "model.input_size") or 1)
    length = int(_select(cfg, "model.clip.length") or 1)
    batch = _select(cfg, "model.batch_size")
    if isinstance(batch, int):
        out.append(("model.batch_size", batch, batch * frame_bytes(size, length),
                    "one batch of input and output frames"))
    if stream_batch is not None:
        out.append(("stream.batch_size", stream_batch, stream_batch_bytes(stream_batch, size, length),
                    f"one batch and its queue of {size} px frames"))
    return out


def check_machine(cfg) -> None:
    """Refuse a size that would need more memory than this machine has, naming the key and
    the estimate; cap ``threads`` to the cores, with a warning. ``cfg`` has passed
    ``check_ranges``."""
    threads = cfg.get("threads")
    if isinstance(threads, int) and threads > cores():
        # more intra-op threads than cores never speed a run and make OpenMP's workers take
        # turns; a sweep written for a bigger machine should still run here, so cap, not refuse
        with open_dict(cfg):
            cfg.threads = at_most_cores("threads", threads)
    memory = machine_memory()
    for key, value, need, what in estimates(cfg):
        if need > memory:
            raise AnomalyzooError(f"{key}={value} would need ~{gib(need)} for {what}; this "
                                  f"machine has {gib(memory)}", key=key)
