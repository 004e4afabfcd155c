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
