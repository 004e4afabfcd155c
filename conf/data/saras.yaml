# data=saras: train/*.mp4 (normal clips), test/*.mp4, anomalies.csv (video = clip stem).
name: saras                    # registered source (anomalyzoo/data/sources/saras.py)
root: null                     # your clip folder; null = synthetic copy generated on first use
image_size: ${model.input_size}  # frames are resized (whole frame, INTER_AREA) to image_size^2; must equal model.input_size
preprocess_version: 3          # how frames are area-averaged to image_size^2 (data/preprocess.py); a run records it, and a run without it used 1
stride: 2                      # keep every 2nd native frame (25 fps -> 12.5 fps; the short synthetic clips need it); 25 = 1 fps
cache_dir: ${oc.env:ANOMALYZOO_CACHE,${oc.env:HOME}/.cache/anomalyzoo}  # frame cache + synthetic copies
num_workers: 0                 # DataLoader workers (frames come memory-mapped from the cache)
calib_videos: 6                # calibration clips taken out of train/: N = the last N in sorted order, or a list of stems
synthetic:                     # passed to anomalyzoo.data.synthetic.generate when root is null
  seed: 0                      # same seed, same videos
  intensity: 1.0               # anomaly strength; lower is subtler
