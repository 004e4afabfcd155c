# SCORES['mse'] in anomalyzoo/scores.py (grey-level units)
name: mse
