# data=saras_long: the long-video protocol, for false alarms per hour and event delays.
# Test videos of 7 minutes with events about 1.5 minutes apart (every type, each lasting as
# long as it does in real surgery: data/synthetic/schedule.py DURATIONS_S), 6 calibration
# videos of 3 minutes, 18 training clips of 50 s. The synthetic copy: 12 x 7 min test video
# (78.5 min normal, 36 events at seed 0), 18 min of calibration, 15 min of training.
#   the first run renders the copy, once (its time: docs/synthetic.md "The long protocol")
#   python -m anomalyzoo data=saras_long
defaults:
  - saras
  - _self_

# 2 fps scored: rendered at 10 fps, stride 5. Real 25 fps footage: data.stride=12 or 13.
stride: 5
synthetic:
  fps: 10                      # native frame rate of the synthetic copy
  frames: 500                  # training clips: 50 s
  calib_videos: ${..calib_videos}  # the calibration clips (the last ones) are long:
  calib_frames: 1800           # 3 min each
  test_videos: 12
  test_frames: 4200            # 7 min each
  schedule: sparse             # events minutes apart, not 30-40 % of every clip
  gap_s: 90                    # mean normal stretch before, between and after events
