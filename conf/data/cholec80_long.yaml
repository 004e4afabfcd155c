# data=cholec80_long: the long-video protocol, for false alarms per hour and event delays.
# Test videos of 7 minutes with events about 1.5 minutes apart (every type, each lasting as
# long as it does in real surgery: data/synthetic/schedule.py DURATIONS_S), 6 calibration
# videos of 3 minutes, 18 training videos of 50 s. The synthetic copy: 12 x 7 min test video
# (75.5 min normal, 36 events at seed 0), 18 min of calibration, 15 min of training.
#   the first run renders the copy, once (its time: docs/synthetic.md "The long protocol")
#   python -m anomalyzoo data=cholec80_long
defaults:
  - cholec80
  - _self_

# 2 fps scored: rendered at 10 fps, stride 5. Real Cholec80 (25 fps): data.stride=12 or 13.
stride: 5
splits:
  train: [video01..video18]
  calib: [video19..video24]    # the long ones (calib_frames)
  test: [video25..video36]
synthetic:
  fps: 10                      # native frame rate of the synthetic copy
  frames: 500                  # training videos: 50 s
  calib_videos: 6              # the last 6 normal videos, video19-24, are long:
  calib_frames: 1800           # 3 min each
  test_videos: 12
  test_frames: 4200            # 7 min each
  schedule: sparse             # events minutes apart, not 30-40 % of every video
  gap_s: 90                    # mean normal stretch before, between and after events
