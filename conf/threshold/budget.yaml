# THRESHOLDS['budget'] (anomalyzoo/decision/thresholds.py BudgetThreshold, anomalyzoo/decision/alarm_budget.py):
# the threshold AND the event hysteresis, fitted together on calibration normals so that normal
# video raises at most budget_per_hour false alarms (counted on long calibration, else
# extrapolated from a generalised Pareto tail, SPOT). The chosen open_frames / close_frames
# replace stream.open_frames / close_frames in the run's event scoring and in task=stream.
name: budget
budget_per_hour: 2.0       # false alarms per hour of normal video the user tolerates
open_frames: [1, 2, 3, 5]  # persistence grid: consecutive anomalous scored frames that open an event (delay grows with it)
close_frames: [1, 3, 5]    # hysteresis grid: consecutive normal scored frames that close it
tail_quantile: 0.98        # the tail fit uses the peaks over this calibration quantile (>= 30 of them: 1500 frames at 0.98)
adapt_reference_s: null  # seconds at the start of each video taken as its own normal; after them the bounds move by median(them) - median(calibration) (docs/evaluation.md); null = off
