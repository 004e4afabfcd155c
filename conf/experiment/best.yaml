# @package _global_
# experiment=best is model=best (conf/model/best.yaml), the bare run's default detector:
#   python -m anomalyzoo experiment=best data=cholec80
defaults:
  - override /model: best
