# SSIM distance 1 - SSIM (SCORES['ssim'], torchmetrics)
name: ssim
