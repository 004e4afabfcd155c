"""Which way does each anomaly type move the model's error, and how far?

Real Cholec80 footage shows the directions a stand-in must reproduce: cautery
haze LOWERS the per-frame RMSE of the paper's skip autoencoder and camera-out
RAISES it (docs/synthetic.md gives the figures). This script trains the paper's model on a
synthetic set (or reads a finished run's errors.npz) and prints, per anomaly
type, the effect on the stored score against the normal frames of the test
videos:

- ``d``: Cohen's d, (mean_type - mean_normal) / pooled std; > 0 raises the error;
- ``AUROC``: one-sided, P(error of a type frame > error of a normal frame); < 0.5 lowers it;
- ``|AUROC|``: max(AUROC, 1 - AUROC), what a two-sided score could reach;
- ``d in-video``: the same d against the normal frames of the same test videos only,
  which removes the between-video offset of the normal error;
- with ``--paired`` (or ``--paired-types T ...``), per type the mean relative change of the
  error against the *same* frame re-rendered without the anomaly, and the share of frames
  it raises: the effect itself, free of which videos the spans fell in.

It also prints the between-video spread of the normal error (std of per-video
means over the pooled within-video std) for the calibration and test normals.

    python benchmarks/anomaly_direction.py --run RUN_DIR [--score rmse] [--paired]
    python benchmarks/anomaly_direction.py --out /tmp/dir [--model resae] [--epochs 12]
        [--seed 0] [--size 426x240] [--frames 150] [--test-frames 390]
        [--normal-videos 8] [--test-videos 4] [--stride 2] [--set OVERRIDE ...]

The training mode runs what ``python -m anomalyzoo model=... data=cholec80`` runs, with the
given ``data.synthetic.*`` parameters and a cache under ``--out``, so the same arguments
give the same data and the same comparison before and after a generator change (the
cache key holds the generator's version, so a changed generator renders afresh).
"""
from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.runs.rundir import RunDir
from anomalyzoo.vocabulary import NORMAL
from common.measure import cpu_name


def auroc(positive: np.ndarray, negative: np.ndarray) -> float:
    """P(a positive > a negative), ties counting one half (the Mann-Whitney U / n1 n2)."""
    both = np.concatenate([positive, negative])
    order = np.argsort(both, kind="mergesort")
    ranks = np.empty(len(both), np.float64)
    sorted_values = both[order]
    # average ranks over ties
    starts = np.r_[0, np.flatnonzero(np.diff(sorted_values)) + 1]
    ends = np.r_[starts[1:], len(both)]
    for s, e in zip(starts, ends):
        ranks[order[s:e]] = 0.5 * (s + e - 1) + 1
    n1, n0 = len(positive), len(negative)
    return float((ranks[:n1].sum() - n1 * (n1 + 1) / 2) / (n1 * n0))


def cohens_d(a: np.ndarray, b: np.ndarray) -> float:
    """(mean a - mean b) over the pooled standard deviation."""
    na, nb = len(a), len(b)
    pooled = np.sqrt(((na - 1) * a.var(ddof=1) + (nb - 1) * b.var(ddof=1)) / (na + nb - 2))
    return float((a.mean() - b.mean()) / (pooled + 1e-12))


def spread(errors: np.ndarray, videos: np.ndarray) -> tuple[float, float]:
    """(std of per-video means, pooled within-video std)."""
    means, within = [], []
    for v in np.unique(videos):
        e = errors[videos == v]
        means.append(e.mean())
        within.append(e - e.mean())
    return float(np.std(means)), float(np.concatenate(within).std())


def direction_table(errors: np.ndarray, types: np.ndarray, videos: np.ndarray) -> list[dict]:
    normal = types == NORMAL
    rows = []
    for kind in sorted(set(types.tolist()) - {NORMAL}):
        sel = types == kind
        in_videos = normal & np.isin(videos, np.unique(videos[sel]))
        a = auroc(errors[sel], errors[normal])
        rows.append({"type": kind, "frames": int(sel.sum()),
                     "mean": float(errors[sel].mean()), "d": cohens_d(errors[sel], errors[normal]),
                     "auroc": a, "two_sided": max(a, 1 - a),
                     "d_in_video": cohens_d(errors[sel], errors[in_videos])})
    return rows


def decode(path: Path, stride: int, version: int) -> list:
    """Every stride-th frame, by the decoder the preprocessing version names (data/video.py)."""
    from anomalyzoo.data.preprocess import uses_pyav
    from anomalyzoo.data.video import iter_frames

    return [frame for _, frame in iter_frames(path, stride, pyav=uses_pyav(version))]


def paired_effects(run: RunDir, score: str, types: list[str] | None = None) -> list[dict]:
    """Each anomalous frame's error minus the error of the *same* frame rendered without the
    anomaly (the generator is deterministic and draws its effects last, so dropping them
    leaves tissue, camera and tools unchanged). Both renderings go through the mp4 codec.

    This removes the between-video offset of the normal error, which dominates the unpaired
    d with few test videos. The test videos are re-rendered from the run's synthetic
    parameters, with ``types`` instead of the run's anomaly types if given, by the
    generator as it is now: only synthetic runs, and the model is the run's.
    """
    from anomalyzoo.data.preprocess import preprocess_frame, recorded_version
    from anomalyzoo.data.sources.roots import synthetic_params
    from anomalyzoo.data.synthetic.params import resolve
    from anomalyzoo.data.synthetic.render import STYLES, Scene
    from anomalyzoo.data.synthetic.writer import plan_jobs
    from anomalyzoo.deploy.predictor import predictor
    from anomalyzoo.engine.build import load_system
    from anomalyzoo.engine.test_stage import score_functions
    from anomalyzoo.registry import load_all

    load_all()  # plugin models and scores register before the run's network is built
    trained = run.trained_from()  # a task=test directory: the run that holds the network
    cfg = trained.config()
    layout = str(cfg.data.name)
    params = synthetic_params(cfg.data)
    if types:
        params["types"] = list(types)
    jobs = [j for j in plan_jobs(layout, resolve(layout, params)) if j.spans]
    stride, size = int(cfg.data.stride), int(cfg.model.input_size)
    version = recorded_version(cfg.data)  # the frames as the run was trained on them
    # the stored scores: every built-in one, and the run's own under its key (errors.npz's keys)
    fns = {**score_functions(cfg), **score_functions(run.config())}
    if score not in fns:
        raise AnomalyzooError(f"no score '{score}' to recompute; stored ones: {', '.join(fns)}",
                              key="--score")
    system = load_system(run).eval()  # weights_only: a shared run directory cannot run code
    predict = predictor(system.net, "32-true", "eager", {score: fns[score]})  # fp32, on the CPU

    def errors(scene: Scene, path: Path) -> np.ndarray:
        writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), scene.fps,
                                 scene.frame_size)
        for frame in scene.frames():
            writer.write(frame.image)
        writer.release()
        images = np.stack([preprocess_frame(f, size, version) for f in decode(path, stride, version)])
        return np.concatenate([predict.images(images[i:i + 64]).errors[score]
                               for i in range(0, len(images), 64)])

    diffs: dict[str, list[np.ndarray]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for job in jobs:
            def scene() -> Scene:
                return Scene(job.seed, STYLES[job.style], job.frame_size, job.fps, job.n_frames,
                             list(job.spans), job.intensity)
            with_anomaly = errors(scene(), Path(tmp) / "anomaly.mp4")
            clean_scene = scene()
            clean_scene.effects = []
            clean = errors(clean_scene, Path(tmp) / "clean.mp4")
            index = np.arange(0, job.n_frames, stride)
            for span in job.spans:
                sel = (index >= span.start) & (index <= span.end)
                diffs.setdefault(span.type, []).append((with_anomaly - clean)[sel] / clean[sel])
    return [{"type": kind, "frames": len(np.concatenate(parts)),
             "change": float(np.concatenate(parts).mean()),
             "raised": float((np.concatenate(parts) > 0).mean())}
            for kind, parts in sorted(diffs.items())]


def report(run_dir: Path, score: str | None, paired: bool, paired_types: list[str] | None) -> None:
    run = RunDir.open(run_dir)
    if score is None:
        score = run.metrics()["score"]
    store = run.errors()
    test, meta = store.errors("test", score), store.meta("test")
    calib, cal_meta = store.errors("calib", score), store.meta("calib")
    types, videos = meta["types"].astype(str), meta["videos"].astype(str)
    normal = types == NORMAL
    cfg = run.config()
    print(f"run {run_dir}: model={cfg.model.name} data={cfg.data.name} score={score}")
    print(f"normal test frames: {int(normal.sum())}, mean {test[normal].mean():.4f}, "
          f"std {test[normal].std():.4f}")
    for name, e, v in (("calib", calib, cal_meta["videos"].astype(str)),
                       ("test normal", test[normal], videos[normal])):
        between, within = spread(e, v)
        print(f"{name:>12}: between-video std {between:.4f}, within-video std {within:.4f}, "
              f"ratio {between / (within + 1e-12):.2f}")
    a = auroc(test[~normal], test[normal])
    print(f"all anomalies: one-sided AUROC {a:.3f}, two-sided {max(a, 1 - a):.3f}\n")
    print("| type | frames | mean error | d | AUROC (one-sided) | max(AUROC, 1-AUROC) | "
          "d in-video | direction |")
    print("|---|---|---|---|---|---|---|---|")
    for r in direction_table(test, types, videos):
        way = "raises" if r["d"] > 0.2 else "lowers" if r["d"] < -0.2 else "~none"
        print(f"| {r['type']} | {r['frames']} | {r['mean']:.4f} | {r['d']:+.2f} | {r['auroc']:.3f} | "
              f"{r['two_sided']:.3f} | {r['d_in_video']:+.2f} | {way} |")
    if paired:
        print("\npaired: each anomalous frame against the same frame rendered without the anomaly")
        print("| type | frames | mean relative change of the error | share of frames raised |")
        print("|---|---|---|---|")
        for r in paired_effects(run, score, paired_types):
            print(f"| {r['type']} | {r['frames']} | {100 * r['change']:+.1f} % | {r['raised']:.2f} |")


def train(args) -> Path:
    """Compose the config as ``python -m anomalyzoo`` would and run it in this process.

    In-process because the command line refuses ``+data.synthetic.width=...``
    (tasks.check_added_keys treats every added data key as a typo), and the
    generator's size parameters are not all listed in the data configs.
    """
    from anomalyzoo.config import compose
    from anomalyzoo.tasks import run

    out = Path(args.out)
    run_dir = out / f"{args.model}-seed{args.seed}-e{args.epochs}"
    w, h = (int(v) for v in args.size.split("x"))
    # the generator keys the layout's data config lists (set) and those it does not (added: +)
    listed = compose([f"data={args.layout}"]).data.get("synthetic") or {}
    # Every size is pinned here, so a change of the layout's defaults elsewhere does not
    # move this benchmark's numbers: the last 2 normal videos calibrate.
    n, t = args.normal_videos, args.test_videos
    synthetic = {"seed": args.seed, "width": w, "height": h, "frames": args.frames,
                 "test_frames": args.test_frames, "normal_videos": n, "test_videos": t,
                 "workers": args.workers}
    if args.layout == "cholec80":
        names = [f"video{k:02d}" for k in range(1, n + t + 1)]
    else:
        names = ([f"clip_{k:02d}" for k in range(1, n + 1)]
                 + [f"test_{k:02d}" for k in range(1, t + 1)])
    splits = {"train": names[:n - 2], "calib": names[n - 2:n], "test": names[n:]}
    split_overrides = ([f"data.splits.{k}=[{','.join(v)}]" for k, v in splits.items()]
                       if args.layout == "cholec80" else ["data.calib_videos=2"])
    overrides = [f"model={args.model}", f"data={args.layout}", f"model.epochs={args.epochs}",
                 *(f"{'' if k in listed else '+'}data.synthetic.{k}={v}" for k, v in synthetic.items()),
                 *split_overrides, f"data.stride={args.stride}",
                 f"data.cache_dir={args.cache_dir or out / 'cache'}", f"seed={args.train_seed}",
                 "trainer.enable_progress_bar=false", f"run_dir={run_dir}", *args.set]
    print("overrides: " + " ".join(overrides))
    cfg = compose(overrides)
    start = time.perf_counter()
    run(cfg)
    print(f"generated, trained and evaluated in {time.perf_counter() - start:.0f} s\n")
    return run_dir


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", type=Path, help="a finished run directory (skips training)")
    ap.add_argument("--score", help="stored score key; default: the run's own")
    ap.add_argument("--out", default="/tmp/anomaly_direction", help="where to train (no --run)")
    ap.add_argument("--cache-dir", help="frame cache and synthetic copies; default: OUT/cache")
    ap.add_argument("--model", default="resae")
    ap.add_argument("--layout", default="cholec80", choices=("cholec80", "saras"))
    ap.add_argument("--epochs", type=int, default=12, help="12: at 6 the model has not learned colour yet")
    ap.add_argument("--seed", type=int, default=0, help="dataset seed")
    ap.add_argument("--train-seed", type=int, default=0)
    ap.add_argument("--size", default="426x240", help="synthetic frame size WxH")
    ap.add_argument("--frames", type=int, default=150, help="frames per normal video")
    ap.add_argument("--test-frames", type=int, default=390, help="frames per test video")
    ap.add_argument("--normal-videos", type=int, default=8, help="normal videos (last 2 calibrate)")
    ap.add_argument("--test-videos", type=int, default=4)
    ap.add_argument("--stride", type=int, default=2)
    ap.add_argument("--paired", action="store_true",
                    help="also re-render the test videos without their anomalies (synthetic runs)")
    ap.add_argument("--paired-types", nargs="*",
                    help="anomaly types of the re-rendered test videos (default: the run's)")
    ap.add_argument("--workers", type=int, default=2, help="generator processes")
    ap.add_argument("--set", nargs="*", default=[], help="extra Hydra overrides")
    args = ap.parse_args()
    print(f"Machine: {cpu_name()}, {os.cpu_count()} cores, Python {platform.python_version()}")
    try:
        run_dir = args.run if args.run else train(args)
        report(run_dir, args.score, args.paired or bool(args.paired_types), args.paired_types)
    except AnomalyzooError as exc:
        raise SystemExit(f"error: {exc}") from None


if __name__ == "__main__":
    main()
