# @package hydra.launcher
# Local parallel runs through Hydra's joblib launcher:
#   python -m anomalyzoo -m experiment=zoo hydra/launcher=local [hydra.launcher.n_jobs=4]
# joblib's loky workers limit each run's torch/OpenMP threads to cores // n_jobs,
# so n_jobs runs share the machine instead of oversubscribing it.
# (`hydra/launcher=joblib` is the plugin's own config: n_jobs=-1, one run per core.)
defaults:
  - joblib

n_jobs: 2
