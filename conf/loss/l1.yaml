# LOSSES['l1'] in anomalyzoo/losses.py
name: l1
