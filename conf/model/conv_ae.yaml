# Plain convolutional autoencoder in the style of Hasan et al. 2016 (the field's
# classic baseline). Simplified: same stage layout as resae but plain conv+BN+ReLU
# units (no residual shortcut) and no long skips; Hasan et al. used
# 227x227 grey temporal cuboids, we use single RGB frames.
defaults:
  - resae
  - _self_
name: conv_ae
skip: none
encoder:
  unit: plain
