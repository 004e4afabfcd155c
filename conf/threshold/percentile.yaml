# THRESHOLDS['percentile']: theta = n-th percentile of calibration-normal errors.
name: percentile
high: 99.0   # upper percentile
low: null    # lower percentile for a two-sided band; null = one-sided
