# THRESHOLDS['dual']: anomalous when error < theta_low or > theta_high -- the paper's
# Cholec80 rule (theta_i = 48, theta_j = 65), because smoke *lowers* the error.
name: dual
low: null              # explicit theta_low; null = fit
high: null             # explicit theta_high; null = fit
low_percentile: 1.0    # calibration percentile for theta_low when low is null
high_percentile: 99.0  # calibration percentile for theta_high when high is null
adapt_reference_s: null  # seconds at the start of each video taken as its own normal; after them the bounds move by median(them) - median(calibration) (docs/evaluation.md); null = off
