"""From a per-frame score to an alarm: threshold policies and their registry, the alarm
budget, smoothing, event tracking with hysteresis, the per-frame detector step and joint
events. Pure of I/O and clocks; report/ (offline) and stream/ (live) both build on it, and
neither imports the other. May import: errors, vocabulary, ranges, registry, hardware, overrides and runs/."""
