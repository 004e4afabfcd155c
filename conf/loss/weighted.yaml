# Weighted sum of registered losses (LOSSES['weighted']): terms maps loss name -> weight.
name: weighted
terms:
  mse: 1.0
  ssim: 0.5
