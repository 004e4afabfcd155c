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
