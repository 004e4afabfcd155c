# Per-frame anomaly error (SCORES['rmse'] in anomalyzoo/scores.py): RMSE in grey levels, as the paper.
name: rmse
