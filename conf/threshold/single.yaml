# THRESHOLDS['single'] (anomalyzoo/decision/thresholds.py): anomalous when error > theta.
name: single
value: null        # explicit theta >= 0 (the paper's SARAS rule was theta >= 57.4); null = fit from calibration
percentile: 99.0   # used when value is null: theta = this percentile of calibration-normal errors
adapt_reference_s: null  # seconds at the start of each video taken as its own normal; after them the bounds move by median(them) - median(calibration) (docs/evaluation.md); null = off
