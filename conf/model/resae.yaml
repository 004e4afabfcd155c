# The paper's deep residual autoencoder (Samuel & Cuzzolin), MODELS['resae'] in
# anomalyzoo/models/zoo.py -> Autoencoder(ENCODERS['conv_stages'], DECODERS['conv_stages'],
# SKIPS['residual']).
#
# Stated by the paper: 128x128 input; residual units of three conv layers with
# BN + ReLU, H(x) = F(x) + x; units stacked symmetrically in encoder and
# decoder; additive long skips from shallow encoder layers to the matching
# deep decoder layers (Eq. 1, Y_L = X_l + f_L(X_L)); Adam, lr 1e-3, batch 64;
# the epoch with the lowest mean training reconstruction error is kept.
#
# Where the paper is vague, we chose:
# - widths/depth: not given. 4 stride-2 stages of 16-32-64-128 channels
#   (128 -> 8x8), one residual unit each: ~0.69 GFLOP/frame, trainable on a
#   2-core CPU in minutes. The authors' released ROS code uses width 32 and 5
#   blocks with a 3x3-conv shortcut instead of identity, and NO long skips
#   (that is model=resae_noskip).
# - bottleneck: a 1x1 conv to `latent_channels` at 8x8.
# - which levels get long skips: every stage above the bottleneck stage
#   (skip_levels: null = depth - 1); the bottleneck stage is never bypassed.
# - decoder upsampling: nearest + 3x3 conv (not stated; avoids checkerboards).
# - epochs: the paper converged at 30 (SARAS) / 40 (Cholec80) epochs of its
#   data; `epochs` below is what the synthetic sets need within the CPU time
#   budget (see docs/results.md); override with model.epochs=N.
name: resae
input_size: 128
batch_size: 64
epochs: 12              # trainer.max_epochs follows this
skip: residual          # residual | concat | none  (SKIPS registry, anomalyzoo/models/skips.py)
encoder:
  name: conv_stages     # ENCODERS registry, anomalyzoo/models/encoders.py
  width: 16             # channels of the first stage; doubles each stage
  depth: 4              # stride-2 stages; input_size must divide by 2**depth
  units: 1              # residual units per stage
  unit: residual        # residual | plain
  latent_channels: 64   # bottleneck channels
decoder:
  name: conv_stages     # DECODERS registry, anomalyzoo/models/decoders.py
  skip_levels: null     # shallowest stages joined by a long skip; null = depth - 1
optim:
  lr: 1.0e-3
  weight_decay: 0.0
