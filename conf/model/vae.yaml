# Convolutional VAE (Kingma & Welling 2014; used for video anomaly detection by
# e.g. An & Cho 2015), MODELS['vae'] in anomalyzoo/models/vae.py: resae's encoder
# stages, then 1x1-conv mean/log-variance heads, reparameterised sampling in
# training and the mean at evaluation, then resae's decoder.
#
# Simplified / chosen:
# - the latent is a spatial map (latent_channels x 8 x 8 at 128 px), not a flat vector;
# - no long skips (they would bypass the latent); model.skip other than none is an error;
# - the KL term is averaged per latent element and weighted by kl_weight (a beta-VAE
#   style weight on top of the configured reconstruction loss, not the exact ELBO);
# - the anomaly score is the configured reconstruction score of the mean decoding,
#   not a Monte-Carlo reconstruction probability.
defaults:
  - resae
  - _self_
name: vae
skip: none
kl_weight: 1.0e-3
