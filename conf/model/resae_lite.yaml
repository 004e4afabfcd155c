# The default detector's network (model=best, the bare `python -m anomalyzoo`): the paper's resae architecture
# at 64x64 input, so a full train-calibrate-test run fits in ~5 minutes on a
# 2-core CPU. MODELS['resae_lite'] -- same builder as resae.
defaults:
  - resae
  - _self_
name: resae_lite
input_size: 64
epochs: 20
