# @package _global_
# Every zoo model on one dataset, same train/calibrate/test path and threshold:
#   python -m anomalyzoo -m experiment=zoo [data=cholec80] [seed=0]
# (colorhist and the pretrained-feature models feature_gauss, padim, patchcore are fitted in
# closed form; trainer.* does not apply to them. model=fused needs member runs: see
# benchmarks/detector_protocol.py.)
hydra:
  sweeper:
    params:
      model: resae,resae_noskip,unet_ae,conv_ae,vae,memae,colorhist,feature_gauss,padim,patchcore
      seed: 0,1,2

# Sweep cells use the paper's architecture at 64 px for 6 epochs, so that
# 3 seeds x 2 datasets fit a 2-core CPU in under an hour; drop these two lines
# (or override model.input_size=128 model.epochs=12) for full-size cells.
model:
  input_size: 64
  epochs: 6
