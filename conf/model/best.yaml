# model=best: the default detector of the bare `python -m anomalyzoo`. A detector preset, not a
# new network: MODELS['resae_lite'] (conf/model/resae_lite.yaml, the paper's residual
# autoencoder at 64 px) scored by SCORES['detail_ratio'] with THRESHOLDS['single'].
# Ingredients and why (the measured ablation is in README "Results"):
# - resae_lite: the paper's architecture at 64 px, so the bare run keeps its 5-minute budget;
#   the same detector at the paper's 128 px (`model=resae score=detail_ratio threshold=single`)
#   is not separably better (README "Results").
# - detail_ratio (anomalyzoo/scores.py): how much of the input's fine structure the
#   reconstruction lacks. Smoke, defocus and a blocked view remove detail, and the outside
#   of the body replaces it; RMSE instead falls under smoke and rises under camera_out, which
#   is why the paper needed a two-sided rule.
# - single: one threshold at the 99th percentile of calibration normals; the ratio rises
#   for every type, so no lower threshold is needed.
# A command-line score=/threshold= still wins over these two.
defaults:
  - resae_lite
  - override /score@_global_.score: detail_ratio
  - override /threshold@_global_.threshold: single
  - _self_
