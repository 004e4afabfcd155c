# @package _global_
# How much of the paper-vs-here gap is data size? The paper model and its no-skip
# variant trained on 6, 16, 32 and 65 normal videos of the paper-scale synthetic
# Cholec80 set (data=cholec80_paper: one set generated once, the same 8 calibration and
# 16 test videos for every cell; only the training prefix grows):
#   python -m anomalyzoo -m experiment=data_size
#   python benchmarks/data_size.py <sweep dir>   # + detail_ratio/single, spreads, one table
# The cells use the paper's architecture at 64 px for 12 epochs (the other sweeps use 64 px,
# 6 epochs; 12 because an under-trained model's error follows brightness rather than detail:
# docs/synthetic.md), so 8 cells fit a 2-core CPU in about an hour; drop the two lines below
# for 128 px. Bigger cells also take more gradient steps, as "more data" does in practice.
defaults:
  - override /data: cholec80_paper
  - override /model: resae

hydra:
  sweeper:
    params:
      model: resae,resae_noskip
      data.splits.train: choice([video01..video06],[video01..video16],[video01..video32],[video01..video65])

model:
  input_size: 64
  epochs: 12
