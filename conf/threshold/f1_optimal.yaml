# THRESHOLDS['f1_optimal'] -- ANALYSIS ONLY, USES LABELS. Picks theta maximising F1 on a
# labelled validation split: the first `val_videos` test videos, which are then left out
# of the reported test metrics. Not deployable; an upper bound for a single threshold.
name: f1_optimal
val_videos: 1
adapt_reference_s: null  # seconds at the start of each video taken as its own normal; after them the bounds move by median(them) - median(calibration) (docs/evaluation.md); null = off
