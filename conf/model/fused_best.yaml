# model=fused_best: a candidate default, the three families that each see what the others miss
# (models/fused.py), trained by one command into the run's members/:
# - best: the paper's autoencoder at 64 px scored by detail_ratio (smoke, haze, defocus,
#   a blocked view: the loss of fine structure);
# - feature_gauss: ImageNet features + a Gaussian (a view that is not surgery: the scope out
#   of the body, sharp or blurred; a new patient's anatomy stays normal);
# - colorhist: colour histograms + a Gaussian (colour shifts: blood).
# Each member's error becomes a robust z on the calibration normals; the largest decides.
defaults:
  - fused
  - _self_
input_size: 128
members:
  - {model: best}
  - {model: feature_gauss}
  - {model: colorhist}
rule: max_z
