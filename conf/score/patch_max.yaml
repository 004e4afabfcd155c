# Max patch RMSE (SCORES['patch_max']): sensitive to small local anomalies such as a beginning bleed.
name: patch_max
patch: 16   # patch side in pixels at model input size
