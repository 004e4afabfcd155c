# @package _global_
# The best detector measured so far (an interim choice; the issue that asks for the best
# detector on every anomaly type is open):
#   python -m anomalyzoo experiment=best [data=saras]
# The paper's network (resae) trained as the paper trains it, but scored with the detail
# ratio (anomalyzoo/scores.py: how much of the input's fine structure the reconstruction
# lacks, which smoke, defocus and blocked views remove and camera_out replaces) and one
# threshold at the 99th percentile of calibration normals.
# Why these: chosen among benchmarks/select_detector.py's candidates on synthetic SARAS data
# seed 0 (detail_ratio/single 0.906 [0.854, 0.948] against rmse/dual 0.688 [0.599, 0.780]),
# then confirmed once on data seed 1, never looked at while choosing: 0.882 [0.850, 0.917]
# against rmse/dual 0.633 [0.523, 0.746]. Not yet shown: Cholec80's bleeding, which no
# autoencoder score detects (AUROC 0.42-0.55); an ablation of each ingredient.
defaults:
  - override /model: resae
  - override /score: detail_ratio
  - override /threshold: single

# The best epoch is the paper's: the lowest training loss (RMSE). Monitoring the detail ratio
# instead kept an early, blurry epoch (calibration RMSE 28 against 5): 0.849 [0.79, 0.91] on
# data seed 0; with this line the run gives 0.906 [0.85, 0.95] (2 min 56 s, AMX, bf16).
checkpoint:
  monitor: train/loss_epoch
