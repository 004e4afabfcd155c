# Residual units with NO long skips -- as in the authors' released ROS code
# (which also uses a 3x3-conv shortcut and width 32; we keep the paper's
# identity shortcut so this differs from resae in the long skips only).
defaults:
  - resae
  - _self_
name: resae_noskip
skip: none
