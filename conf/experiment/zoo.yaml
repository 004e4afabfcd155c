# @package _global_
# Every zoo model on one dataset, same train/calibrate/test path and threshold:
#   python -m anomalyzoo -m experiment=zoo [data=cholec80] [seed=0]
# (colorhist is fitted in closed form; trainer.* does not apply to it.)
hydra:
  sweeper:
    params:
      model: resae,resae_noskip,unet_ae,conv_ae,vae,memae,colorhist
      seed: 0,1,2
