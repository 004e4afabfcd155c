# LOSSES['mse'] in anomalyzoo/losses.py
name: mse
