# @package _global_
# Does RMSE (the paper's criterion) beat MSE, L1 or SSIM as the training loss?
#   python -m anomalyzoo -m experiment=ablation_loss [data=cholec80] [seed=0]
# The anomaly score stays score=rmse, so only training changes; every built-in
# score is stored in errors.npz, so `task=test from_run=DIR score=ssim` compares scores too.
defaults:
  - override /model: resae

hydra:
  sweeper:
    params:
      loss: rmse,mse,l1,ssim
      seed: 0,1,2

# Sweep cells use the paper's architecture at 64 px for 6 epochs, so that
# 3 seeds x 2 datasets fit a 2-core CPU in under an hour; drop these two lines
# (or override model.input_size=128 model.epochs=12) for full-size cells.
model:
  input_size: 64
  epochs: 6
