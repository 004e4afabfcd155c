# data=videos: your own recordings. Video ids are file stems.
name: videos                   # registered source (anomalyzoo/data/sources/videos.py)
paths: ???                     # a video file, a glob ("recordings/**/*.mp4") or a list of either
anomalies: null                # optional anomalies.csv (video,start_frame,end_frame,type)
image_size: ${model.input_size}  # frames are resized (whole frame, INTER_AREA) to image_size^2; must equal model.input_size
preprocess_version: 3          # how frames are area-averaged to image_size^2 (data/preprocess.py); a run records it, and a run without it used 1
stride: 1                      # keep every stride-th native frame (25 = 1 fps for 25 fps video)
cache_dir: ${oc.env:ANOMALYZOO_CACHE,${oc.env:HOME}/.cache/anomalyzoo}  # decoded-frame cache
num_workers: 0                 # DataLoader workers (frames come memory-mapped from the cache)
splits:                        # lists of video ids; null = default
  train: null                  # default: every video not in calib or test
  calib: null                  # default: the last remaining video in sorted order (if another is left to train)
  test: null                   # default: the videos named in the anomalies csv
