# data=frames: videos shipped as ordered images (docs/data.md#frame-sequences-dataframes). Video ids are sub-folder names.
name: frames                   # registered source (anomalyzoo/data/sources/frames.py)
root: ???                      # one sub-folder of ordered images per video: <root>/<video id>/000016.png ...
fps: ???                       # > 0: the rate the frame numbers count (1 for numbers in seconds); a frame's time is index / fps
frame_numbers: name            # name: the frame index is the last integer in the file's stem | order: its sorted position
timestamps: null               # optional CSV video,file,seconds (file relative to its video's folder; every image listed): index = round(seconds * fps)
anomalies: null                # anomalies.csv (video,start_frame,end_frame,type in frame indices); null = <root>/anomalies.csv when present
image_size: ${model.input_size}  # images are resized (whole image, INTER_AREA) to image_size^2; must equal model.input_size
preprocess_version: 3          # how frames are area-averaged to image_size^2 (data/preprocess.py); a run records it, and a run without it used 1
stride: 1                      # keep every stride-th image of each video, in time order
cache_dir: ${oc.env:ANOMALYZOO_CACHE,${oc.env:HOME}/.cache/anomalyzoo}  # decoded-frame cache
num_workers: 0                 # DataLoader workers (frames come memory-mapped from the cache)
splits:                        # lists of video ids; null = default
  train: null                  # default: every video not in calib or test
  calib: null                  # default: the last remaining video in sorted order (if another is left to train)
  test: null                   # default: the videos named in the anomalies csv
