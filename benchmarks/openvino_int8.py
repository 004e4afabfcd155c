"""Is OpenVINO's own int8 (NNCF post-training quantisation) worth a path, beside openvino_bf16
and the ONNX Runtime int8 path?

    PYTHONPATH=<where nncf is> python benchmarks/openvino_int8.py --run RUN [--budget-s 2]
                                                                  [--threads N] [--calib 64]

NNCF is not a dependency of anomalyzoo (it pulls scipy and scikit-learn): install it beside
the venv, e.g. ``pip install --target /tmp/nncf-lib nncf``. One markdown table from one run:
RUN's fp32 ONNX (the export's, else exported now) quantised by ``nncf.quantize`` on the run's
calibration normal frames (its non-quantised ops in f32), then for each path (eager fp32, the
reference; int8 on ONNX Runtime, quantised on the same frames; openvino_bf16 with native bf16
only; OpenVINO int8): median ms/frame at batch 1 and 16 over --budget-s each, the test split's
AUROC under the run's threshold policy, and each path's per-frame errors against eager's
(Pearson r, largest relative difference). Threads: the stream's (cores - 1) unless given.
"""
from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # as `python -m anomalyzoo` does, before torch

import argparse
import importlib.util
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch
from torchmetrics.functional.classification import binary_auroc

from anomalyzoo.data import build_splits
from anomalyzoo.data.preprocess import to_input
from anomalyzoo.deploy.model import ERROR, load_deployed
from anomalyzoo.deploy.paths import fp32_onnx, openvino_compiled, openvino_reconstruct, path_threads
from anomalyzoo.deploy.predictor import Predictor
from anomalyzoo.hardware import cores, cpu_has_bf16, stream_threads
from anomalyzoo.runs.rundir import RunDir
from common.measure import cpu_name, timed

BATCHES = (1, 16)
NNCF_INT8 = "openvino int8 (NNCF)"


def nncf_int8_predictor(model, onnx_file: Path, calib: np.ndarray, threads: int) -> Predictor:
    """``onnx_file`` quantised by NNCF on ``calib`` (uint8 [N, S, S, 3] normal frames) and
    compiled for OpenVINO's CPU plugin as the openvino paths are (latency hint, threads)."""
    import nncf
    import openvino

    dataset = nncf.Dataset(list(calib), lambda image: to_input(image[None]).numpy())
    quantized = nncf.quantize(openvino.Core().read_model(str(onnx_file)), dataset,
                              subset_size=len(calib))
    reconstruct = openvino_reconstruct(openvino_compiled(quantized, threads, bf16=False))
    return Predictor(NNCF_INT8, {ERROR: model.score_fn}, reconstruct=reconstruct, clip=model.clip)


def split_errors(predict: Predictor, frames: np.ndarray) -> np.ndarray:
    return np.concatenate([predict.images(frames[i:i + 16]).errors[ERROR]
                           for i in range(0, len(frames), 16)])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--run", required=True, type=Path, help="a training run directory (its test split "
                                                             "gives the AUROC)")
    ap.add_argument("--threads", type=int, default=None, help="intra-op threads (default: cores - 1)")
    ap.add_argument("--budget-s", type=float, default=2.0, help="timing budget per path and batch")
    ap.add_argument("--calib", type=int, default=64, help="calibration frames NNCF quantises on")
    args = ap.parse_args()
    if importlib.util.find_spec("nncf") is None:  # before minutes of other work
        sys.exit("error: this benchmark needs NNCF: pip install --target /tmp/nncf-lib nncf, "
                 "then PYTHONPATH=/tmp/nncf-lib")
    threads = stream_threads(args.threads)
    torch.set_num_threads(threads)
    model = load_deployed(args.run)
    split = build_splits(RunDir.open(args.run).config().data)["test"]
    frames, labels = np.asarray(split.frames), torch.as_tensor(split.labels)
    art = model.artifacts_for("int8")  # the calibration frames, loaded once for both int8s
    calib = art.calib_images[np.linspace(0, len(art.calib_images) - 1,
                                         min(args.calib, len(art.calib_images))).astype(int)]
    model = replace(model, artifacts=replace(art, calib_images=calib))
    predictors = {path: model.predictor(path, path_threads(args.threads, path))
                  for path in ("eager", "int8") + (("openvino_bf16",) if cpu_has_bf16() else ())}
    predictors[NNCF_INT8] = nncf_int8_predictor(model, fp32_onnx(model.artifacts), calib, threads)

    rows, reference = [], None
    for name, predict in predictors.items():
        errors = split_errors(predict, frames)
        reference = errors if reference is None else reference
        auroc = float(binary_auroc(torch.as_tensor(model.policy.score(errors)), labels))
        ms = {}
        for batch in BATCHES:
            images = frames[np.arange(batch) % len(frames)]
            ms[batch] = timed(lambda: predict.images(images), args.budget_s)[0] / batch * 1e3
        rows.append((name, ms, auroc, float(np.corrcoef(errors, reference)[0, 1]),
                     float(np.max(np.abs(errors - reference) / np.maximum(np.abs(reference), 1e-9)))))
        print(f"# {rows[-1]}", file=sys.stderr, flush=True)

    base = dict((r[0], r[1]) for r in rows)["int8"]
    print(f"Machine: {cpu_name()}, {cores()} cores, {threads} threads, native bf16: {cpu_has_bf16()}; "
          f"{model.model_name} {model.image_size}px from {args.run}, {len(frames)} test frames, "
          f"{len(calib)} calibration frames")
    print()
    print("| path | b1 ms/frame | b16 ms/frame | b16 vs ORT int8 | AUROC | error r vs eager | "
          "max rel. error diff |")
    print("|---|---|---|---|---|---|---|")
    for name, ms, auroc, r, dev in rows:
        print(f"| {name} | {ms[1]:.3f} | {ms[16]:.3f} | {base[16] / ms[16]:.2f}× | {auroc:.4f} | "
              f"{r:.5f} | {dev:.1e} |")


if __name__ == "__main__":
    main()
