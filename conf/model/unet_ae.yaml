# U-Net-style autoencoder: the same residual stages as resae, but long skips
# *concatenate* (then a 1x1 conv) instead of adding (Ronneberger et al. 2015).
defaults:
  - resae
  - _self_
name: unet_ae
skip: concat
