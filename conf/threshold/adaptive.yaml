# THRESHOLDS['adaptive'] (anomalyzoo/decision/thresholds.py AdaptiveBand): a dual band around each
# video's own recent normal error, causal (past frames of the same video only), so a new
# patient's offset of the error does not alarm. Scored frame by frame, offline and in the
# stream alike.
name: adaptive
window: 50             # scored frames of the video's recent normal history (4 s at 12.5 fps)
warmup: 10             # history needed before it replaces the calibration median
low_percentile: 1.0    # calibration percentile of the causal z-score below which a frame is anomalous; null = one-sided
high_percentile: 99.0  # ... above which
adapt_reference_s: null  # must stay null: this policy already follows each video's own normal error (docs/evaluation.md)
