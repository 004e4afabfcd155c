# 1 - SSIM via torchmetrics (LOSSES['ssim'] in anomalyzoo/losses.py)
name: ssim
