# @package _global_
# Does the paper's residual long skip beat U-Net concatenation, or no long skip?
#   python -m anomalyzoo -m experiment=ablation_skip [data=cholec80] [seed=0]
# Everything else is the paper's model (resae); the table is written to
# <sweep dir>/summary.md when the sweep ends. Extra `key=a,b` sweeps multiply the grid.
defaults:
  - override /model: resae

hydra:
  sweeper:
    params:
      model.skip: none,residual,concat
      seed: 0,1,2

# Sweep cells use the paper's architecture at 64 px for 6 epochs, so that
# 3 seeds x 2 datasets fit a 2-core CPU in under an hour; drop these two lines
# (or override model.input_size=128 model.epochs=12) for full-size cells.
model:
  input_size: 64
  epochs: 6
