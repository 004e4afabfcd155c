# Negative PSNR in dB (SCORES['psnr'] in anomalyzoo/scores.py): frame prediction's score (Liu et al.
# 2018), higher = more anomalous; it ranks frames as MSE does.
name: psnr
