# The paper's Cholec80 protocol size on the synthetic stand-in: 65 normal training videos
# (the paper's count), 8 calibration videos, and 16 test videos of 700 frames, i.e. 5,600
# scored frames at stride 2 (the paper tested 5,584 frames, from 3 videos; 16 keep the
# video bootstrap powered). A benchmark experiment, run once: generation and training take
# several times the default's; see docs/results.md for its wall time.
#   python -m anomalyzoo model=resae data=cholec80_paper
# Fewer training videos from the same set (the data-size experiment):
#   data.splits.train=[video01..video16]
defaults:
  - cholec80
  - _self_

splits:
  train: [video01..video65]
  calib: [video66..video73]
  test: [video74..video89]
synthetic:
  normal_videos: 73
  test_videos: 16
  test_frames: 700
