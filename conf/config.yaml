# anomalyzoo's root config. Every group below selects one registered component
# by name: `model=resae` -> conf/model/resae.yaml -> MODELS['resae'] in
# anomalyzoo/models/zoo.py. Overrides: `python -m anomalyzoo model=unet_ae loss=ssim`.
# Every number's allowed range: anomalyzoo/ranges.py (the table in docs/reliability.md).
defaults:
  - data: saras
  - loss: rmse
  - score: rmse              # the paper's score and rule; a detector preset (model=best) overrides
  - threshold: dual          # both, so these two come before the model
  - model: best              # the default detector (conf/model/best.yaml); `model=resae` is the paper's
  - trainer: default
  - stream: default
  - infer: default
  - export: default
  - _self_
  - optional experiment: null  # last: an experiment overrides this file's own keys too (e.g. checkpoint)

task: fit          # fit (anomalyzoo/engine/fit.py) | test (anomalyzoo/engine/reevaluate.py) | generate (anomalyzoo/data/generate_task.py) | stream (anomalyzoo/stream/task.py) | export (anomalyzoo/deploy/export_task.py) | dashboard (anomalyzoo/dashboard/replay.py)
seed: 0            # seeds python/numpy/torch and dataloader workers; recorded in metrics.json
threads: null      # torch and ONNX Runtime intra-op threads, every task; null = all cores (a fit on a CPU: all, or fewer when other processes keep cores busy, measured: engine/train_auto.py; task=stream: torch paths all but the decoder's core, ONNX Runtime its own pool; the CLI sets OMP_WAIT_POLICY=PASSIVE unless set). 1 per job for parallel sweeps
from_run: null     # task=test: the finished run directory to re-evaluate
source: null       # task=stream: a video file, or a camera index (0, 1, ...)
run: null          # task=dashboard: the run or stream directory to show
run_dir: ${hydra:runtime.output_dir}
resume: false      # task=fit: continue the run in run_dir from checkpoints/last.ckpt (same config;
                   # max_epochs may grow). Without it, every task refuses a run_dir holding a run

bootstrap:          # 95 % intervals on every metric, from resampling whole test videos (anomalyzoo/report/bootstrap.py)
  resamples: 1000   # 0 = no intervals
  seed: 0
  level: 0.95
checkpoint:
  # The paper keeps "the epoch delivering the lowest reconstruction error on
  # average over the training samples": the mean RMSE, whatever the score
  # (train/error_mean is the score's mean; val/... use calibration normals instead).
  monitor: train/rmse

fast:
  channels_last: auto   # auto: measured with trainer.precision=auto (engine/train_auto.py); true/false to force
  val_stride: 5         # each epoch's validation (val/ curves; a diagnostic: best.ckpt follows train/rmse) scores every 5th calibration frame; 1 = all

hydra:
  job:
    chdir: false
  run:
    dir: outputs/${now:%Y-%m-%d}/${now:%H-%M-%S}
  sweep:
    dir: multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra:job.num}
  callbacks:
    sweep_summary:  # summary.csv/.md/.png in the sweep dir when a multirun ends
      _target_: anomalyzoo.sweep.callback.SweepSummary
