# THRESHOLDS['percentile']: theta = n-th percentile of calibration-normal errors.
name: percentile
high: 99.0   # upper percentile
low: null    # lower percentile for a two-sided band; null = one-sided
adapt_reference_s: null  # seconds at the start of each video taken as its own normal; after them the bounds move by median(them) - median(calibration) (docs/evaluation.md); null = off
