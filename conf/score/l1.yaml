# SCORES['l1'] in anomalyzoo/scores.py (grey-level units)
name: l1
